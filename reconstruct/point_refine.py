"""Landmarks refined with the cameras held fixed: each point alone minimises its own Huber-weighted
reprojection error (the cost of the bundle's projection factors), by a Levenberg-Marquardt on
its 3 coordinates, batched over all points in numpy.

With the cameras fixed the points do not interact, so the normal equations are one 3x3 system
per point; no factor graph is built and the memory is a few arrays per observation, processed
in chunks of `REFINE_CHUNK` observations. Measurements are pixels of the ideal pinhole
camera K (distortion removed, as the bundle's known-intrinsics factors take them).
"""

from __future__ import annotations

import logging

import numpy as np

from reconstruct.errors import InputError
from reconstruct.projection import project_observations

logger = logging.getLogger(__name__)

REFINE_CHUNK = 1 << 16  # observations per chunk: its per-observation Jacobians stay a few MB
MIN_DEPTH = 1e-12  # camera-frame depth a point must exceed to count as in front (its Jacobian divides by it)


def _huber(err: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Huber cost and IRLS weight of (M,) residual norms (inf -> cost 0, weight 0: behind the camera)."""
    fin = np.isfinite(err)
    e = np.where(fin, err, 0.0)
    cost = np.where(e <= k, 0.5 * e * e, k * (e - 0.5 * k))
    with np.errstate(divide="ignore"):
        w = np.where(e <= k, 1.0, k / np.maximum(e, 1e-300))
    return np.where(fin, cost, 0.0), np.where(fin, w, 0.0)


def _pass(points: np.ndarray, obs_cam: np.ndarray, obs_point: np.ndarray, meas_px: np.ndarray, R: np.ndarray,
          t: np.ndarray, K: np.ndarray, huber_px: float, normal: bool):
    """Per point: robust cost (P,) and, with `normal`, J^T W J (P, 3, 3) and J^T W r (P, 3)."""
    P = points.shape[0]
    cost = np.zeros(P)
    H = np.zeros((P, 9)) if normal else None
    g = np.zeros((P, 3)) if normal else None
    for s in range(0, len(obs_cam), REFINE_CHUNK):
        c, p = obs_cam[s:s + REFINE_CHUNK], obs_point[s:s + REFINE_CHUNK]
        Rc, Kc = R[c], K[c]
        px, xy, zs, front = project_observations(Rc, t[c], Kc, points[p], MIN_DEPTH)
        r = px - meas_px[s:s + REFINE_CHUNK]
        err = np.where(front, np.linalg.norm(r, axis=1), np.inf)
        cst, w = _huber(err, huber_px)
        cost += np.bincount(p, cst, minlength=P)
        if not normal:
            continue
        # J = K2 @ d(xy)/d(pc) @ R, with d(xy)/d(pc) = [[1, 0, -x], [0, 1, -y]] / z
        dxy = np.zeros((len(c), 2, 3))
        dxy[:, 0, 0] = dxy[:, 1, 1] = 1.0 / zs
        dxy[:, :, 2] = -xy / zs[:, None]
        J = np.einsum("mij,mjk,mkl->mil", Kc[:, :2, :2], dxy, Rc)
        JW = J * w[:, None, None]
        H += np.stack([np.bincount(p, v, minlength=P) for v in np.einsum("mki,mkj->mij", JW, J).reshape(-1, 9).T], 1)
        g += np.stack([np.bincount(p, v, minlength=P) for v in np.einsum("mki,mk->mi", JW, r).T], 1)
    return cost, (None if H is None else H.reshape(P, 3, 3)), g


def refine_points(points_world: np.ndarray, obs_cam: np.ndarray, obs_point: np.ndarray, meas_px: np.ndarray,
                  world_T_cams: np.ndarray, K_per_cam: np.ndarray, huber_px: float,
                  max_iterations: int = 10, relative_tol: float = 1e-5) -> tuple[np.ndarray, int]:
    """(P, 3) points that minimise each point's Huber (threshold `huber_px`) reprojection cost
    over its observations with the (N, 4, 4) world_T_cams and (N, 3, 3) K held fixed, starting
    from `points_world`; obs_cam / obs_point (M,) int64, meas_px (M, 2) pinhole pixels. Each point
    has its own damping, raised when its step would increase its cost (the step is then not
    taken); it stops when an iteration lowers the summed cost by less than `relative_tol` of it.
    Returns the points and the iterations run."""
    P = points_world.shape[0]
    if obs_cam.shape != obs_point.shape or meas_px.shape != (len(obs_cam), 2) or points_world.shape != (P, 3):
        raise InputError(f"refine_points: points {points_world.shape}, obs_cam {obs_cam.shape}, obs_point "
                         f"{obs_point.shape} and meas_px {meas_px.shape} do not agree")
    cam_T_world = np.linalg.inv(world_T_cams)
    R, t = cam_T_world[:, :3, :3], cam_T_world[:, :3, 3]
    X = np.array(points_world, dtype=np.float64, copy=True)
    lam = np.full(P, 1e-3)
    cost, H, g = _pass(X, obs_cam, obs_point, meas_px, R, t, K_per_cam, huber_px, True)
    eye = np.eye(3)
    it = 0
    for it in range(1, max_iterations + 1):
        diag = np.einsum("pii->pi", H)
        A = H + (lam[:, None] * diag + 1e-12 * (1.0 + diag))[:, :, None] * eye
        with np.errstate(all="ignore"):
            step = np.linalg.solve(A, -g[:, :, None])[:, :, 0]
        ok = np.isfinite(step).all(axis=1)
        trial = X + np.where(ok[:, None], step, 0.0)
        new_cost, _, _ = _pass(trial, obs_cam, obs_point, meas_px, R, t, K_per_cam, huber_px, False)
        better = ok & (new_cost < cost)
        gain = np.where(better, cost - new_cost, 0.0)
        X[better] = trial[better]
        lam = np.where(better, np.maximum(lam / 10.0, 1e-9), np.minimum(lam * 10.0, 1e9))
        if gain.sum() <= relative_tol * cost.sum():
            break
        cost, H, g = _pass(X, obs_cam, obs_point, meas_px, R, t, K_per_cam, huber_px, True)
    logger.debug("fixed-camera refinement: %d points, %d observations, %d iterations", P, len(obs_cam), it)
    return X, it
