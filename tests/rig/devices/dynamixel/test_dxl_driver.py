"""The real DynamixelBus (dynamixel-sdk over pyserial) driving SimDynamixelBus over a pty."""

from __future__ import annotations

import math
import os
import signal

import pytest

from rig.devices.dynamixel.control_table import (
    ControlTable,
    OperatingMode,
    counts_to_rad,
    rad_to_counts,
)
from rig.devices.dynamixel.driver import DynamixelBus
from rig.devices.dynamixel.sim_bus import SimDynamixelBus
from rig.core.errors import (
    ChecksumError,
    ConfigError,
    DeviceError,
    DeviceTimeout,
    HardwareFault,
    LimitError,
    PortLost,
    RigError,
)

IDS = (1, 2, 3)


def exact(angle_rad: float) -> float:
    """The angle the servo ends at for a goal of `angle_rad` (whole counts)."""
    return counts_to_rad(round(rad_to_counts(angle_rad)))


@pytest.fixture
def sim():
    with SimDynamixelBus(IDS, time_scale=10.0, return_delay_time_units=0,
                         initial_positions_rad={1: 0.0, 2: 0.2, 3: -0.4}) as s:
        yield s


@pytest.fixture
def bus(sim):
    with DynamixelBus(sim.port_name, 1_000_000, IDS, timeout_s=0.25) as b:
        yield b


def configure(bus, **kw):
    kw.setdefault("profile_velocity_rad_s", 3.0)
    kw.setdefault("profile_acceleration_rad_s2", 20.0)
    bus.configure(**kw)


def test_constructor_validates_and_does_not_open(sim):
    bus = DynamixelBus("/nonexistent/port", 1_000_000, IDS, timeout_s=0.02)
    assert not bus.is_open
    with pytest.raises(PortLost, match="/nonexistent/port"):
        bus.open()
    with pytest.raises(ConfigError, match="baudrate 12345"):
        DynamixelBus(sim.port_name, 12345, IDS, timeout_s=0.02)
    with pytest.raises(ConfigError, match="distinct"):
        DynamixelBus(sim.port_name, 57600, (1, 1), timeout_s=0.02)
    with pytest.raises(RigError, match="not open"):
        DynamixelBus(sim.port_name, 57600, IDS, timeout_s=0.02).ping_all()


def test_ping_configure_and_read(sim, bus):
    assert bus.ping_all() == {1: 1020, 2: 1020, 3: 1020}
    configure(bus, position_limits_rad={2: (-1.0, 1.0)})
    assert sim.sim_register(2, ControlTable.MIN_POSITION_LIMIT) == math.ceil(rad_to_counts(-1.0))
    assert sim.sim_register(2, ControlTable.MAX_POSITION_LIMIT) == math.floor(rad_to_counts(1.0))
    assert sim.sim_register(1, ControlTable.MAX_POSITION_LIMIT) == 4095
    assert sim.sim_register(3, ControlTable.PROFILE_VELOCITY) == round(3.0 / (0.229 * math.pi / 30))
    assert sim.sim_register(3, ControlTable.PROFILE_ACCELERATION) \
        == round(20.0 / (214.577 * math.pi / 1800))
    assert all(sim.sim_register(i, ControlTable.TORQUE_ENABLE) == 0 for i in IDS)
    lo, hi = bus.position_limits_rad()[2]
    assert lo == pytest.approx(-1.0, abs=2e-3) and hi == pytest.approx(1.0, abs=2e-3)
    positions = bus.read_present_positions_rad()
    assert positions == {1: exact(0.0), 2: exact(0.2), 3: exact(-0.4)}
    assert bus.read_hardware_errors() == {1: 0, 2: 0, 3: 0}
    assert not bus.is_moving()


def test_configure_extended_mode_and_bad_profiles(sim, bus):
    configure(bus, operating_mode=OperatingMode.EXTENDED_POSITION)
    assert sim.sim_register(1, ControlTable.OPERATING_MODE) == 4
    with pytest.raises(LimitError, match="profile velocity -1"):
        configure(bus, profile_velocity_rad_s=-1.0)
    with pytest.raises(LimitError, match="servo 2 position limits"):
        configure(bus, operating_mode=OperatingMode.POSITION,
                  position_limits_rad={2: (-4.0, 0.0)})
    with pytest.raises(LimitError, match="servo 7"):
        configure(bus, position_limits_rad={7: (-1.0, 1.0)})


