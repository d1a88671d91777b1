"""Faults injected while the base is moving (not between shots): the capture engine's safe stop
must halt the winches mid-move within grbl's deceleration distance and leave the servos holding.
Each fault also runs with `RigHardware.safe_stop` replaced by a no-op, to show that the same
assertions then fail (the winches run on through their planner buffer)."""

import dataclasses
import os
import signal
import threading
import time

import numpy as np
import pytest

from capture.engine import CaptureEngine, CaptureFault
from capture.plans import load_plan_params, make_plan
from capture.run import stack_header
from capture.signals import stop_signals
from capture.stack import StackWriter, read_stack
from rig.core.errors import ChecksumError, DeviceTimeout, HardwareFault, PortLost, RigError
from rig.devices.backends import open_rig
from rig.devices.config import default_rig_config

MOVING_MM_S = 40.0  # inject once the winches run at least this fast along their path
STOP_TOL_MM = 8.0  # the feed hold is written a few wall ms after the stop is sampled
SERVO_HOLD_TOL_RAD = 0.25  # 90 deg/s braked at 360 deg/s^2 runs on 0.2 rad, plus the hold's latency


def moderate_sim():
    """The shipped sim rig at 2x: slow enough for the driver to keep grbl's planner buffer ahead
    of the motion (a starved planner brakes to stop at its end, as real grbl does) and for a
    servo's 0.5 s reply timeout to expire while the base is still moving."""
    cfg = default_rig_config()
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, time_scale=2.0))


def capture_with_fault_in_motion(cfg, plan_file, out, inject, stop_enabled=True, raises=CaptureFault,
                                 ctrl_c_in_stop=False):
    """Capture plant1 (under `stop_signals`, as `rig capture` runs); while the base moves towards
    shot 2, inject the fault. Returns the `raises` exception and what the simulated devices did:
    axes and path speed when the safe stop began, axes once they came to rest, servo positions
    at both times, the winch controller's state at rest."""
    plant = cfg.plant("plant1")
    plan = make_plan(load_plan_params(plan_file), plant.id, plant.xyz_m)
    writer = StackWriter.create(out, stack_header(cfg, plan, "s"))
    seen: dict = {}
    with open_rig(cfg) as (hw, sims):
        ids = [j.id for j in cfg.arm.joints]
        real_stop = hw.safe_stop

        def spy_stop():
            seen["stop_axes"] = sims.grbl.sim_true_axes_mm()
            seen["stop_speed"] = sims.grbl.sim_speed_mm_s()
            seen["stop_servos"] = np.array([sims.bus.sim_true_position_rad(i) for i in ids])
            if ctrl_c_in_stop:  # the operator's Ctrl-C lands as the fault's safe stop begins
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.01)  # the handler runs here
            if stop_enabled:
                real_stop()

        hw.safe_stop = spy_stop

        def injector():
            deadline = time.monotonic() + 20.0
            while sims.grbl.sim_speed_mm_s() < MOVING_MM_S and time.monotonic() < deadline:
                time.sleep(0.0005)
            seen["inject_speed"] = sims.grbl.sim_speed_mm_s()
            inject(sims)

        threads = []

        def progress(done, total):
            if done == 2:
                threads.append(threading.Thread(target=injector, daemon=True))
                threads[-1].start()

        engine = CaptureEngine(hw, cfg.capture, progress=progress)
        with pytest.raises(raises) as info, stop_signals():
            try:
                engine.run(plan, writer)
            finally:  # every injected signal lands while the capture is still on
                for t in threads:
                    t.join(20.0)
        deadline = time.monotonic() + 10.0
        while sims.grbl.sim_speed_mm_s() > 0.0 and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(0.05)
        seen["rest_axes"] = sims.grbl.sim_true_axes_mm()
        seen["rest_servos"] = np.array([sims.bus.sim_true_position_rad(i) for i in ids])
        seen["rest_state"] = sims.grbl.sim_state()
        seen["hw"] = hw
    return info.value, seen


def run_on_mm(seen) -> float:
    return float(np.linalg.norm(seen["rest_axes"] - seen["stop_axes"]))


