"""Which image pairs to match. Pure functions over pose priors; every pair is (i, j) with i < j,
returned sorted.

- `exhaustive_pairs(n)`: all n (n - 1) / 2 pairs.
- `sequential_pairs(n, window)`: each image with the next `window` images (video, strips).
- `pairs_from_pose_priors(world_T_cams, config)`: views that overlap by their pose tags: camera
  centres within `max_centre_distance_m` and optical axes within `max_axis_angle_deg`
  (optionally only each view's `max_neighbours` nearest).
- `pairs_from_frustum_overlap(...)`: views that see a common part of the scene: the fraction of
  given scene points (e.g. samples of the plant's bounding box) visible in both images.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

logger = logging.getLogger(__name__)

Pair = tuple[int, int]


@dataclass(frozen=True, slots=True)
class PosePriorPairsConfig:
    """max_centre_distance_m: camera centres at most this far apart (metres).
    max_axis_angle_deg: optical axes (camera +z in the world) at most this angle apart.
    max_neighbours: keep only each view's nearest this-many qualifying partners (by centre
        distance; a pair is kept if either view selects it); 0 = keep all."""

    max_centre_distance_m: float = 0.5
    max_axis_angle_deg: float = 60.0
    max_neighbours: int = 0

    def __post_init__(self) -> None:
        if not self.max_centre_distance_m > 0:
            raise ValueError(f"max_centre_distance_m must be > 0, got {self.max_centre_distance_m}")
        if not 0 < self.max_axis_angle_deg <= 180:
            raise ValueError(f"max_axis_angle_deg must be in (0, 180], got {self.max_axis_angle_deg}")
        if self.max_neighbours < 0:
            raise ValueError(f"max_neighbours must be >= 0, got {self.max_neighbours}")


@dataclass(frozen=True, slots=True)
class FrustumOverlapConfig:
    """min_shared_fraction: |seen by both| / min(|seen by i|, |seen by j|) needed for a pair.
    near_m, far_m: depth range in which a point counts as seen. margin_px: a point must project
    at least this far inside the image border."""

    min_shared_fraction: float = 0.3
    near_m: float = 0.01
    far_m: float = 1e3
    margin_px: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.min_shared_fraction <= 1:
            raise ValueError(f"min_shared_fraction must be in (0, 1], got {self.min_shared_fraction}")
        if not 0 < self.near_m < self.far_m:
            raise ValueError(f"need 0 < near_m < far_m, got near_m={self.near_m}, far_m={self.far_m}")


def exhaustive_pairs(n: int) -> list[Pair]:
    """All pairs (i, j), 0 <= i < j < n."""
    if n < 0:
        raise ValueError(f"number of images must be >= 0, got {n}")
    return list(combinations(range(n), 2))


def sequential_pairs(n: int, window: int) -> list[Pair]:
    """(i, j) with 0 < j - i <= window: each image with its next `window` images."""
    if n < 0 or window < 1:
        raise ValueError(f"need n >= 0 and window >= 1, got n={n}, window={window}")
    return [(i, j) for i in range(n) for j in range(i + 1, min(n, i + window + 1))]


def _poses(world_T_cams: Sequence[np.ndarray]) -> np.ndarray:
    T = np.asarray(world_T_cams, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"world_T_cams must be a sequence of (4, 4) transforms, got shape {T.shape}")
    return T


def pairs_from_pose_priors(world_T_cams: Sequence[np.ndarray],
                           config: PosePriorPairsConfig = PosePriorPairsConfig()) -> list[Pair]:
    """Pairs whose pose priors overlap: centres close and optical axes similar (see config)."""
    T = _poses(world_T_cams)
    n = len(T)
    if n < 2:
        return []
    centres = T[:, :3, 3]
    axes = T[:, :3, 2] / np.linalg.norm(T[:, :3, 2], axis=1, keepdims=True)
    dist = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    angle = np.degrees(np.arccos(np.clip(axes @ axes.T, -1.0, 1.0)))
    ok = (dist <= config.max_centre_distance_m) & (angle <= config.max_axis_angle_deg)
    np.fill_diagonal(ok, False)
    if config.max_neighbours:
        keep = np.zeros_like(ok)
        for i in range(n):
            cand = np.flatnonzero(ok[i])
            nearest = cand[np.argsort(dist[i, cand], kind="stable")[: config.max_neighbours]]
            keep[i, nearest] = True
        ok = keep | keep.T
    pairs = [(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(ok, 1)))]
    logger.debug("pose priors: %d pairs among %d views", len(pairs), n)
    return pairs


def visible_points(world_T_cam: np.ndarray, K: np.ndarray, width_px: int, height_px: int,
                   points_world: np.ndarray, config: FrustumOverlapConfig = FrustumOverlapConfig()) -> np.ndarray:
    """(N,) bool: which (N, 3) world points lie in the camera's frustum (pinhole, no occlusion)."""
    cam_T_world = np.linalg.inv(world_T_cam)
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    pc = pts @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    z = pc[:, 2]
    in_depth = (z >= config.near_m) & (z <= config.far_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc @ K.T)[:, :2] / z[:, None]
    m = config.margin_px
    inside = (uv[:, 0] >= -0.5 + m) & (uv[:, 0] <= width_px - 0.5 - m) & (uv[:, 1] >= -0.5 + m) & (uv[:, 1] <= height_px - 0.5 - m)
    return in_depth & inside


def pairs_from_frustum_overlap(world_T_cams: Sequence[np.ndarray], K: np.ndarray, width_px: int, height_px: int,
                               scene_points_world: np.ndarray,
                               config: FrustumOverlapConfig = FrustumOverlapConfig()) -> list[Pair]:
    """Pairs whose frusta share at least `min_shared_fraction` of the visible scene points.

    K: (3, 3) shared camera matrix for images of width_px x height_px; scene_points_world (N, 3).
    """
    T = _poses(world_T_cams)
    vis = np.stack([visible_points(Ti, K, width_px, height_px, scene_points_world, config) for Ti in T]) \
        if len(T) else np.zeros((0, 0), bool)
    counts = vis.sum(axis=1)
    shared = vis.astype(np.int64) @ vis.T.astype(np.int64)
    pairs = []
    for i, j in combinations(range(len(T)), 2):
        smaller = min(counts[i], counts[j])
        if smaller > 0 and shared[i, j] / smaller >= config.min_shared_fraction:
            pairs.append((i, j))
    return pairs
