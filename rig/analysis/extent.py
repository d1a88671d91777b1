"""The extent of a surface from the points a reconstruction found on it (pure: points in, numbers
out).

A point of a structure-from-motion cloud is the centre of an image feature matched across views.
The feature describes a patch around it, and a patch that crosses a leaf's outline sees another
background in every view and does not match, so the outermost points lie inside the true outline
by about a patch radius; SIFT's detector spaces its features by about their patch size. So each
point is taken to stand for the surface within the cloud's own point spacing (the median distance
to the nearest other point) around it, and the extents are those of the points grown by that
radius: a hull is the hull of the points' balls, a width gains the radius at both ends.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, cKDTree


def sphere_directions(count: int) -> np.ndarray:
    """(count, 3) float64 unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(count) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / count)
    azimuth = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.column_stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)])


# The ball a point is grown by, as the polytope of 100 directions inscribed in it: its mean width,
# which sets how far a grown hull reaches out, is about 1 % short of the ball's.
_BALL = sphere_directions(100)


def point_spacing(points: np.ndarray) -> float:
    """The median distance from each of (N, D) points to its nearest other point (0 for fewer
    than 2 points)."""
    if points.shape[0] < 2:
        return 0.0
    distance, _ = cKDTree(points).query(points, 2)
    return float(np.median(distance[:, 1]))


def grown_hull_volume(point_sets: list[np.ndarray], radius: float, floor_z: float | None = None) -> float:
    """Volume of the convex hull of every point of the (N_i, 3) sets grown by a ball of `radius`;
    floor_z: the grown points are kept at or above this height (a plant's hull ends at its tray).
    Raises QhullError or ValueError for degenerate input (fewer than 4 points, all in a plane)."""
    points = np.vstack(point_sets)
    if points.shape[0] < 4:
        raise ValueError(f"{points.shape[0]} points: a hull needs 4")
    hull = ConvexHull(points)
    if radius <= 0:
        return float(hull.volume)
    corners = points[hull.vertices]  # the hull of the grown points is the hull of its grown vertices
    grown = (corners[:, None, :] + radius * _BALL[None]).reshape(-1, 3)
    if floor_z is not None:
        grown[:, 2] = np.maximum(grown[:, 2], floor_z)
    return float(ConvexHull(np.vstack([corners, grown])).volume)


def largest_width(points_xy: np.ndarray) -> float:
    """The largest distance between two of (N, 2) points (over their convex hull's vertices).
    Raises QhullError or ValueError when the points do not span an area."""
    xy = points_xy[ConvexHull(points_xy).vertices]
    return float(np.max(np.linalg.norm(xy[:, None] - xy[None], axis=2)))