def test_sync_move_takes_time_and_ends_exact(sim, bus):
    configure(bus, profile_velocity_rad_s=1.0, profile_acceleration_rad_s2=5.0)
    bus.set_torque(True)
    goals = {1: 1.0, 2: -0.5, 3: 0.25}
    bus.set_goal_positions_rad(goals)
    assert bus.is_moving()  # 1 rad at 1 rad/s takes 1.2 s simulated, 120 ms real
    mid = bus.read_present_positions_rad()
    assert 0.0 <= mid[1] < exact(1.0)
    final = bus.wait_until_stopped(timeout_s=2.0)
    assert final == {i: exact(g) for i, g in goals.items()}
    assert not bus.is_moving()
    assert sim.sim_true_position_rad(1) == pytest.approx(exact(1.0))


def test_wait_until_stopped_times_out_naming_ids(sim, bus):
    configure(bus, profile_velocity_rad_s=0.05, profile_acceleration_rad_s2=1.0)
    bus.set_torque(True)
    bus.set_goal_positions_rad({3: 1.0})
    with pytest.raises(DeviceTimeout, match=r"servos \[3\].*still moving"):
        bus.wait_until_stopped(timeout_s=0.05)


def test_limits_refused_before_sending(sim, bus):
    configure(bus, position_limits_rad={1: (-0.5, 0.5)})
    bus.set_torque(True)
    with pytest.raises(LimitError, match=r"servo 1 goal position 0\.6000 rad outside limit "
                                         r"\[-0\.49\d+, 0\.49\d+\] rad \(counts 2439"):
        bus.set_goal_positions_rad({2: 0.3, 1: 0.6})
    with pytest.raises(LimitError, match="servo 9 is not on"):
        bus.set_goal_positions_rad({9: 0.0})
    with pytest.raises(LimitError, match="nan"):
        bus.set_goal_positions_rad({2: math.nan})
    # nothing was sent: servo 2 did not get its (valid) goal either
    assert sim.sim_register(2, ControlTable.GOAL_POSITION) == round(rad_to_counts(0.2))
    assert not bus.is_moving()


def test_corrupt_reply_retried_then_checksum_error(sim, bus):
    sim.sim_corrupt_next_replies(1)
    assert bus.read_present_positions_rad()[2] == exact(0.2)  # one retry succeeds
    sim.sim_corrupt_next_replies(6)  # every reply of both attempts (3 servos each)
    with pytest.raises(ChecksumError, match="servo 1: corrupt status packet.*present position"):
        bus.read_present_positions_rad()
    sim.sim_wait_replies_written()  # servos 2 and 3 answered the sync read the driver gave up on
    sim.sim_corrupt_next_replies(2)
    with pytest.raises(ChecksumError, match="servo 1: .* in reply to ping"):
        bus.ping_all()
    sim.sim_wait_replies_written()
    assert bus.ping_all() == {1: 1020, 2: 1020, 3: 1020}
    no_retry = DynamixelBus(sim.port_name, 1_000_000, IDS, timeout_s=0.25, read_retries=0)  # the fixture's: 20 ms timed out under load
    bus.close()
    with no_retry:
        sim.sim_corrupt_next_replies(1)
        with pytest.raises(ChecksumError, match="servo 1"):
            no_retry.ping_all()


def test_dropped_reply_is_device_timeout(sim, bus):
    sim.sim_drop_replies(3, 2)
    with pytest.raises(DeviceTimeout,
                       match="servo 3 did not answer sync read of present position"):
        bus.read_present_positions_rad()
    sim.sim_drop_replies(2, 1)
    assert bus.ping_all()[2] == 1020  # retried
    sim.sim_drop_replies(1, 1)
    with pytest.raises(DeviceTimeout, match="servo 1 did not answer write of torque enable"):
        bus.set_torque(True)  # writes are not retried


def test_hardware_error_is_hardware_fault(sim, bus):
    configure(bus)
    bus.set_torque(True)
    bus.set_goal_positions_rad({2: 1.0})
    sim.sim_set_hardware_error(2, 0x24)
    with pytest.raises(HardwareFault) as info:
        bus.read_present_positions_rad()
    assert info.value.code == 0x24
    assert "servo 2 hardware error: overheating, overload" in str(info.value)
    assert bus.read_hardware_errors() == {1: 0, 2: 0x24, 3: 0}
    assert sim.sim_register(2, ControlTable.TORQUE_ENABLE) == 0
    bus.set_torque(False)  # switching off a faulted servo is allowed
    with pytest.raises(HardwareFault, match="servo 2"):
        bus.set_torque(True)
    bus.reboot(2)
    assert bus.read_hardware_errors()[2] == 0
    bus.set_torque(True)


