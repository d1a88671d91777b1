"""A servo's reply that comes after its request timed out must not be taken as the answer to the
next request (dynamixel-sdk's readRx takes the first packet with the right id): the real driver
against the simulated bus, whose hook sends one status packet late while the bus answers nothing
else, as a stalled adapter or a loaded host does. Before `rig.devices.dynamixel.replies`, a late
present-position reply read as Hardware Error Status gave a spurious hardware fault (seen under
load in the fault tests as `status 0x95` before any fault was injected)."""

from __future__ import annotations

import pytest

from rig.core.errors import DeviceTimeout
from rig.devices.dynamixel.control_table import ControlTable, rad_to_counts
from rig.devices.dynamixel.driver import DynamixelBus
from rig.devices.dynamixel.sim_bus import SimDynamixelBus

IDS = (1, 2, 3)
TIMEOUT_S, LATE_S = 0.5, 0.8  # the late reply lands 0.3 s into the next request's 0.5 s


@pytest.fixture
def bus():
    # positions whose low count bytes are not 0, so a position byte read as error bits shows
    with SimDynamixelBus(IDS, time_scale=10.0, return_delay_time_units=0,
                         initial_positions_rad={1: 0.3, 2: 0.2, 3: -0.4}) as sim, \
            DynamixelBus(sim.port_name, 1_000_000, IDS, timeout_s=TIMEOUT_S, read_retries=0) as b:
        assert round(rad_to_counts(0.3)) & 0xFF and round(rad_to_counts(0.2)) & 0xFF
        yield sim, b


def test_a_late_single_reply_is_not_the_next_reads_answer(bus):
    sim, b = bus
    sim.sim_delay_next_reply(2, LATE_S)
    with pytest.raises(DeviceTimeout, match="servo 2 did not answer read of present position"):
        b._read(2, ControlTable.PRESENT_POSITION)
    assert b._read(2, ControlTable.HARDWARE_ERROR_STATUS, allow_alert=True) == 0  # not the position's low byte
    assert b.read_hardware_errors() == {1: 0, 2: 0, 3: 0}


def test_late_sync_replies_are_not_the_next_sync_reads_answers(bus):
    sim, b = bus
    sim.sim_delay_next_reply(1, LATE_S)
    with pytest.raises(DeviceTimeout, match="servo 1 did not answer sync read of present position"):
        b.read_present_positions_rad()
    assert b.read_hardware_errors() == {1: 0, 2: 0, 3: 0}  # the three position replies arrive first
    present = b.read_present_positions_rad()
    assert present[1] == pytest.approx(0.3, abs=0.01) and present[2] == pytest.approx(0.2, abs=0.01)
