"""The tray or soil plane of a point cloud, fitted robustly (RANSAC on three-point samples, then a
least-squares refit on the inliers), and the tray frame the plant metrics are measured in.

Pure numpy (a dozen lines of sampling did not earn a dependency: scikit-learn's RANSACRegressor
fits z = f(x, y), which breaks down for planes seen edge-on in an arbitrary gauge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.analysis.errors import AnalysisError
from rig.core.arrays import check_array


@dataclass(frozen=True, slots=True)
class Plane:
    """normal . x = offset. normal: (3,) float64 unit vector, pointing to the side the cameras are
    on (up, for a tray); inliers: (N,) bool over the points the plane was fitted to;
    threshold: inlier distance used (the cloud's length unit)."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray
    threshold: float

    def heights(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distances of (N, 3) points above the plane (along the normal)."""
        return np.asarray(points, np.float64) @ self.normal - self.offset

    def tilt_deg(self, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> float:
        """Angle between the normal and `up`, degrees."""
        return float(np.degrees(np.arccos(np.clip(self.normal @ up, -1.0, 1.0))))


@dataclass(frozen=True, slots=True)
class PlaneConfig:
    """RANSAC settings. threshold_m: inlier distance for metric clouds; threshold_fraction: for
    unitless clouds, the inlier distance as a fraction of the cloud's robust extent (the 2-98
    percentile box's diagonal); max_tilt_deg: in a metric (z-up) frame, reject planes whose normal
    is further than this from +z (None: any orientation)."""

    threshold_m: float = 0.003
    threshold_fraction: float = 0.005
    iterations: int = 400
    max_tilt_deg: float | None = 30.0
    seed: int = 0


def _svd_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[2]
    return normal, float(normal @ centre)


def robust_extent(points: np.ndarray) -> float:
    """Diagonal of the 2-98 percentile box of (N, 3) points (0 for fewer than 2 points)."""
    if points.shape[0] < 2:
        return 0.0
    lo, hi = np.percentile(points, [2, 98], axis=0)
    return float(np.linalg.norm(hi - lo))


def fit_plane(points: np.ndarray, toward: np.ndarray | None, metric: bool, config: PlaneConfig = PlaneConfig()) -> Plane:
    """The plane with the most inliers among `config.iterations` three-point samples, refit by
    least squares on its inliers (twice, re-selecting inliers). The normal points up (+z) in a
    metric frame (z up by definition, whatever cameras.json says), towards `toward` ((3,) a point
    on the upper side: the mean camera centre) for a plane steeper than 60 degrees there and in
    an arbitrary gauge, else to the side with most points. Raises AnalysisError for fewer than 3
    points."""
    check_array("points", points, (None, 3))
    n = points.shape[0]
    if n < 3:
        raise AnalysisError(f"a plane needs at least 3 points, the cloud has {n}")
    threshold = config.threshold_m if metric else config.threshold_fraction * max(robust_extent(points), 1e-12)
    rng = np.random.default_rng(config.seed)
    samples = rng.integers(0, n, size=(config.iterations, 3))
    a, b, c = points[samples[:, 0]], points[samples[:, 1]], points[samples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals = normals[ok] / norms[ok, None]
    offsets = np.einsum("ij,ij->i", normals, a[ok])
    if metric and config.max_tilt_deg is not None:
        upright = np.abs(normals[:, 2]) >= np.cos(np.radians(config.max_tilt_deg))
        normals, offsets = normals[upright], offsets[upright]
    if normals.shape[0] == 0:
        raise AnalysisError(f"no plane candidate among {n} points (collinear, or no near-horizontal plane in a z-up frame)")
    best_count, best = -1, None
    for start in range(0, normals.shape[0], 64):  # chunks bound the (64, N) distance buffer
        d = np.abs(normals[start:start + 64] @ points.T - offsets[start:start + 64, None])
        counts = (d < threshold).sum(axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best = int(counts[k]), (normals[start + k], offsets[start + k])
    normal, offset = best
    inliers = np.abs(points @ normal - offset) < threshold
    for _ in range(2):
        if inliers.sum() < 3:
            break
        normal, offset = _svd_plane(points[inliers])
        inliers = np.abs(points @ normal - offset) < threshold
    if metric and (toward is None or abs(normal[2]) >= 0.5):  # a z-up frame says which side is up
        flip = normal[2] < 0
    elif toward is not None:
        flip = float(normal @ np.asarray(toward, np.float64) - offset) < 0
    else:
        flip = np.median(points @ normal - offset) < 0
    if flip:
        normal, offset = -normal, -offset
    return Plane(normal, float(offset), inliers, float(threshold))


def tray_frame(plane: Plane, origin: np.ndarray, metric: bool) -> np.ndarray:
    """(4, 4) tray_T_world: z along the plane normal (height above the plane), origin at the foot
    of `origin` (the plant's base) on the plane, x along the world x axis projected into the plane
    (so a metric scan keeps its bed orientation). Scans of one plant on different nights thereby
    share one frame: the robot's world frame, with each night's own tray plane as z = 0."""
    z = plane.normal
    ref = np.array([1.0, 0.0, 0.0]) if metric or abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - (ref @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    o = np.asarray(origin, np.float64)
    foot = o - (o @ z - plane.offset) * z
    R = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ foot
    return T
