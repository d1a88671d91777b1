"""One shared focal length from the pairs' fundamental matrices (pure maths, no I/O).

Two estimators, both a 1-D search over f with K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]:

- `focal_from_fundamentals` (no other information): Mendonca & Cipolla (1999), E = K^T F K
  must have two equal singular values. It fails on the orbital motion of a circular plant scan
  (rotations about one axis are a critical motion for self-calibration): on ROMI's real scan
  it lands at 0.34 * max(w, h) where COLMAP's self-calibration and ours below agree on 0.8.
- `focal_from_prior_rotations` (pose priors present): the rotation angle of each pair's
  relative pose, recovered from E = K^T F K, must equal the angle between the two tagged
  orientations. Rotation angles are invariant to a constant camera-mount offset (the relative
  rotation is conjugated by it, not changed in size), so approximate robot tags that carry such
  an offset still give the right focal. The angle of E's two decompositions R = U W V^T and
  U W^T V^T is the smaller one (the other is the "twisted pair", 180 degrees about the baseline).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from reconstruct.errors import InputError

GRID_STEPS = 120
FINE_STEPS = 41


def _camera_matrix(f: float, principal_px: np.ndarray) -> np.ndarray:
    return np.array([[f, 0.0, principal_px[0]], [0.0, f, principal_px[1]], [0.0, 0.0, 1.0]])


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """Median of (N,) `values` with (N,) non-negative `weights`."""
    order = np.argsort(values, kind="stable")
    cw = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cw, 0.5 * cw[-1])])


def _search(cost: Callable[[float], float], size_px: int, search: tuple[float, float]) -> tuple[float | None, float]:
    """Coarse geometric grid over [search[0], search[1]] * size_px, then a fine grid around the
    best node. Returns (focal or None when the minimum is at the boundary, best cost)."""
    grid = np.geomspace(search[0] * size_px, search[1] * size_px, GRID_STEPS)
    costs = np.array([cost(f) for f in grid])
    k = int(np.argmin(costs))
    if k in (0, grid.size - 1):
        return None, float(costs[k])
    fine = np.geomspace(grid[k - 1], grid[k + 1], FINE_STEPS)
    fine_costs = np.array([cost(f) for f in fine])
    j = int(np.argmin(fine_costs))
    return float(fine[j]), float(fine_costs[j])


def _check(fundamentals: Sequence[np.ndarray], weights: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    Fs = np.asarray(fundamentals, dtype=np.float64).reshape(-1, 3, 3)
    w = np.asarray(weights, dtype=np.float64).ravel()
    if w.shape[0] != Fs.shape[0] or np.any(w < 0):
        raise InputError(f"focal search: {Fs.shape[0]} fundamental matrices need as many non-negative weights, "
                         f"got {w.shape[0]}")
    return Fs, w


def focal_from_fundamentals(fundamentals: Sequence[np.ndarray], weights: Sequence[float], principal_px: np.ndarray,
                            size_px: int, search: tuple[float, float]) -> tuple[float | None, float]:
    """Focal (px) minimising the weighted median of (s1 - s2) / (s1 + s2) over the singular
    values of K^T F K (Mendonca & Cipolla).

    fundamentals: (P, 3, 3) pixel F of pairs (x2^T F x1 = 0); weights: (P,) e.g. inlier counts;
    principal_px: (2,); size_px: max(w, h); search: (min, max) focal as multiples of size_px.
    Returns (focal or None when the minimum is at the search boundary, best cost)."""
    if not len(fundamentals):
        return None, float("nan")
    Fs, w = _check(fundamentals, weights)

    def cost(f: float) -> float:
        K = _camera_matrix(f, principal_px)
        s = np.linalg.svd(K.T @ Fs @ K, compute_uv=False)
        return weighted_median((s[:, 0] - s[:, 1]) / (s[:, 0] + s[:, 1]), w)

    return _search(cost, size_px, search)


def essential_rotation_angles_deg(E: np.ndarray) -> np.ndarray:
    """(P,) smaller rotation angle (degrees) of the two rotations of each (P, 3, 3) essential
    matrix's decomposition (the relative rotation, the other being its twisted pair)."""
    U, _, Vt = np.linalg.svd(E)
    U = U * np.sign(np.linalg.det(U))[:, None, None]
    Vt = Vt * np.sign(np.linalg.det(Vt))[:, None, None]
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    angles = []
    for Wk in (W, W.T):
        R = U @ Wk @ Vt
        cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        axis = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
        angles.append(np.degrees(np.arctan2(np.linalg.norm(axis, axis=1) / 2.0, cos)))
    return np.minimum(*angles)


def focal_from_prior_rotations(fundamentals: Sequence[np.ndarray], prior_angles_deg: Sequence[float],
                               weights: Sequence[float], principal_px: np.ndarray, size_px: int,
                               search: tuple[float, float]) -> tuple[float | None, float]:
    """Focal (px) minimising the weighted median of |angle(R(f)) - prior angle| (degrees), R(f)
    the relative rotation of E = K^T F K.

    fundamentals: (P, 3, 3); prior_angles_deg: (P,) angle between the pair's tagged
    orientations; weights (P,); principal_px (2,); size_px: max(w, h); search: as
    `focal_from_fundamentals`. Pairs with almost no rotation carry no information on f and
    should be left out by the caller. Returns (focal or None at the boundary, best cost in
    degrees)."""
    if not len(fundamentals):
        return None, float("nan")
    Fs, w = _check(fundamentals, weights)
    prior = np.asarray(prior_angles_deg, dtype=np.float64).ravel()
    if prior.shape[0] != Fs.shape[0]:
        raise InputError(f"focal search: {Fs.shape[0]} fundamental matrices need as many prior angles, "
                         f"got {prior.shape[0]}")

    def cost(f: float) -> float:
        K = _camera_matrix(f, principal_px)
        return weighted_median(np.abs(essential_rotation_angles_deg(K.T @ Fs @ K) - prior), w)

    return _search(cost, size_px, search)