def test_status_error_is_device_error(sim, bus):
    configure(bus)
    bus.set_torque(True)
    with pytest.raises(DeviceError) as info:
        bus._write(1, ControlTable.OPERATING_MODE, 4)  # EEPROM while torque is on
    assert info.value.code == 7
    assert "servo 1 refused write of operating mode: access error" in str(info.value)


def test_disconnect_mid_move_is_port_lost(sim, bus):
    configure(bus, profile_velocity_rad_s=0.5, profile_acceleration_rad_s2=5.0)
    bus.set_torque(True)
    bus.set_goal_positions_rad({1: 1.0})
    assert bus.is_moving()
    sim.sim_disconnect()
    with pytest.raises(PortLost, match=sim.port_name):
        bus.wait_until_stopped(timeout_s=1.0)
    with pytest.raises(PortLost, match="was lost"):
        bus.read_present_positions_rad()
    bus.close()
    assert not os.path.exists(sim.port_name)


def test_factory_return_delay_is_respected():
    with SimDynamixelBus((1, 2), return_delay_time_units=250) as sim, \
            DynamixelBus(sim.port_name, 57600, (1, 2), timeout_s=0.25) as bus:
        assert bus.ping_all() == {1: 1020, 2: 1020}
        assert bus.read_present_positions_rad() == {1: 0.0, 2: 0.0}


def test_configure_writes_only_differing_eeprom_and_keeps_torque(sim, bus):
    limits = {1: (-1.0, 1.0), 2: (-0.5, 1.5)}
    assert configure_returning(bus, position_limits_rad=limits) == {
        1: ["max position limit", "min position limit"], 2: ["max position limit", "min position limit"]}
    bus.set_torque(True)
    bus.set_goal_positions_rad({1: 0.6, 2: 0.9, 3: -0.4})
    bus.wait_until_stopped(5.0)
    before = {i: sim.sim_write_counts(i) for i in IDS}
    # a second home/resume with the same settings: nothing written, torque never off
    assert configure_returning(bus, position_limits_rad=limits) == {}
    assert {i: sim.sim_write_counts(i) for i in IDS} == before
    assert all(sim.sim_register(i, ControlTable.TORQUE_ENABLE) == 1 for i in IDS)
    assert sim.sim_true_position_rad(2) == exact(0.9)  # the tilt joint did not drop
    # changed limits with torque on: the arm goes to the safe pose first, then only servo 2 is
    # written (torque off just for it) and its torque comes back on
    written = configure_returning(bus, position_limits_rad={1: (-1.0, 1.0), 2: (-0.5, 1.2)},
                                  safe_pose_rad={1: 0.0, 2: 0.0, 3: 0.0})
    assert written == {2: ["max position limit"]}
    assert sim.sim_write_counts(2) == (before[2][0] + 1, before[2][1] + 1)
    assert sim.sim_write_counts(1) == before[1]
    assert sim.sim_true_position_rad(2) == exact(0.0) and sim.sim_register(2, ControlTable.TORQUE_ENABLE) == 1
    assert bus.position_limits_rad()[2][1] == pytest.approx(1.2, abs=2e-3)


def configure_returning(bus, **kw):
    kw.setdefault("profile_velocity_rad_s", 3.0)
    kw.setdefault("profile_acceleration_rad_s2", 20.0)
    return bus.configure(**kw)


def test_sigint_inside_an_sdk_call_does_not_leave_the_port_busy(sim, bus):
    """A real SIGINT delivered while dynamixel-sdk waits for a reply (servo 2 silent): the sdk
    leaves `is_using` set; the next call must still go through (the safe stop's arm hold)."""
    configure(bus)
    sim.sim_drop_replies(2, 1)
    signal.setitimer(signal.ITIMER_REAL, 0.05)
    previous = signal.signal(signal.SIGALRM, lambda *_: os.kill(os.getpid(), signal.SIGINT))
    try:
        with pytest.raises(KeyboardInterrupt):
            bus.read_present_positions_rad()
    finally:
        signal.signal(signal.SIGALRM, previous)
    assert not bus._port.is_using
    assert bus.read_present_positions_rad()[2] == exact(0.2)
    bus._port.is_using = True  # as an interrupt between a sync read's instruction and its replies leaves it
    assert bus.read_present_positions_rad()[3] == exact(-0.4)