def braking_mm(cfg, seen) -> float:
    """grbl's stopping distance along the path from the speed at the stop (v^2 / 2a; a block's
    acceleration is at least the axes' $120.. along any direction)."""
    v = seen["stop_speed"]
    return v * v / (2.0 * cfg.cable.firmware.accel_mm_s2)


# (name, injection, cause, text in the stack's reason, whether the arm can be held)
SERVO_FAULTS = [
    ("hardware error", lambda s: s.bus.sim_set_hardware_error(2, 0x24), HardwareFault, "during the base move", True),
    ("corrupt CRC", lambda s: s.bus.sim_corrupt_next_replies(8), ChecksumError, "corrupt status packet", True),
    ("missing replies", lambda s: s.bus.sim_drop_replies(2, 20), DeviceTimeout, "did not answer", True),
    # nothing reaches servos on a lost port: they finish their last goal (the reason says so)
    ("servo port lost", lambda s: s.bus.sim_disconnect(), PortLost, "PortLost", False),
]


@pytest.mark.parametrize("stop_enabled", [True, False], ids=["safe-stop", "safe-stop-disabled"])
@pytest.mark.parametrize("name,inject,exc_type,text,arm_holds", SERVO_FAULTS, ids=[f[0] for f in SERVO_FAULTS])
def test_servo_fault_during_base_move_stops_the_winches_mid_move(name, inject, exc_type, text, arm_holds, stop_enabled,
                                                                 small_plan_file, tmp_path):
    cfg = moderate_sim()
    fault, seen = capture_with_fault_in_motion(cfg, small_plan_file, tmp_path / "s", inject, stop_enabled)
    assert isinstance(fault.cause, exc_type) and fault.shot_index == 2
    reason = read_stack(tmp_path / "s").manifest["incomplete_reason"]
    assert text in reason and "at shot 2" in reason
    # the fault was seen while the winches were moving, not after the move
    assert seen["inject_speed"] >= MOVING_MM_S and seen["stop_speed"] > 0.0, seen
    stopped_within_braking = run_on_mm(seen) <= braking_mm(cfg, seen) + STOP_TOL_MM
    if stop_enabled:
        assert stopped_within_braking, (run_on_mm(seen), braking_mm(cfg, seen))
        assert braking_mm(cfg, seen) <= cfg.cable.margin_m * 1000.0  # inside the workspace margin
        # the servos hold near where they were when the stop began (a 90 deg/s pan brakes within
        # its profile; the faulted servo is torque-off), short of the goals of this shot
        if arm_holds:
            np.testing.assert_allclose(seen["rest_servos"], seen["stop_servos"], atol=SERVO_HOLD_TOL_RAD)
        else:
            assert "safe stop incomplete: PortLost" in reason
    else:  # with the stop a no-op the winches run on through the planner buffer: the check fails
        assert not stopped_within_braking, (run_on_mm(seen), braking_mm(cfg, seen))


def test_winch_port_lost_during_move_cannot_stop_the_winches_but_holds_the_arm(small_plan_file, tmp_path):
    """Software cannot stop a controller it cannot reach: grbl runs out its planner buffer (the
    hardware e-stop covers that). The arm is held, the stack says so, home() refuses to resume."""
    cfg = moderate_sim()
    fault, seen = capture_with_fault_in_motion(cfg, small_plan_file, tmp_path / "s", lambda s: s.grbl.sim_disconnect())
    assert isinstance(fault.cause, PortLost) and fault.shot_index == 2
    reason = read_stack(tmp_path / "s").manifest["incomplete_reason"]
    assert "safe stop incomplete: PortLost" in reason
    assert run_on_mm(seen) > braking_mm(cfg, seen) + STOP_TOL_MM  # ran on: nothing could stop it
    np.testing.assert_allclose(seen["rest_servos"], seen["stop_servos"], atol=SERVO_HOLD_TOL_RAD)
    hw = seen["hw"]
    assert hw.winches_unstopped is not None and "PortLost" in hw.winches_unstopped
    with pytest.raises(RigError, match="winch controller still unreachable"):
        hw.home()


