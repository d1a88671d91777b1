"""Motion of the simulated grbl controller's four axes (pure, no I/O): a queue of straight blocks
run one after another along the planned path, every axis linearly interpolated so all arrive
together, positions quantised to whole steps ($100..).

Speed along the path follows grbl's planner: each block runs at its feed capped by the axes' max
rates ($110..) and accelerates and decelerates at the block's acceleration (the axes' $120..
scaled to the block's direction, grbl's rule), planned so the axes can stop at the end of the
queued path. Junctions between blocks are taken at the lower of the two blocks' speeds (the
winch segments are nearly collinear, so grbl's junction-deviation limit does not bind). A feed
hold decelerates along the path at the same acceleration, which is what sets the stopping
distance v^2 / (2 a).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

N_AXES = 4
_EPS_MM = 1e-9
_TOL_MM = 1e-6  # distances below this are taken as reached


def axis_settings(*per_axis: Sequence[float]) -> dict[int, float]:
    """grbl's per-axis `$N` table from steps/mm ($100..), max rates mm/min ($110..),
    accelerations mm/s^2 ($120..) and max travels mm ($130..), 4 positive values each."""
    settings: dict[int, float] = {}
    for base, values in zip((100, 110, 120, 130), per_axis):
        arr = np.asarray(values, dtype=np.float64)
        if arr.shape != (N_AXES,) or not np.all(arr > 0):
            raise ValueError(f"settings ${base}..${base + N_AXES - 1} must be {N_AXES} positive values, got {values!r}")
        settings.update({base + i: float(v) for i, v in enumerate(arr)})
    return settings


@dataclass(slots=True)
class MotionBlock:
    """A queued move: target (4,) mm, feed along the combined axis vector (mm/min), jog or G-code;
    its length (mm) and acceleration (mm/s^2) along its direction are set when it is queued."""

    target_mm: np.ndarray
    rate_mm_min: float
    jog: bool
    length_mm: float = 0.0
    accel_mm_s2: float = 0.0


class AxisMotion:
    """True axis positions, the planner queue and the path speed. `settings` is the controller's
    live `$N` table. Time is simulated seconds; `advance(now)` runs the motion up to `now`."""

    def __init__(self, settings: dict[int, float]) -> None:
        self._settings = settings
        self.pos_mm = np.zeros(N_AXES)  # true (quantised) positions
        self.queue: deque[MotionBlock] = deque()
        self._active: MotionBlock | None = None
        self._start_mm = np.zeros(N_AXES)
        self._done_mm = 0.0  # distance run along the active block
        self._exit_mm_s: float | None = None  # cached planner exit speed of the active block
        self.speed_mm_s = 0.0
        self.holding = False  # feed hold: decelerating to (or stopped at) rest on the path
        self._t_s = 0.0

    @property
    def active_rate_mm_min(self) -> float | None:
        """Feed of the block being run (None when none is)."""
        return None if self._active is None else self._active.rate_mm_min

    def quantise(self, mm: np.ndarray) -> np.ndarray:
        steps = np.array([self._settings[100 + i] for i in range(N_AXES)])
        return np.round(mm * steps) / steps

    def planned_end(self) -> np.ndarray:
        """Where the axes will be once every queued block has run (mm)."""
        if self.queue:
            return self.queue[-1].target_mm.copy()
        if self._active is not None:
            return self._active.target_mm.copy()
        return self.pos_mm.copy()

    def rate(self, delta_mm: np.ndarray, requested_mm_min: float | None) -> float:
        """The feed for a move by `delta_mm`: the request (None = rapid) capped by every axis's max rate."""
        cap = self._scaled_limit(delta_mm, 110)
        return cap if requested_mm_min is None else min(requested_mm_min, cap)

    def _scaled_limit(self, delta_mm: np.ndarray, base: int) -> float:
        """grbl's limit along a direction: min over moving axes of setting[base+i] * |d| / |d_i|."""
        dist = float(np.linalg.norm(delta_mm))
        caps = [self._settings[base + i] * dist / abs(d) for i, d in enumerate(delta_mm) if abs(d) > 0]
        return min(caps) if caps else self._settings[base]

    def push(self, target_mm: np.ndarray, rate_mm_min: float, jog: bool, now_s: float) -> bool:
        """Queue a block from the planned end to `target_mm`; True if it has non-zero length."""
        delta = target_mm - self.planned_end()
        length = float(np.linalg.norm(delta))
        if length <= 0:
            return False
        self.queue.append(MotionBlock(target_mm, rate_mm_min, jog, length, self._scaled_limit(delta, 120)))
        self._exit_mm_s = None
        if self._active is None and not self.holding:
            self._t_s = now_s
            self._start_next()
        return True

    def _start_next(self) -> None:
        if self._active is None and self.queue:
            self._active = self.queue.popleft()
            self._start_mm = self.pos_mm.copy()
            self._done_mm = 0.0
            self._exit_mm_s = None

    def _exit_speed(self) -> float:
        """Highest speed (mm/s) at the end of the active block from which the rest of the queued
        path can still stop at its end (grbl's backward planner pass)."""
        if self._exit_mm_s is None:
            v = 0.0
            for block in reversed(self.queue):
                v = min(block.rate_mm_min / 60.0, math.sqrt(v * v + 2.0 * block.accel_mm_s2 * block.length_mm))
            self._exit_mm_s = min(v, self._active.rate_mm_min / 60.0)
        return self._exit_mm_s

    def advance(self, now_s: float) -> bool | None:
        """Run the motion up to simulated time `now_s`; returns the jog flag of the block still
        running, or None once the queue has run dry or a hold has brought the axes to rest."""
        dt = max(0.0, now_s - self._t_s)
        self._t_s = now_s
        while self._active is not None and dt > 0 and not (self.holding and self.speed_mm_s <= 0.0):
            act = self._active
            dt = self._run_phase(act, dt)
            frac = min(1.0, self._done_mm / act.length_mm)
            self.pos_mm = self.quantise(self._start_mm + frac * (act.target_mm - self._start_mm))
            if self._done_mm >= act.length_mm - _EPS_MM:
                self.pos_mm = self.quantise(act.target_mm)
                self._active = None
                self._start_next()
        if self._active is None:
            self.speed_mm_s = 0.0
        if self._active is None or (self.holding and self.speed_mm_s <= 0.0):
            return None
        return self._active.jog

    def _run_phase(self, act: MotionBlock, dt: float) -> float:
        """Advance the active block through one phase (accelerate, cruise, decelerate) or `dt`,
        whichever ends first; returns the time left."""
        a = act.accel_mm_s2
        v = self.speed_mm_s
        rem = act.length_mm - self._done_mm
        if rem <= _TOL_MM:
            self._done_mm = act.length_mm
            return dt
        if self.holding:
            return self._ramp(dt, v, -a, 0.0, rem)
        cruise = act.rate_mm_min / 60.0
        v_exit = self._exit_speed()
        must_brake = rem - (v * v - v_exit * v_exit) / (2.0 * a) <= _TOL_MM
        if must_brake or v > cruise * (1 + 1e-9):
            return self._ramp(dt, v, -a, v_exit if must_brake else cruise, rem)
        if v < cruise * (1 - 1e-9):
            target = min(cruise, math.sqrt(max(0.0, (2.0 * a * rem + v * v + v_exit * v_exit) / 2.0)))
            if target - v > 1e-9:
                return self._ramp(dt, v, a, target, rem)
            return self._ramp(dt, v, -a, v_exit, rem)  # at the meeting point: brake from here
        d_cruise = rem - (cruise * cruise - v_exit * v_exit) / (2.0 * a)
        t = min(dt, max(d_cruise, 0.0) / cruise)
        self._done_mm += cruise * t
        self.speed_mm_s = cruise
        return dt - t

    def _ramp(self, dt: float, v: float, accel: float, target: float, rem: float) -> float:
        """Change speed from `v` towards `target` at `accel` (mm/s^2, signed) for at most `dt`,
        ending early at the block's end (`rem` mm away); returns the time left."""
        t_ph = (target - v) / accel
        if t_ph <= 0.0:  # already at the target speed: run at it to the block's end
            if v <= 0.0:
                return 0.0  # at rest (a completed hold)
            t = min(dt, rem / v)
            self._done_mm += v * t
            return dt - t
        t = min(dt, t_ph)
        ds = v * t + 0.5 * accel * t * t
        reached = t >= t_ph
        if ds >= rem:  # the block ends inside this phase
            t = (math.sqrt(max(0.0, v * v + 2.0 * accel * rem)) - v) / accel
            ds, reached = rem, False
        self._done_mm += ds
        # a completed phase ends at its target exactly: v + a * (target - v) / a rounds to a
        # denormal speed above 0, and a hold then never came to rest (Hold:1 for ever)
        self.speed_mm_s = target if reached else max(0.0, v + accel * t)
        return dt - t

    def hold(self) -> None:
        """Feed hold: decelerate along the planned path to rest, keeping the rest for resuming."""
        self.holding = True

    def release(self, now_s: float) -> bool | None:
        """Cycle start after a completed hold: accelerate again along the rest of the path;
        returns the jog flag of the block that runs, or None when there is none."""
        self.holding = False
        self._t_s = now_s
        return None if self._active is None else self._active.jog

    @property
    def at_rest(self) -> bool:
        return self.speed_mm_s <= 0.0

    def stop(self) -> None:
        """Abort (reset, hard limit): the steps stop at once; drop the running block and the queue."""
        self._active = None
        self.queue.clear()
        self.speed_mm_s = 0.0
        self.holding = False
