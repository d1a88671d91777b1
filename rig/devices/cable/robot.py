"""The cable-suspended base: kinematics + trajectory planning on top of the grbl winch driver.

Axis convention: winch i is grbl axis `controller.axes[i]`; its position in mm is the cable
paid out since homing, `axis_mm = (L_i - home_lengths_m[i]) * 1000`. Homing (`$H`) zeroes the
axes with the base at the position whose cable lengths are `home_lengths_m`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

import numpy as np

from rig.devices.cable.grbl import GrblController
from rig.devices.cable.grbl_protocol import GrblStatus, WinchSpec
from rig.devices.cable.kinematics import (
    CableRobotGeometry,
    base_position_from_lengths,
    format_xyz,
    require_reachable,
)
from rig.devices.cable.trajectory import check_path, plan_line
from rig.core.errors import EStop, LimitError, RigError

logger = logging.getLogger(__name__)


class CableRobot:
    """The base. `home_lengths_m`: (4,) cable lengths (m) at the homed position; `winches`, if
    given, are checked against the controller's $100.. steps/mm when homing; measured lengths
    whose FK residual exceeds `fk_residual_tol_m` raise `LimitError` (a slipped cable); `drum_scale`
    is the cable really paid out per millimetre the controller counts (a drum-radius correction)."""

    def __init__(
        self,
        geometry: CableRobotGeometry,
        controller: GrblController,
        home_lengths_m: Sequence[float] | np.ndarray,
        *,
        winches: Sequence[WinchSpec] | None = None,
        segment_m: float = 0.02,
        stop_settle_s: float = 1.0,
        fk_residual_tol_m: float = 0.005,
        drum_scale: float = 1.0,
    ) -> None:
        home = np.array(home_lengths_m, dtype=np.float64)
        if home.shape != (4,) or not np.all(np.isfinite(home)) or np.any(home <= 0):
            raise ValueError(f"home_lengths_m must be 4 positive lengths (m), got {home.tolist()}")
        if len(controller.axes) != 4:
            raise ValueError(f"the cable robot needs a 4-axis controller, got axes {controller.axes!r}")
        if winches is not None and len(winches) != 4:
            raise ValueError(f"need 4 winch specs, got {len(winches)}")
        if segment_m <= 0:
            raise ValueError(f"segment_m must be > 0, got {segment_m}")
        home.setflags(write=False)
        self._drum_scale = float(drum_scale)  # metres of cable per metre the controller counts
        self._geom = geometry
        self._ctrl = controller
        self._home_lengths_m = home
        self._home_xyz_m = base_position_from_lengths(geometry, home)
        require_reachable(geometry, self._home_xyz_m)
        self._winches = tuple(winches) if winches is not None else None
        self._segment_m = float(segment_m)
        self._stop_settle_s = float(stop_settle_s)
        self._fk_tol_m = float(fk_residual_tol_m)
        self._stop_event = threading.Event()
        self._known_xyz_m: np.ndarray | None = None  # last position read or reached

    @property
    def geometry(self) -> CableRobotGeometry:
        return self._geom

    @property
    def controller(self) -> GrblController:
        return self._ctrl

    @property
    def home_lengths_m(self) -> np.ndarray:
        return self._home_lengths_m

    @property
    def home_xyz_m(self) -> np.ndarray:
        """(3,) world-frame base position at which homing zeroes the axes."""
        return self._home_xyz_m.copy()

    def axes_mm_for_lengths(self, lengths_m: np.ndarray) -> np.ndarray:
        return (np.asarray(lengths_m, dtype=np.float64) - self._home_lengths_m) * 1000.0 / self._drum_scale

    def lengths_for_axes_mm(self, axes_mm: np.ndarray) -> np.ndarray:
        return self._home_lengths_m + self._drum_scale * np.asarray(axes_mm, dtype=np.float64) / 1000.0

    # -- commands ------------------------------------------------------------------------------
    def home(self, timeout_s: float | None = None) -> np.ndarray:
        """Check the winch settings (if `winches` were given), run `$H`, return the position."""
        if self._winches is not None:
            self._ctrl.check_steps_per_mm([w.steps_per_mm for w in self._winches])
        self._ctrl.home(timeout_s)
        self._stop_event.clear()
        return self.position_m()

    def move_to(
        self, xyz_m: Sequence[float] | np.ndarray, max_speed_m_s: float, max_accel_m_s2: float, timeout_s: float,
        com_m: np.ndarray | None = None,
    ) -> np.ndarray:
        """Move the base in a straight line to `xyz_m` (3,) world frame and return the measured
        position once the controller is idle. `com_m` (3,) base frame: the suspended mass's centre
        at the target (the arm's pose moves it), which sets the tilt the lengths are planned for.

        The target and the whole path are checked first (`LimitError`, before any motion byte
        is sent). Raises `EStop` if `stop()` interrupts the move, `GrblError`/`GrblAlarm`/
        `DeviceTimeout`/`PortLost` from the controller.
        """
        target = np.array(xyz_m, dtype=np.float64).reshape(3)
        geom = self._geom if com_m is None or self._geom.com_m is None else self._geom.with_com(com_m)
        require_reachable(geom, target)
        start = self._known_xyz_m.copy() if self._known_xyz_m is not None else self.position_m()
        segments = plan_line(geom, start, target, max_speed_m_s, max_accel_m_s2, self._segment_m)
        check_path(geom, segments)
        deadline = time.monotonic() + timeout_s
        self._ctrl.clear_emergency_stop()  # a new move is the operator's decision to go on
        self._stop_event.clear()
        self._known_xyz_m = None
        logger.debug("moving base %s -> %s m in %d segments", format_xyz(start), format_xyz(target), len(segments))
        try:
            self._ctrl.select_absolute_mm()
            for seg in segments:
                if self._stop_event.is_set():
                    break
                self._ctrl.move_linear(self.axes_mm_for_lengths(seg.cable_lengths_m), seg.feed_mm_min)
            if not self._stop_event.is_set():
                self._ctrl.wait_idle(max(deadline - time.monotonic(), 0.0), cancel=self._stop_event)
        except RigError as exc:
            if self._stop_event.is_set():
                raise EStop(f"move to {format_xyz(target)} m stopped by stop(): {exc}") from exc
            raise
        if self._stop_event.is_set():
            raise EStop(f"move to {format_xyz(target)} m stopped by stop()")
        return self.position_m()

    def position_m(self) -> np.ndarray:
        """(3,) world-frame base position from the measured axis positions (FK)."""
        status = self._ctrl.status()
        return self._position_from_status(status)

    def cable_lengths_m(self) -> np.ndarray:
        """(4,) measured cable lengths (m)."""
        return self.lengths_for_axes_mm(self._ctrl.status().mpos_mm)

    def pause(self) -> None:
        """Feed hold: decelerate and hold; `resume()` continues the move."""
        self._ctrl.feed_hold()

    def resume(self) -> None:
        """Cycle start after a `pause()`."""
        self._ctrl.cycle_start()

    def stop(self) -> None:
        """Emergency stop: feed hold, wait (up to `stop_settle_s`) for the hold to complete so
        the position is kept, then soft reset (flushes the planner). A move in progress in
        another thread raises `EStop`. If the reset caught the winches moving, the controller
        reports ALARM:3 and must be homed again."""
        self._stop_event.set()
        self._known_xyz_m = None
        self._ctrl.emergency_stop(self._stop_settle_s)
        if self._ctrl.alarm_code is not None:
            logger.warning("stop: winch controller in ALARM:%s after the reset; home again", self._ctrl.alarm_code)

    # -- helpers -------------------------------------------------------------------------------
    def _position_from_status(self, status: GrblStatus) -> np.ndarray:
        lengths = self.lengths_for_axes_mm(status.mpos_mm)
        guess = self._known_xyz_m if self._known_xyz_m is not None else self._home_xyz_m
        try:
            xyz = base_position_from_lengths(self._geom, lengths, guess, residual_tol_m=self._fk_tol_m)
        except LimitError as exc:
            raise LimitError(f"measured winch positions {np.round(status.mpos_mm, 3).tolist()} mm: {exc}") from exc
        self._known_xyz_m = xyz.copy()
        return xyz
