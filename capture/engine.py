"""The capture engine: executes a plan on a rig and writes the stack.

States and transitions (anything else is a bug and raises CaptureError):

    idle -> checking -> homing -> running -> parking -> done
    checking -> faulted (a shot is unreachable: refused before any motion)
    homing | running | parking -> faulted (any device fault, e-stop, lost port, unreachable pose)

After the last shot the base returns to its parking fixture (as a CNC job ends at its park
position): a base left hanging over the bed would be homed where it hangs after a power cut. The
stack is complete once it is back; a fault on the way leaves it incomplete with every shot in
it, and resuming it only homes (which parks first) and completes it.

On a fault the engine stops every motion (`hardware.safe_stop()`), marks the stack incomplete with
the reason and the shot, and re-raises as `CaptureFault`. `run()` on a resumed writer continues
with the first shot not yet in the stack: no shot is taken twice, none is lost.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from capture.errors import CaptureError
from capture.plans import Plan, Shot
from capture.signals import stopping
from capture.stack import StackWriter
from rig.core.errors import LimitError, RigError
from rig.devices.cable.grbl_protocol import GrblAlarm, loses_position as alarm_loses_position
from rig.devices.cable.robot import PositionLost
from rig.devices.config import CaptureSettings
from rig.devices.model import MeasuredPose, ShotSolution

logger = logging.getLogger(__name__)


class State(enum.Enum):
    IDLE = "idle"
    CHECKING = "checking"
    HOMING = "homing"
    RUNNING = "running"
    PARKING = "parking"
    DONE = "done"
    FAULTED = "faulted"


_TRANSITIONS = {
    State.IDLE: {State.CHECKING},
    State.CHECKING: {State.HOMING, State.FAULTED},
    State.HOMING: {State.RUNNING, State.FAULTED},
    State.RUNNING: {State.PARKING, State.FAULTED},
    State.PARKING: {State.DONE, State.FAULTED},
    State.DONE: set(),
    State.FAULTED: set(),
}


class CaptureFault(CaptureError):
    """The capture stopped on a fault; the stack is marked incomplete. `shot_index` is the shot
    that was being taken (None when the fault happened before the first shot); `cause` the
    device error."""

    def __init__(self, message: str, shot_index: int | None, cause: BaseException):
        super().__init__(message)
        self.shot_index = shot_index
        self.cause = cause


class Hardware(Protocol):
    """What the engine needs from a rig (see rig.devices.hardware.RigHardware)."""

    def solve_shot(self, shot: Shot) -> ShotSolution: ...
    def home(self, assume_parked: bool = False, position_lost: str | None = None) -> None: ...
    def move_to(self, solution: ShotSolution) -> None: ...
    def park(self) -> None: ...
    def measure_pose(self) -> MeasuredPose: ...
    def settle(self, duration_s: float) -> None: ...
    def capture(self) -> np.ndarray: ...
    def safe_stop(self) -> None: ...


@dataclass(frozen=True, slots=True)
class CaptureResult:
    """What a finished capture wrote: the stack directory and how many of its planned shots it holds."""

    stack_path: str
    shots_taken: int
    shots_total: int


class CaptureEngine:
    """Runs plans on `hardware` with the rig file's `capture` settings; `progress(done, total)` is
    called after homing and after every written shot."""

    def __init__(
        self,
        hardware: Hardware,
        settings: CaptureSettings,
        progress: Callable[[int, int], None] | None = None,
        assume_parked: bool = False,
        position_lost: str | None = None,
    ):
        self.hardware = hardware
        self.assume_parked = assume_parked  # the operator says the base is in its fixture (homing after an alarm)
        self.position_lost = position_lost  # why the last capture on this rig left the winches' position lost
        self.homed = False
        self.settings = settings
        self.progress = progress
        self.state = State.IDLE
        self.ended_with: str | None = None  # the incomplete reason this engine recorded (or tried to)

    def _to(self, new: State) -> None:
        if new not in _TRANSITIONS[self.state]:
            raise CaptureError(f"capture engine: illegal transition {self.state.value} -> {new.value}")
        logger.debug("capture engine: %s -> %s", self.state.value, new.value)
        self.state = new

    def check_plan(self, plan: Plan) -> list[ShotSolution]:
        """Solve every shot; the first unreachable one raises LimitError naming the shot."""
        solutions = []
        for shot in plan.shots:
            try:
                solutions.append(self.hardware.solve_shot(shot))
            except LimitError as exc:
                raise LimitError(
                    f"shot {shot.index} (stack {shot.stack} at {shot.sector_deg:.0f} deg, shot {shot.shot_in_stack}) "
                    f"of plan {plan.params.name!r} for {plan.plant_id}: {exc}"
                ) from None
        return solutions

    def run(self, plan: Plan, writer: StackWriter) -> CaptureResult:
        done = writer.done_indices
        todo = [s for s in plan.shots if s.index not in done]
        total = len(plan.shots)
        current: Shot | None = None
        self._to(State.CHECKING)
        try:
            solutions = self.check_plan(plan)
        except LimitError as exc:
            self._to(State.FAULTED)
            reason = self._mark(writer, f"plan refused before any motion: {exc}")
            raise CaptureFault(reason, None, exc) from exc
        try:
            self._to(State.HOMING)
            self.hardware.home(self.assume_parked, self.position_lost)
            self.homed = True
            self._to(State.RUNNING)
            if self.progress:
                self.progress(len(done), total)
            for shot in todo:
                current = shot
                sol = solutions[shot.index]
                self.hardware.move_to(sol)
                self.hardware.settle(self.settings.settle_s)
                image = self.hardware.capture()
                measured = self.hardware.measure_pose()
                writer.add_image(shot.index, image, _record(shot, sol, measured, self.settings))
                logger.debug("shot %d/%d written", shot.index + 1, total)
                if self.progress:
                    self.progress(len(writer.done_indices), total)
            self._to(State.PARKING)
            self.hardware.park()
        except (RigError, OSError) as exc:
            where = ("while returning to the parking fixture after the last shot" if self.state is State.PARKING else
                     _where(current, writer.done_indices))
            reason = f"{type(exc).__name__} {where}: {exc}"
            stopping(type(exc).__name__)
            stop_error = self._safe_stop()
            if stop_error:
                reason += f"; safe stop incomplete: {stop_error}"
            self._to(State.FAULTED)
            reason = self._mark(writer, reason, loses_position(exc))
            raise CaptureFault(reason, None if current is None else current.index, exc) from exc
        except BaseException:
            # KeyboardInterrupt or a bug: still stop the motors and keep what was captured.
            self._safe_stop()
            self.state = State.FAULTED
            self._mark(writer, f"interrupted {_where(current, writer.done_indices)}")
            raise
        writer.mark_complete()
        self._to(State.DONE)
        return CaptureResult(str(writer.path), len(writer.done_indices), total)

    def _mark(self, writer: StackWriter, reason: str, position_lost: bool = False) -> str:
        """`mark_incomplete` for this run: its position is still lost if it never homed."""
        self.ended_with = reason
        return mark_incomplete(writer, reason, position_lost or (self.position_lost is not None and not self.homed))

    def _safe_stop(self) -> str | None:
        """Stop every motion; returns what could not be stopped (None when all stopped)."""
        try:
            self.hardware.safe_stop()
        except Exception as exc:  # noqa: BLE001 - the stop must not mask the original fault
            logger.error("safe stop incomplete: %s", exc)
            return f"{type(exc).__name__}: {exc}"
        return None


def mark_incomplete(writer: StackWriter, reason: str, position_lost: bool = False) -> str:
    """Record `reason` in the stack; the reason, with why it could not be recorded if the
    manifest could not be written (a full or read-only disk): the fault still goes up."""
    try:
        writer.mark_incomplete(reason, position_lost)
    except OSError as exc:
        logger.error("stack %s: the incomplete reason could not be recorded: %s", writer.path, exc)
        return f"{reason}; the stack's manifest could not record this ({exc.strerror or exc})"
    return reason


def loses_position(exc: BaseException) -> bool:
    """A fault after which the winch controller's position is not the base's: an alarm that cut
    the motion (grblHAL then reports only Alarm:11 after its reset), or a refused homing."""
    return isinstance(exc, PositionLost) or (isinstance(exc, GrblAlarm) and alarm_loses_position(exc.code))


def _where(current: Shot | None, done: set[int]) -> str:
    """Where a capture stopped, for its incomplete reason: a fault raised once the shot was
    written (e.g. a signal) is "after" it."""
    if current is None:
        return "before the first shot"
    when = "after" if current.index in done else "at"
    return f"{when} shot {current.index} (stack {current.stack}, {current.sector_deg:.0f} deg, shot {current.shot_in_stack})"


def tag_sigmas(settings: CaptureSettings, measured: MeasuredPose) -> dict[str, float]:
    """The tag's prior sigmas: the `capture` section's (encoders and arm chain) combined with
    what the model's parameter uncertainty gives this pose (`MeasuredPose.uncertainty`), so a
    tilt computed from an uncertain centre of mass is not trusted like a measured one."""
    u = measured.uncertainty
    pos, rot = (0.0, 0.0) if u is None else (u.position_sigma_m, u.rotation_sigma_deg)
    return {"position_m": math.hypot(settings.pose_prior_position_m, pos),
            "rotation_deg": math.hypot(settings.pose_prior_rotation_deg, rot)}


def _record(shot: Shot, sol: ShotSolution, measured: MeasuredPose, settings: CaptureSettings) -> dict:
    return {
        "stack": shot.stack,
        "sector_deg": shot.sector_deg,
        "shot_in_stack": shot.shot_in_stack,
        "world_T_cam": measured.world_T_cam.tolist(),
        "world_T_cam_source": "encoders",
        "tilt_source": measured.tilt_source,
        "pose_prior_sigmas": tag_sigmas(settings, measured),
        "world_R_base": measured.world_R_base.tolist(),
        "world_T_cam_commanded": sol.world_T_cam.tolist(),
        "base_xyz_m": measured.base_xyz_m.tolist(),
        "joints_rad": measured.joints_rad.tolist(),
        "cable_lengths_m": measured.cable_lengths_m.tolist(),
        "base_xyz_m_commanded": sol.base_xyz_m.tolist(),
        "joints_rad_commanded": sol.joints_rad.tolist(),
    }
