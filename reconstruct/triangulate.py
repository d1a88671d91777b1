"""Multi-view triangulation of tracks with known camera poses, and landmark filtering.

Each track is triangulated by the linear DLT over all its observations in posed cameras, in
undistorted normalised image coordinates and a world frame recentred and rescaled on the camera
centres (Hartley-style conditioning). A landmark is then tested, in this order:

1. `too_few_measurements`: fewer than `min_measurements` observations in posed cameras;
2. `cheirality`: non-positive depth in some observing camera;
3. `reprojection`: some observation reprojects further than `max_reprojection_error_px`
   (undistorted pixels);
4. `small_angle`: the largest angle between its viewing rays is below
   `min_triangulation_angle_deg`.

Tests 2 and 3 first try to save the track: the worst observation (negative depth counts as the
worst) is removed and the point re-triangulated while more than `min_measurements` remain
(`drop_bad_observations`); the removed observations are counted.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from reconstruct.errors import InputError
from reconstruct.types import Features, Landmarks, Track, stack_observations, tracks_from_rows
from rig.core.camera import Intrinsics
from rig.core.geometry import invert_transform, normalized_points, ray_angles_deg, triangulate_dlt

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class TriangulationConfig:
    """Landmark filters (defaults follow the first paper's back end: minimum measurements and
    cheirality, plus the usual reprojection and parallax checks)."""

    min_measurements: int = 2
    max_reprojection_error_px: float = 2.0
    min_triangulation_angle_deg: float = 1.0
    drop_bad_observations: bool = True

    def __post_init__(self) -> None:
        if self.min_measurements < 2:
            raise InputError(f"min_measurements must be >= 2, got {self.min_measurements}")
        if self.max_reprojection_error_px <= 0:
            raise InputError(f"max_reprojection_error_px must be > 0, got {self.max_reprojection_error_px}")
        if self.min_triangulation_angle_deg < 0:
            raise InputError(f"min_triangulation_angle_deg must be >= 0, got {self.min_triangulation_angle_deg}")


@dataclass(frozen=True, slots=True)
class TriangulationReport:
    """Counts per outcome. `track_index`: (P,) int64, the input track of each landmark."""

    num_tracks: int
    num_landmarks: int
    too_few_measurements: int
    cheirality: int
    reprojection: int
    small_angle: int
    observations_removed: int
    track_index: np.ndarray


@dataclass(frozen=True, slots=True)
class _Cameras:
    """Posed cameras prepared for triangulation (P' = cam_T_world @ conditioning), as arrays over
    all N images (unposed images: NaN rows, `posed` False) so that observations gather by index.

    proj: (N, 3, 4) in the conditioned world frame. centers: (N, 3) conditioned. focal_px: (N, 2)
    fx, fy. norm_xy: (F, 2) normalised coordinates of every image's features, image i's rows at
    offsets[i]:offsets[i + 1]. colors_rgb: (F, 3) their colours.
    """

    posed: np.ndarray
    proj: np.ndarray
    centers: np.ndarray
    focal_px: np.ndarray
    norm_xy: np.ndarray
    colors_rgb: np.ndarray
    offsets: np.ndarray
    origin: np.ndarray
    scale: float


def _prepare(features, intrinsics, world_T_cams) -> _Cameras:
    if not (len(features) == len(intrinsics) == len(world_T_cams)):
        raise InputError(f"features ({len(features)}), intrinsics ({len(intrinsics)}) and world_T_cams "
                         f"({len(world_T_cams)}) must have one entry per image")
    centers = np.array([T[:3, 3] for T in world_T_cams if T is not None]).reshape(-1, 3)
    if centers.shape[0] < 2:
        raise InputError(f"triangulation needs at least 2 posed cameras, got {centers.shape[0]}")
    origin = centers.mean(axis=0)
    scale = float(np.sqrt(((centers - origin) ** 2).sum(axis=1).mean())) or 1.0
    cond = np.eye(4)
    cond[:3, :3] *= scale
    cond[:3, 3] = origin
    n = len(features)
    posed = np.array([T is not None for T in world_T_cams], dtype=bool)
    proj = np.full((n, 3, 4), np.nan)
    cs = np.full((n, 3), np.nan)
    foc = np.full((n, 2), np.nan)
    xy = []
    for i, (T, K, f) in enumerate(zip(world_T_cams, intrinsics, features)):
        if T is None:
            xy.append(np.full((len(f), 2), np.nan))
            continue
        if T.shape != (4, 4):
            raise InputError(f"world_T_cams[{i}] must be (4, 4), got {T.shape}")
        proj[i] = (invert_transform(T) @ cond)[:3]
        cs[i] = (T[:3, 3] - origin) / scale
        foc[i] = [K.K[0, 0], K.K[1, 1]]
        xy.append(normalized_points(f.points_px, K.K, K.dist).reshape(-1, 2))
    offsets = np.concatenate([[0], np.cumsum([len(f) for f in features])]).astype(np.int64)
    colors = np.concatenate([f.colors_rgb for f in features]).reshape(-1, 3) if n else np.zeros((0, 3), np.uint8)
    return _Cameras(posed, proj, cs, foc, np.concatenate(xy).reshape(-1, 2), colors, offsets, origin, scale)


def _residuals(P: np.ndarray, xy: np.ndarray, f: np.ndarray, X_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per observation (B, T): pixel error and depth sign-corrected depth."""
    proj = np.einsum("btij,bj->bti", P, X_h)
    w = X_h[:, 3:4]
    depth = proj[..., 2] * np.sign(w)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = proj[..., :2] / proj[..., 2:3]
    err = np.linalg.norm((uv - xy) * f, axis=-1)
    err = np.where(np.isfinite(err), err, np.inf)
    return err, depth


def triangulate_tracks(
    tracks: Sequence[Track],
    features: Sequence[Features],
    intrinsics: Sequence[Intrinsics],
    world_T_cams: Sequence[np.ndarray | None],
    config: TriangulationConfig = TriangulationConfig(),
) -> tuple[Landmarks, TriangulationReport]:
    """Triangulate and filter tracks (see the module docstring for the tests, in order).

    features, intrinsics, world_T_cams: one entry per image; `None` poses mark unposed images,
    whose observations are ignored. Returns Landmarks (points in the world frame, colour = mean
    of the kept observations' feature colours, tracks holding only the kept observations) and a
    TriangulationReport.
    """
    cams = _prepare(features, intrinsics, world_T_cams)
    counts = dict(too_few=0, cheirality=0, reprojection=0, small_angle=0, removed=0)
    lengths = np.array([len(t.observations) for t in tracks], dtype=np.int64)
    all_obs, owner = stack_observations(tracks)
    num_features = np.diff(cams.offsets)
    bad_image = (all_obs[:, 0] < 0) | (all_obs[:, 0] >= len(features))
    if bad_image.any():
        t = int(owner[np.flatnonzero(bad_image)[0]])
        ob = tracks[t].observations
        raise InputError(f"track {t} observes image {int(ob[:, 0].max())}, only {len(features)} images given")
    bad_feature = (all_obs[:, 1] < 0) | (all_obs[:, 1] >= num_features[all_obs[:, 0]])
    if bad_feature.any():
        k = int(np.flatnonzero(bad_feature)[0])
        raise InputError(f"track {int(owner[k])} observes feature {int(all_obs[k, 1])} of image {int(all_obs[k, 0])}, "
                         f"which has {int(num_features[all_obs[k, 0]])} features")
    posed_obs = cams.posed[all_obs[:, 0]]
    posed_count = np.bincount(owner[posed_obs], minlength=len(tracks))
    counts["too_few"] = int((posed_count < config.min_measurements).sum())
    starts = np.concatenate([[0], np.cumsum(lengths)])
    obs_kept: list[np.ndarray] = [np.zeros((0, 2), np.int64)] * len(tracks)
    by_length: dict[int, list[int]] = {}
    for t in np.flatnonzero(posed_count >= config.min_measurements):
        ob = all_obs[starts[t]:starts[t + 1]]
        obs_kept[t] = ob if posed_count[t] == lengths[t] else ob[posed_obs[starts[t]:starts[t + 1]]]
        by_length.setdefault(int(posed_count[t]), []).append(int(t))

    points = np.full((len(tracks), 3), np.nan)
    ok = np.zeros(len(tracks), dtype=bool)
    # rounds over every track still failing: one length at a time, batched; a failing track
    # loses its worst observation (negative depth counts as the worst) and comes back shorter
    pending = by_length
    while pending:
        shorter: dict[int, list[int]] = {}
        for length, idx in sorted(pending.items()):
            P, xy, f, _ = _gather(cams, [obs_kept[t] for t in idx])
            X_h = triangulate_dlt(P, xy)
            err, depth = _residuals(P, xy, f, X_h)
            bad_depth = (depth <= 0).any(axis=1)
            good = ~bad_depth & (err <= config.max_reprojection_error_px).all(axis=1)
            idx = np.asarray(idx)
            points[idx[good]] = X_h[good, :3] / X_h[good, 3:4]
            ok[idx[good]] = True
            failing = ~good
            if not config.drop_bad_observations or length <= config.min_measurements:
                counts["cheirality"] += int((failing & bad_depth).sum())
                counts["reprojection"] += int((failing & ~bad_depth).sum())
                continue
            worst = np.argmax(np.where(depth <= 0, np.inf, err), axis=1)
            for b in np.flatnonzero(failing):
                t = int(idx[b])
                obs_kept[t] = np.delete(obs_kept[t], worst[b], axis=0)
                shorter.setdefault(length - 1, []).append(t)
            counts["removed"] += int(failing.sum())
        pending = shorter
    # parallax test on the survivors
    keep_idx = np.flatnonzero(ok)
    kept_len = np.array([obs_kept[t].shape[0] for t in keep_idx], dtype=np.int64)
    if keep_idx.size and config.min_triangulation_angle_deg > 0:
        for length in np.unique(kept_len):
            sel = keep_idx[kept_len == length]
            C = cams.centers[np.stack([obs_kept[t][:, 0] for t in sel])]
            small = ray_angles_deg(C, points[sel]) < config.min_triangulation_angle_deg
            ok[sel[small]] = False
            counts["small_angle"] += int(small.sum())
    keep_idx = np.flatnonzero(ok)
    pts_world = points[keep_idx] * cams.scale + cams.origin if keep_idx.size else np.zeros((0, 3))
    # the tracks are row slices of one array (see `tracks_from_rows`)
    kept_len = np.array([obs_kept[t].shape[0] for t in keep_idx], dtype=np.int64)
    kept_obs = np.concatenate([obs_kept[t] for t in keep_idx]) if keep_idx.size else np.zeros((0, 2), np.int64)
    kept_owner = np.repeat(np.arange(keep_idx.size, dtype=np.int64), kept_len)
    ends = np.cumsum(kept_len)
    out_tracks = tracks_from_rows(kept_obs, ends - kept_len, ends)
    cols = cams.colors_rgb[cams.offsets[kept_obs[:, 0]] + kept_obs[:, 1]].astype(np.float64)
    sums = np.stack([np.bincount(kept_owner, cols[:, c], minlength=keep_idx.size) for c in range(3)], axis=1)
    colors = np.clip(np.rint(sums / np.maximum(kept_len[:, None], 1.0)), 0, 255).astype(np.uint8).reshape(-1, 3)
    landmarks = Landmarks(np.ascontiguousarray(pts_world, dtype=np.float64), colors, out_tracks)
    report = TriangulationReport(
        num_tracks=len(tracks), num_landmarks=int(keep_idx.size), too_few_measurements=counts["too_few"],
        cheirality=counts["cheirality"], reprojection=counts["reprojection"], small_angle=counts["small_angle"],
        observations_removed=counts["removed"], track_index=keep_idx.astype(np.int64))
    logger.info("triangulation: %d of %d tracks kept (too few %d, cheirality %d, reprojection %d, angle %d; "
                "%d observations removed)", report.num_landmarks, len(tracks), report.too_few_measurements,
                report.cheirality, report.reprojection, report.small_angle, report.observations_removed)
    return landmarks, report


def _gather(cams: _Cameras, obs: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """B observation lists of one length T (each (T, 2) image, feature) -> projection matrices
    (B, T, 3, 4), normalised coordinates (B, T, 2), focal (B, T, 2), centres (B, T, 3)."""
    O = np.stack(obs)
    img = O[..., 0]
    return cams.proj[img], cams.norm_xy[cams.offsets[img] + O[..., 1]], cams.focal_px[img], cams.centers[img]
