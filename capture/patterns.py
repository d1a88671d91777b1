"""Viewpoint patterns around a plant (pure geometry, no I/O).

A viewpoint is a camera centre and the point the optical axis goes through. Stacks sit on a
circle around the plant's vertical axis, one every `sector_deg`; each stack holds several
small-baseline shots at different heights, each aimed at its own point on the axis (so the tilt
changes from shot to shot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Viewpoint:
    """One planned shot.

    camera_centre_m, target_m: (3,) float64 world frame. stack: index of the stack (sector);
    shot_in_stack: index inside the stack, bottom (0) to top; sector_deg: the stack's azimuth.
    """

    stack: int
    shot_in_stack: int
    sector_deg: float
    camera_centre_m: np.ndarray
    target_m: np.ndarray


def circle_stacks(
    plant_xyz_m: np.ndarray,
    radius_m: float,
    sector_deg: float,
    shots: tuple[tuple[float, float], ...],
    start_deg: float = 0.0,
    arc_deg: float = 360.0,
) -> list[list[Viewpoint]]:
    """Stacks every `sector_deg` over `arc_deg` on a circle of `radius_m` around the plant.

    shots: per shot (camera height above the plant base, aim height above the plant base), m.
    Returns one list per stack, each ordered bottom to top."""
    if radius_m <= 0 or sector_deg <= 0 or not shots:
        raise ValueError("radius_m and sector_deg must be > 0 and shots non-empty")
    n_stacks = int(round(arc_deg / sector_deg))
    if arc_deg < 360.0 - 1e-9:
        n_stacks += 1  # an open arc includes both ends
    base = np.asarray(plant_xyz_m, dtype=np.float64)
    stacks = []
    for s in range(n_stacks):
        az = start_deg + s * sector_deg
        a = math.radians(az)
        horiz = np.array([math.cos(a), math.sin(a), 0.0])
        ordered = sorted(shots, key=lambda hs: hs[0])
        stack = [
            Viewpoint(s, k, az % 360.0, base + radius_m * horiz + np.array([0, 0, h]), base + np.array([0, 0, aim]))
            for k, (h, aim) in enumerate(ordered)
        ]
        stacks.append(stack)
    return stacks


def order_stacks(stacks: list[list[Viewpoint]], pattern: str) -> list[Viewpoint]:
    """Flatten stacks into shot order.

    "circle": every stack bottom to top (the paper's run): a large jump from the top of one
    stack to the bottom of the next. "zigzag": alternate bottom-to-top and top-to-bottom so that
    consecutive shots are always neighbours (the paper's recommendation: no sudden large pose
    changes)."""
    if pattern == "circle":
        return [v for stack in stacks for v in stack]
    if pattern == "zigzag":
        out: list[Viewpoint] = []
        for i, stack in enumerate(stacks):
            out.extend(stack if i % 2 == 0 else stack[::-1])
        return out
    raise ValueError(f"unknown pattern {pattern!r} (expected 'circle' or 'zigzag')")


def largest_step_m(viewpoints: list[Viewpoint]) -> float:
    """Largest camera-centre jump between consecutive shots (m)."""
    if len(viewpoints) < 2:
        return 0.0
    c = np.array([v.camera_centre_m for v in viewpoints])
    return float(np.max(np.linalg.norm(np.diff(c, axis=0), axis=1)))
