"""A well-spread subset of a bundle problem's observations that still ties every camera down, so
that a full bundle round can optimise the cameras at a cost bounded by the image count.

`cover_observations` keeps, per camera, at most `per_camera` observations spread over a grid of
`COVER_GRID` cells of its image, taking the landmarks in order of preference (long tracks first,
then low reprojection error) in passes: the first keeps a landmark's observations that fall in
a cell still without one in a camera that is not full, the next those in a cell below its share
(per_camera / cells), the last (for the cameras still not full) any of its observations in such
a camera; a landmark keeps two or more of its observations, or none. Two passes then repair what
the greedy passes left: a camera with fewer than `min_per_camera` kept observations takes its
preferred further landmarks until it has them (with a second observation each), and every pair
of cameras that shares a landmark in the problem shares one in the subset (its two observations
of the preferred landmark they share). The total is at most cameras * per_camera
+ 2 * (co-visible camera pairs) + 2 * cameras * min_per_camera.
"""

from __future__ import annotations

import logging

import numpy as np

from reconstruct.errors import InputError

logger = logging.getLogger(__name__)

COVER_GRID = (8, 6)  # cells across and down each image
LONG_TRACK = 8  # tracks of this many observations or more are preferred alike (then by error)


def _cells(obs_cam: np.ndarray, obs_px: np.ndarray, image_size_px: np.ndarray) -> np.ndarray:
    """(M,) grid cell of each observation in its camera's image."""
    gx, gy = COVER_GRID
    size = image_size_px[obs_cam].astype(np.float64)
    cx = np.clip((obs_px[:, 0] / size[:, 0] * gx).astype(np.int64), 0, gx - 1)
    cy = np.clip((obs_px[:, 1] / size[:, 1] * gy).astype(np.int64), 0, gy - 1)
    return cx + gx * cy


def _link_pairs(keep: np.ndarray, obs_cam: np.ndarray, by_point: np.ndarray, starts: np.ndarray, rank: np.ndarray,
                num_cameras: int) -> int:
    """Keep, for every camera pair that shares a landmark but no kept one, its two observations
    of the best-ranked landmark they share; returns how many pairs were linked so."""
    lengths = np.diff(starts)
    codes, firsts, seconds, ranks, linked = [], [], [], [], []
    for length in np.unique(lengths[lengths >= 2]).tolist():
        pts = np.flatnonzero(lengths == length)
        idx = by_point[starts[pts][:, None] + np.arange(length)]  # (B, L) observation indices
        a, b = np.triu_indices(length, 1)
        oa, ob = idx[:, a].ravel(), idx[:, b].ravel()
        ca, cb = obs_cam[oa], obs_cam[ob]
        code = np.minimum(ca, cb) * num_cameras + np.maximum(ca, cb)
        codes.append(code)
        firsts.append(oa)
        seconds.append(ob)
        ranks.append(np.repeat(rank[pts], len(a)))
        linked.append(code[keep[oa] & keep[ob]])
    if not codes:
        return 0
    code, oa, ob, rk = (np.concatenate(v) for v in (codes, firsts, seconds, ranks))
    missing = np.isin(code, np.unique(np.concatenate(linked)), invert=True)
    code, oa, ob, rk = code[missing], oa[missing], ob[missing], rk[missing]
    order = np.lexsort((rk, code))
    first = order[np.r_[True, code[order][1:] != code[order][:-1]]] if order.size else order
    keep[oa[first]] = True
    keep[ob[first]] = True
    return int(first.size)


def cover_observations(obs_cam: np.ndarray, obs_point: np.ndarray, obs_px: np.ndarray, image_size_px: np.ndarray,
                       num_points: int, point_error_px: np.ndarray, per_camera: int,
                       min_per_camera: int) -> np.ndarray:
    """(M,) bool: the observations kept (module docstring). obs_cam / obs_point (M,) int64,
    obs_px (M, 2) pixels, image_size_px (N, 2) width, height per camera, point_error_px (P,)
    a landmark's reprojection error (NaN / inf rank last)."""
    M = len(obs_cam)
    N = image_size_px.shape[0]
    if obs_point.shape != (M,) or obs_px.shape != (M, 2) or point_error_px.shape != (num_points,):
        raise InputError(f"cover_observations: obs_cam {obs_cam.shape}, obs_point {obs_point.shape}, obs_px "
                         f"{obs_px.shape} and point_error_px {point_error_px.shape} do not agree")
    if per_camera < 2 or not 0 <= min_per_camera <= per_camera:
        raise InputError(f"cover_observations: per_camera ({per_camera}) must be >= 2 and min_per_camera "
                         f"({min_per_camera}) in [0, per_camera]")
    cells = _cells(obs_cam, obs_px, image_size_px)
    num_cells = COVER_GRID[0] * COVER_GRID[1]
    cell_share = -(-per_camera // num_cells)
    by_point = np.argsort(obs_point, kind="stable")
    starts = np.searchsorted(obs_point[by_point], np.arange(num_points + 1))
    lengths = np.diff(starts)
    err = np.where(np.isfinite(point_error_px), point_error_px, np.inf)
    order = np.lexsort((err, -np.minimum(lengths, LONG_TRACK)))
    rank = np.empty(num_points, np.int64)
    rank[order] = np.arange(num_points)

    keep = np.zeros(M, bool)
    cam_count = np.zeros(N, np.int64)
    cell_count = np.zeros(N * num_cells, np.int64)
    kept_per_point = np.zeros(num_points, np.int64)
    for share in sorted({1, cell_share}) + [0]:
        open_cameras = int(((np.bincount(obs_cam, minlength=N) > 0) & (cam_count < per_camera)).sum())
        for p in order.tolist():
            if open_cameras == 0:
                break
            idx = by_point[starts[p]:starts[p + 1]]
            cams = obs_cam[idx]
            slots = cams * num_cells + cells[idx]
            take = (cam_count[cams] < per_camera) & ~keep[idx]
            if share:
                take &= cell_count[slots] < share
            if kept_per_point[p] + take.sum() < 2 or not take.any():
                continue
            keep[idx[take]] = True
            kept_per_point[p] += int(take.sum())
            cam_count[cams[take]] += 1
            cell_count[slots[take]] += 1
            open_cameras -= int((cam_count[cams[take]] == per_camera).sum())

    # cameras left with too few: their preferred further landmarks, with a second observation each
    for c in np.flatnonzero(cam_count < min_per_camera).tolist():
        cand = np.flatnonzero((obs_cam == c) & ~keep)
        for m in cand[np.argsort(rank[obs_point[cand]], kind="stable")].tolist():
            if cam_count[c] >= min_per_camera:
                break
            p = int(obs_point[m])
            if kept_per_point[p] == 0:
                others = by_point[starts[p]:starts[p + 1]]
                others = others[others != m]
                if others.size == 0:
                    continue
                other = int(others[np.argmin(cam_count[obs_cam[others]])])
                keep[other] = True
                cam_count[obs_cam[other]] += 1
                kept_per_point[p] += 1
            keep[m] = True
            cam_count[c] += 1
            kept_per_point[p] += 1
    linked = _link_pairs(keep, obs_cam, by_point, starts, rank, N)
    logger.debug("landmark cover: %d of %d observations kept, %d camera pairs linked by the pair pass",
                 int(keep.sum()), M, linked)
    return keep