@pytest.mark.parametrize("code,text", [(1, "ALARM:1"), (10, "e-stop asserted")], ids=["hard limit", "e-stop input"])
def test_winch_alarm_during_move_is_stopped_by_the_firmware_itself(code, text, small_plan_file, tmp_path):
    """A hard limit or the e-stop input kills the steps in grbl itself, at once (position then
    lost: ALARM needs homing); the capture faults and holds the arm."""
    cfg = moderate_sim()
    fault, seen = capture_with_fault_in_motion(cfg, small_plan_file, tmp_path / "s", lambda s: s.grbl.sim_raise_alarm(code))
    assert isinstance(fault.cause, HardwareFault) and fault.shot_index == 2
    assert text in read_stack(tmp_path / "s").manifest["incomplete_reason"]
    assert seen["stop_speed"] == 0.0 and run_on_mm(seen) == 0.0  # stopped before the safe stop began
    np.testing.assert_allclose(seen["rest_servos"], seen["stop_servos"], atol=SERVO_HOLD_TOL_RAD)


def ctrl_c(times: int, gap_s: float = 0.01):
    """An injection: Ctrl-C `times` times, `gap_s` apart (a double tap is 10-30 ms)."""
    def inject(_sims):
        for k in range(times):
            if k:
                time.sleep(gap_s)
            os.kill(os.getpid(), signal.SIGINT)
    return inject


@pytest.mark.parametrize("stop_enabled", [True, False], ids=["safe-stop", "safe-stop-disabled"])
@pytest.mark.parametrize("taps", [1, 2, 3], ids=["ctrl-c", "double-ctrl-c", "triple-ctrl-c"])
def test_ctrl_c_during_a_base_move_stops_the_winches_mid_move(taps, stop_enabled, small_plan_file, tmp_path):
    """The interrupt tests fired between shots, with the winches idle, so removing the engine's
    safe stop on KeyboardInterrupt kept them green; and a second Ctrl-C 10 ms after the first cut
    the safe stop short (feed hold left with the move queued, the stack unmarked)."""
    cfg = moderate_sim()
    _, seen = capture_with_fault_in_motion(cfg, small_plan_file, tmp_path / "s", ctrl_c(taps), stop_enabled,
                                           raises=KeyboardInterrupt)
    assert seen["inject_speed"] >= MOVING_MM_S and seen["stop_speed"] > 0.0, seen
    stopped_within_braking = run_on_mm(seen) <= braking_mm(cfg, seen) + STOP_TOL_MM
    if not stop_enabled:
        assert not stopped_within_braking, (run_on_mm(seen), braking_mm(cfg, seen))
        return
    assert stopped_within_braking, (run_on_mm(seen), braking_mm(cfg, seen))
    assert seen["rest_state"] not in ("Run", "Hold:0", "Hold:1"), seen["rest_state"]  # the held move was flushed
    np.testing.assert_allclose(seen["rest_servos"], seen["stop_servos"], atol=SERVO_HOLD_TOL_RAD)
    stack = read_stack(tmp_path / "s")
    assert stack.status == "incomplete"
    assert stack.manifest["incomplete_reason"] == "interrupted at shot 2 (stack 1, 90 deg, shot 0)"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handlers are back


def test_a_ctrl_c_during_a_faults_safe_stop_does_not_cut_it_short(small_plan_file, tmp_path):
    """A servo fault mid-move, and Ctrl-C as its safe stop begins: the KeyboardInterrupt escaped
    the stop (which catches Exception), leaving the winches running and the stack marked 'before
    the first move'. The engine now tells the signal handler it is stopping."""
    cfg = moderate_sim()
    fault, seen = capture_with_fault_in_motion(cfg, small_plan_file, tmp_path / "s", SERVO_FAULTS[0][1],
                                               ctrl_c_in_stop=True)
    assert isinstance(fault.cause, HardwareFault) and fault.shot_index == 2
    assert run_on_mm(seen) <= braking_mm(cfg, seen) + STOP_TOL_MM, (run_on_mm(seen), braking_mm(cfg, seen))
    assert "at shot 2" in read_stack(tmp_path / "s").manifest["incomplete_reason"]
