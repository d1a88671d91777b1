"""Mission transfers over a live link: run one `missions.transfer` machine against a `MavLink`
(receive, feed, send, check the heartbeat) and the operations built on it: upload, download,
verify and clear (of the mission or, by its mission type, the geofence) and `put_fence`.

A failed or interrupted upload always raises with a note saying what the vehicle may now hold, so
a mission is never left half-uploaded without the caller being told.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from missions.errors import LinkLost, LinkTimeout, MissionError
from missions.items import MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_MISSION, MissionItem
from missions.link import MavLink
from missions.transfer import (ClearMachine, DownloadMachine, MissionRejected, MissionResult, TransferConfig,
                               TransferMachine, UploadMachine)
from missions.verify import VerifyReport, compare_items

logger = logging.getLogger(__name__)

Progress = Callable[[int, int], None]

FENCE_FAILED_NOTE = ("the mission is on the vehicle but the geofence it was planned with is not: do not fly it "
                     "before the geofence is uploaded (or the vehicle's own fence is set)")
UPLOAD_FAILED_NOTE = ("the vehicle did not confirm the new mission: it may hold its previous mission or a partly "
                      "overwritten one (autopilots differ); do not fly it: upload again, or clear it")


def _with_note(err: MissionError, note: str) -> MissionError:
    if isinstance(err, MissionRejected):
        return MissionRejected(f"{err}; {note}", err.result, err.seq)
    return type(err)(f"{err}; {note}")


def run_transfer(link: MavLink, machine: TransferMachine, progress: Progress | None = None,
                 failure_note: str | None = None) -> TransferMachine:
    """Drive `machine` to its end over `link`; raise its error (with `failure_note`) if it failed."""
    clock = link.clock
    last_progress = None

    def report() -> None:
        nonlocal last_progress
        if progress is not None and machine.progress != last_progress:
            last_progress = machine.progress
            progress(*last_progress)

    try:
        for out in machine.start(clock()):
            link.send(out)
        report()
        while not machine.done:
            wait_s = max(0.0, min(machine.deadline, machine.total_deadline) - clock())
            msg = link.recv(wait_s)
            now = clock()
            outgoing = machine.on_message(msg, now) if msg is not None else []
            outgoing += machine.on_tick(now)
            for out in outgoing:
                link.send(out)
            report()
            if not machine.done:
                link.check_alive()
    except LinkLost as exc:
        where = machine.where()
        _best_effort_cancel(link, machine)
        raise _with_note(exc, f"{machine.kind} stopped at {where}"
                         + (f"; {failure_note}" if failure_note else "")) from None
    except KeyboardInterrupt:
        _best_effort_cancel(link, machine)
        raise
    if machine.error is not None:
        error = machine.error
        if isinstance(error, LinkTimeout) and link.signing_hint():
            error = _with_note(error, link.signing_hint())
        raise _with_note(error, failure_note) if failure_note else error
    logger.info("%s done after %d resends", machine.kind, machine.resends)
    return machine


def _best_effort_cancel(link: MavLink, machine: TransferMachine) -> None:
    try:
        for out in machine.cancel():
            link.send(out)
    except OSError:
        logger.debug("could not send the cancel of %s", machine.kind)


def upload(link: MavLink, items: list[MissionItem] | tuple[MissionItem, ...], config: TransferConfig = TransferConfig(),
           progress: Progress | None = None) -> int:
    """Upload `items` to the vehicle; returns the number of resends it took."""
    machine = UploadMachine(items, link.target, config)  # validates before anything is sent
    run_transfer(link, machine, progress, failure_note=UPLOAD_FAILED_NOTE)
    logger.info("uploaded %d mission items", len(items))
    return machine.resends


def put_fence(link: MavLink, fence: list[MissionItem] | tuple[MissionItem, ...], config: TransferConfig = TransferConfig(),
              progress: Progress | None = None) -> str:
    """Upload the geofence `fence` (MAV_MISSION_TYPE_FENCE items), as QGroundControl sends a plan's
    fence after its mission. Returns what was done, for the user."""
    machine = UploadMachine(fence, link.target, config)
    run_transfer(link, machine, progress, failure_note=FENCE_FAILED_NOTE)
    logger.info("uploaded a geofence of %d items", len(fence))
    return f"geofence of {len(fence)} vertices uploaded"


def clear_fence(link: MavLink, config: TransferConfig = TransferConfig()) -> str:
    """Remove the vehicle's geofence; a vehicle that keeps none (it refuses the fence's mission
    type, or does not answer for it) is told apart, not an error. Returns what was done."""
    try:
        clear(link, config, MAV_MISSION_TYPE_FENCE)
    except MissionRejected as exc:
        if exc.result != MissionResult.UNSUPPORTED:
            raise
        return "the vehicle keeps no geofence"
    except LinkTimeout:
        return "the vehicle did not answer for its geofence (it may keep none)"
    return "geofence cleared"


def download(link: MavLink, config: TransferConfig = TransferConfig(), progress: Progress | None = None,
             mission_type: int = MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
    """The vehicle's mission (or its geofence, with MAV_MISSION_TYPE_FENCE), item by item."""
    machine = DownloadMachine(link.target, config, mission_type)
    run_transfer(link, machine, progress)
    return list(machine.items)


def clear(link: MavLink, config: TransferConfig = TransferConfig(), mission_type: int = MAV_MISSION_TYPE_MISSION) -> None:
    """Remove the vehicle's mission (or its geofence, with MAV_MISSION_TYPE_FENCE)."""
    run_transfer(link, ClearMachine(link.target, config, mission_type))


def verify(link: MavLink, expected: list[MissionItem] | tuple[MissionItem, ...],
           config: TransferConfig = TransferConfig(), progress: Progress | None = None,
           mission_type: int = MAV_MISSION_TYPE_MISSION) -> VerifyReport:
    """Download the vehicle's mission (or geofence) and compare it with `expected` (see
    `missions.verify`); ArduPilot rewrites a mission's item 0 with its home, not a fence's."""
    actual = download(link, config, progress, mission_type)
    vehicle = link.vehicle
    home_set = mission_type == MAV_MISSION_TYPE_MISSION and bool(vehicle and vehicle.is_ardupilot)
    return compare_items(expected, actual, home_set_by_vehicle=home_set)
