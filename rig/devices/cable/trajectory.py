"""Straight-line base moves split into short G1 segments (pure maths, no I/O).

The base moves along the straight line from `start_xyz_m` to `goal_xyz_m` (world frame, m)
with a trapezoidal speed profile (triangular when the move is too short to reach the speed
limit) that starts and ends at rest. The line is cut into equal pieces of at most `segment_m`;
each piece becomes one `Segment`: its end point, the time the profile spends on it, the cable
lengths at its end and the grbl feed rate that makes all four winches finish it together in
that time. grbl interpolates all axes linearly inside a block, and its feed rate is the speed
along the combined axis vector, so F = |delta axis_mm| / duration_s * 60 (mm/min).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.devices.cable.kinematics import CableRobotGeometry, cable_lengths_m, check_workspace_points, format_xyz
from rig.core.errors import LimitError

_MIN_DISTANCE_M = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class Segment:
    """One G1 block of a planned move.

    start_xyz_m / end_xyz_m: (3,) float64 base positions (world frame, m) at the segment ends.
    duration_s: time the speed profile spends on the segment.
    cable_lengths_m: (4,) float64 cable lengths (m) at `end_xyz_m`.
    feed_mm_min: grbl feed rate (mm/min along the 4-axis vector) for the block.
    """

    start_xyz_m: np.ndarray
    end_xyz_m: np.ndarray
    duration_s: float
    cable_lengths_m: np.ndarray
    feed_mm_min: float

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.end_xyz_m - self.start_xyz_m))

    @property
    def mean_speed_m_s(self) -> float:
        return self.length_m / self.duration_s


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    """Trapezoidal (or triangular) rest-to-rest profile over `distance_m`.

    peak_speed_m_s: cruise speed reached (<= the limit); accel_m_s2: the acceleration used;
    accel_time_s: duration of the acceleration (and of the deceleration) phase.
    """

    distance_m: float
    peak_speed_m_s: float
    accel_m_s2: float
    accel_time_s: float
    total_time_s: float

    @classmethod
    def plan(cls, distance_m: float, max_speed_m_s: float, max_accel_m_s2: float) -> SpeedProfile:
        if not (max_speed_m_s > 0 and math.isfinite(max_speed_m_s)):
            raise ValueError(f"max_speed_m_s must be > 0, got {max_speed_m_s}")
        if not (max_accel_m_s2 > 0 and math.isfinite(max_accel_m_s2)):
            raise ValueError(f"max_accel_m_s2 must be > 0, got {max_accel_m_s2}")
        if distance_m < 0:
            raise ValueError(f"distance_m must be >= 0, got {distance_m}")
        peak = min(max_speed_m_s, math.sqrt(max_accel_m_s2 * distance_m))
        t_acc = peak / max_accel_m_s2
        d_acc = 0.5 * max_accel_m_s2 * t_acc**2
        cruise = (distance_m - 2 * d_acc) / peak if peak > 0 else 0.0
        return cls(distance_m, peak, max_accel_m_s2, t_acc, 2 * t_acc + max(cruise, 0.0))

    def time_at(self, s_m: float) -> float:
        """Time (s) at which the profile has covered distance `s_m` (0 <= s_m <= distance_m)."""
        s = min(max(s_m, 0.0), self.distance_m)
        a, v, t_acc = self.accel_m_s2, self.peak_speed_m_s, self.accel_time_s
        d_acc = 0.5 * a * t_acc**2
        if s <= d_acc:
            return math.sqrt(2 * s / a)
        if s <= self.distance_m - d_acc:
            return t_acc + (s - d_acc) / v
        remaining = self.distance_m - s
        return self.total_time_s - math.sqrt(max(2 * remaining / a, 0.0))


def plan_line(
    geom: CableRobotGeometry,
    start_xyz_m: np.ndarray,
    goal_xyz_m: np.ndarray,
    max_speed_m_s: float,
    max_accel_m_s2: float,
    segment_m: float = 0.02,
) -> tuple[Segment, ...]:
    """Segments of the straight move start -> goal (empty if they coincide). The last segment
    ends exactly at `goal_xyz_m`. Does not check the workspace (see `check_path`)."""
    start = np.array(start_xyz_m, dtype=np.float64).reshape(3)
    goal = np.array(goal_xyz_m, dtype=np.float64).reshape(3)
    if not (segment_m > 0 and math.isfinite(segment_m)):
        raise ValueError(f"segment_m must be > 0, got {segment_m}")
    distance = float(np.linalg.norm(goal - start))
    profile = SpeedProfile.plan(distance, max_speed_m_s, max_accel_m_s2)
    if distance < _MIN_DISTANCE_M:
        return ()
    n = max(1, math.ceil(distance / segment_m - 1e-9))
    fractions = np.linspace(0.0, 1.0, n + 1)
    points = start + fractions[:, None] * (goal - start)
    points[-1] = goal
    lengths = cable_lengths_m(geom, points)  # (n + 1, 4)
    times = [profile.time_at(f * distance) for f in fractions]
    times[-1] = profile.total_time_s
    segments = []
    for k in range(n):
        duration = times[k + 1] - times[k]
        delta_axis_mm = float(np.linalg.norm(lengths[k + 1] - lengths[k])) * 1000.0
        feed = delta_axis_mm / duration * 60.0
        segments.append(Segment(points[k].copy(), points[k + 1].copy(), duration, lengths[k + 1].copy(), feed))
    for seg in segments:
        for arr in (seg.start_xyz_m, seg.end_xyz_m, seg.cable_lengths_m):
            arr.setflags(write=False)
    return tuple(segments)


def check_path(geom: CableRobotGeometry, segments: tuple[Segment, ...], sample_m: float = 0.005) -> None:
    """Raise `LimitError` if any sample (spacing <= `sample_m`, both ends included) along the
    segments leaves the workspace; the message names the sample and the violated limit."""
    samples, where = [], []
    for index, seg in enumerate(segments):
        n = max(1, math.ceil(seg.length_m / sample_m))
        f = np.linspace(0.0, 1.0, n + 1)[1 if index else 0:, None]  # a segment starts where the last ended
        samples.append(seg.start_xyz_m + f * (seg.end_xyz_m - seg.start_xyz_m))
        where.extend([index] * len(f))
    if not samples:
        return
    points = np.concatenate(samples)
    for p, index, check in zip(points, where, check_workspace_points(geom, points)):  # one batched statics solve
        if not check.ok:
            goal = segments[-1].end_xyz_m
            raise LimitError(
                f"path to {format_xyz(goal)} m leaves the workspace at {format_xyz(p)} m "
                f"(segment {index}): {check.reason}"
            )
