"""What a safe stop and a move's watch need from the arm, on top of `DynamixelBus`: hold every
servo that still answers where it is, and raise on the first servo reporting a hardware error."""

from __future__ import annotations

import logging
import time

from rig.core.errors import PortLost, RigError
from rig.devices.dynamixel.driver import DynamixelBus, hardware_fault

logger = logging.getLogger(__name__)


def hold_positions(bus: DynamixelBus, read_timeout_s: float = 0.3) -> dict[int, float]:
    """Make every servo keep its present position: Goal := Present in one sync write (which
    needs no reply, so it gets through a noisy bus and past a faulted servo). The positions are
    read afresh (alert bits tolerated, retried for `read_timeout_s`) or, if the bus cannot
    deliver them, taken from the last read (the move's watch reads them every poll). Returns
    the goals written (rad)."""
    deadline = time.monotonic() + read_timeout_s
    while True:
        try:
            present = bus.read_present_positions_rad(allow_alert=True)
            break
        except PortLost:
            raise
        except RigError as exc:
            if time.monotonic() < deadline:
                continue
            if bus.last_present_rad is None:
                raise
            present = dict(bus.last_present_rad)
            logger.warning("safe stop: holding the arm at the last positions read (%s)", exc)
            break
    limits = bus.position_limits_rad()
    goals = {sid: min(max(q, limits[sid][0]), limits[sid][1]) if sid in limits else q for sid, q in present.items()}
    bus.set_goal_positions_rad(goals)
    return goals


def check_hardware_errors(bus: DynamixelBus, when: str) -> None:
    """Raise `HardwareFault` naming the first servo whose Hardware Error Status is set (a status
    packet with the alert bit raises it as well, from any read)."""
    bus.read_present_positions_rad(allow_alert=True)  # kept for a safe stop's hold
    for sid, bits in bus.read_hardware_errors().items():
        if bits:
            raise hardware_fault(sid, bits, when)
