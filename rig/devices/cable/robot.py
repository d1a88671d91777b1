"""The cable-suspended base: kinematics + trajectory planning on top of the grbl winch driver.

Homing is done with the base resting in its parking fixture, whose cable lengths
`park_lengths_m` are known from the fixture's measured pose: `$H` reels the four winches in
together until each cable's tension switch trips (the cable taut against the held base), then
pays out grbl's pull-off `$27`. No cable moves the base while it does, so the cycle agrees with
the cable geometry (homing one winch while the others hold would drag the base).

Axis convention (grbl's default homing direction, positive towards the switch): winch i is grbl
axis `controller.axes[i]`, positive reels cable in, and its machine position is
`axis_mm = ref_mm[i] - (L_i - park_lengths_m[i]) * 1000 / drum_scale`, where `ref_mm` is the machine position
of the switch trip point: the homed MPos read back after `$H` (minus the pull-off on stock grbl,
zero with HOMING_FORCE_SET_ORIGIN) plus the pull-off. grbl's soft-limit window [-$130.., 0]
is therefore the cable length range [L_park, L_park + max travel] on stock grbl (shifted by the
pull-off with HOMING_FORCE_SET_ORIGIN); with `$20=1` every target is checked against it before
any motion is sent, so the firmware's ALARM:2 is never the first line of defence.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

import numpy as np

from rig.devices.cable.grbl import GrblController
from rig.devices.cable.grbl_protocol import (
    ALARM_SUBSTATE_BIT,
    GRBL_AXES,
    GrblStatus,
    WinchSpec,
    alarm_message,
    loses_position,
)
from rig.devices.cable.kinematics import (
    CableRobotGeometry,
    base_position_from_lengths,
    format_xyz,
    require_reachable,
)
from rig.devices.cable.trajectory import check_path, plan_line
from rig.core.errors import EStop, HardwareFault, LimitError, RigError

logger = logging.getLogger(__name__)


class PositionLost(HardwareFault):
    """Homing refused: the winch controller lost its position with the base away from its
    parking fixture (an alarm during motion), so `$H` where the base hangs would set a wrong
    reference and tag every later shot with a wrong pose."""


class CableRobot:
    """The base. `park_lengths_m`: (4,) cable lengths (m), taut, with the base in its parking
    fixture; `winches`, if given, are checked against the controller's $100.. steps/mm when
    homing; measured lengths whose FK residual exceeds `fk_residual_tol_m` raise `LimitError`
    (a slipped cable); `drum_scale` is the cable really paid out per millimetre the controller
    counts (a drum-radius correction)."""

    def __init__(
        self,
        geometry: CableRobotGeometry,
        controller: GrblController,
        park_lengths_m: Sequence[float] | np.ndarray,
        *,
        winches: Sequence[WinchSpec] | None = None,
        segment_m: float = 0.02,
        stop_settle_s: float = 1.0,
        fk_residual_tol_m: float = 0.005,
        force_set_origin: bool = False,
        drum_scale: float = 1.0,
    ) -> None:
        home = np.array(park_lengths_m, dtype=np.float64)
        if home.shape != (4,) or not np.all(np.isfinite(home)) or np.any(home <= 0):
            raise ValueError(f"park_lengths_m must be 4 positive lengths (m), got {home.tolist()}")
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
        self._ref_mm: np.ndarray | None = None  # machine position of the switch trip points (homed)
        self._force_origin = bool(force_set_origin)  # the firmware build, for a controller homed earlier
        self._window_mm: tuple[np.ndarray, np.ndarray] | None = None  # grbl's soft limits, if on
        self._warned_no_alarm_code = False  # the $10 bit 10 warning, once per robot (checked before and at $H)

    @property
    def geometry(self) -> CableRobotGeometry:
        return self._geom

    @property
    def controller(self) -> GrblController:
        return self._ctrl

    @property
    def park_lengths_m(self) -> np.ndarray:
        return self._home_lengths_m

    @property
    def home_xyz_m(self) -> np.ndarray:
        """(3,) world-frame base position in the parking fixture, where homing is done."""
        return self._home_xyz_m.copy()

    @property
    def homed(self) -> bool:
        return self._ref_mm is not None

    @property
    def switch_mpos_mm(self) -> np.ndarray:
        """(4,) machine position (mm) of each winch's switch trip point, read at homing."""
        return self._ref().copy()

    def _ref(self) -> np.ndarray:
        if self._ref_mm is None:
            raise RigError(f"{self._ctrl.name} is not homed: the cable lengths are unknown until `home()`")
        return self._ref_mm

    def axes_mm_for_lengths(self, lengths_m: np.ndarray) -> np.ndarray:
        return self._ref() - (np.asarray(lengths_m, dtype=np.float64) - self._home_lengths_m) * 1000.0 / self._drum_scale

    def lengths_for_axes_mm(self, axes_mm: np.ndarray) -> np.ndarray:
        return self._home_lengths_m + self._drum_scale * (self._ref() - np.asarray(axes_mm, dtype=np.float64)) / 1000.0

    # -- commands ------------------------------------------------------------------------------
    def _alarm_code(self, status: GrblStatus) -> int | None:
        """The controller's alarm: its status report's Alarm:N (grblHAL with $10 bit 10), else the
        last ALARM:N this driver saw, else None (unknown)."""
        return status.substate if status.substate is not None else self._ctrl.alarm_code

    def check_homing(self, assume_parked: bool = False, position_lost: str | None = None) -> None:
        """Raise `PositionLost` if homing now would set a wrong reference (see `home`); nothing moves."""
        status = self._ctrl.status()
        if status.state == "Alarm" and self._alarm_code(status) != 2:
            self._check_homing_where_it_is(status, self._ctrl.settings(), assume_parked, position_lost)

    def _check_homing_where_it_is(self, status: GrblStatus, settings: dict, assume_parked: bool,
                                  position_lost: str | None) -> None:
        code = self._alarm_code(status)
        if assume_parked:
            return
        if loses_position(code) or position_lost is not None:
            why = (f"after ALARM:{code} ({alarm_message(code)})" if loses_position(code) else
                   f"(Alarm:{code}, as grblHAL reports after a reset) after the last capture lost the position: "
                   f"{position_lost}")
            raise PositionLost(
                f"{self._ctrl.name} is in Alarm {why}: the base was left away from its parking fixture, and homing "
                "where it hangs would set a wrong reference (every later pose tag would be off). Park the base in "
                "its fixture (jog it there or lower it by hand), then run again with --parked", code)
        if code is None and not int(settings.get(10, 0)) & ALARM_SUBSTATE_BIT and not self._warned_no_alarm_code:
            self._warned_no_alarm_code = True
            logger.warning("%s does not report its alarm code ($10 bit 10, alarm substate, is off): homing where the "
                           "base is, as after a power-up; set that bit so that rig can refuse to home a base left "
                           "away from its fixture by an alarm", self._ctrl.name)

    def home(self, timeout_s: float | None = None, park_speed_m_s: float = 0.05,
             park_accel_m_s2: float = 0.1, assume_parked: bool = False,
             position_lost: str | None = None) -> np.ndarray:
        """Check the winch settings (if `winches` were given), bring the base into its parking
        fixture if the controller still knows where it is (Idle: homed earlier, e.g. before a
        fault; `$H` with the base hanging elsewhere would trip every tension switch at once and
        give a wrong reference), run `$H`, read the homed origin (MPos) and the pull-off `$27`
        back, and the soft limits ($20, $130..); return the base position. A controller in
        Alarm is homed where it is (the base is in its fixture after a power-up) unless its alarm
        lost the position mid-motion (`grbl_protocol.loses_position`: `PositionLost`, unless the operator
        says with `assume_parked` that the base is back in its fixture); ALARM:2 (soft limit)
        keeps the position, so it is unlocked and parked first."""
        settings = self._ctrl.settings()
        if self._winches is not None:
            self._ctrl.check_steps_per_mm([w.steps_per_mm for w in self._winches], settings)
        pulloff = settings.get(27, 0.0)
        status = self._ctrl.status()
        if status.state == "Alarm" and self._alarm_code(status) == 2:  # soft limit: the position holds
            logger.info("%s: ALARM:2 (soft limit) keeps the position: unlocking to park before homing", self._ctrl.name)
            self._ctrl.unlock()
            status = self._ctrl.status()
        if status.state == "Alarm":
            self._check_homing_where_it_is(status, settings, assume_parked, position_lost)
        if status.state == "Idle":
            if self._ref_mm is None:  # homed by an earlier process: the origin its build sets
                self._ref_mm = np.full(4, pulloff if self._force_origin else 0.0)
            self._park(status, pulloff, park_speed_m_s, park_accel_m_s2, "homing")
        self._ref_mm = None
        self._known_xyz_m = None
        self._ctrl.home(timeout_s)
        origin = self._ctrl.status().mpos_mm
        self._ref_mm = origin + pulloff
        idx = [GRBL_AXES.index(a) for a in self._ctrl.axes]
        if settings.get(20):
            travel = np.array([settings[130 + i] for i in idx])
            self._window_mm = (-travel, np.zeros(4))
        else:
            self._window_mm = None
        logger.info("homed in the parking fixture: origin MPos %s mm, switch points %s mm",
                    np.round(origin, 3).tolist(), np.round(self._ref_mm, 3).tolist())
        self._stop_event.clear()
        return self.position_m()

    def park(self, max_speed_m_s: float, max_accel_m_s2: float) -> np.ndarray:
        """Bring the homed base back into its parking fixture (where `home` left it, the pull-off
        `$27` from the switch points) and return its position: a base left hanging over the bed
        would be homed where it hangs after a power cut (grblHAL powers up asking for `$H`)."""
        if not self.homed:
            raise HardwareFault(f"{self._ctrl.name}: cannot park a base that is not homed (its position is unknown)")
        return self._park(self._ctrl.status(), self._ctrl.settings().get(27, 0.0), max_speed_m_s, max_accel_m_s2,
                          "parking")

    def _park(self, status: GrblStatus, pulloff_mm: float, speed_m_s: float, accel_m_s2: float, why: str) -> np.ndarray:
        parked = base_position_from_lengths(self._geom, self._home_lengths_m + self._drum_scale * pulloff_mm / 1000.0,
                                            self._home_xyz_m)
        here = self._position_from_status(status)
        if np.linalg.norm(here - parked) <= 1e-3:
            return here
        logger.info("%s: base at %s m, returning to its parking fixture", why, format_xyz(here))
        return self.move_to(parked, speed_m_s, accel_m_s2, self._ctrl_timeout_for(here, parked, speed_m_s))

    @staticmethod
    def _ctrl_timeout_for(start: np.ndarray, end: np.ndarray, speed_m_s: float) -> float:
        """A generous timeout (s) for a straight move at `speed_m_s`."""
        return 30.0 + 4.0 * float(np.linalg.norm(end - start)) / speed_m_s

    def check_soft_limits(self, axes_mm: np.ndarray, what: str) -> None:
        """`LimitError` if the controller's soft limits are on and `axes_mm` lies outside them."""
        if self._window_mm is None:
            return
        lo, hi = self._window_mm
        bad = np.nonzero((axes_mm < lo - 1e-6) | (axes_mm > hi + 1e-6))[0]
        if bad.size:
            i = int(bad[0])
            length = self.lengths_for_axes_mm(axes_mm)[i]
            lmin, lmax = sorted(self.lengths_for_axes_mm(np.stack([lo, hi]))[:, i])
            raise LimitError(
                f"{what}: winch {i} ({self._ctrl.axes[i]}) cable {length:.4f} m (axis {axes_mm[i]:.3f} mm) outside "
                f"the controller's soft limits [{lo[i]:.1f}, {hi[i]:.1f}] mm = cable [{lmin:.4f}, {lmax:.4f}] m"
            )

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
        for seg in segments:
            self.check_soft_limits(self.axes_mm_for_lengths(seg.cable_lengths_m), f"move to {format_xyz(target)} m")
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
                raise EStop(f"move to {format_xyz(target)} m stopped by stop()/interrupt(): {exc}") from exc
            raise
        if self._stop_event.is_set():
            raise EStop(f"move to {format_xyz(target)} m stopped by stop()/interrupt()")
        return self.position_m()

    def position_m(self) -> np.ndarray:
        """(3,) world-frame base position from the measured axis positions (FK)."""
        status = self._ctrl.status()
        return self._position_from_status(status)

    def cable_lengths_m(self) -> np.ndarray:
        """(4,) measured cable lengths (m)."""
        return self.lengths_for_axes_mm(self._ctrl.status().mpos_mm)

    def interrupt(self) -> None:
        """End a move in progress in another thread (it raises `EStop`) without touching the
        controller: blocks already in grbl's planner keep running until `stop()`."""
        self._stop_event.set()
        self._known_xyz_m = None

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
