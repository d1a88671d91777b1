"""One shared focal length from the pairs' fundamental matrices (maths, no I/O), and the
pipeline's self-calibration stage that fits those matrices and picks the estimator.

Two estimators, both a 1-D search over f with K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]:

- `focal_from_fundamentals` (no other information): Mendonca & Cipolla (1999), E = K^T F K
  must have two equal singular values. It fails on the orbital motion of a circular plant scan
  (rotations about one axis are a critical motion for self-calibration; bench/RESULTS.md).
- `focal_from_prior_rotations` (pose priors present): the rotation angle of each pair's
  relative pose, recovered from E = K^T F K, must equal the angle between the two tagged
  orientations. Rotation angles are invariant to a constant camera-mount offset (the relative
  rotation is conjugated by it, not changed in size), so approximate robot tags that carry such
  an offset still give the right focal. The angle of E's two decompositions R = U W V^T and
  U W^T V^T is the smaller one (the other is the "twisted pair", 180 degrees about the baseline).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from reconstruct.epipolar import essential_rotations
from reconstruct.errors import InputError
from reconstruct.guard import estimator_failure, finite_rows
from reconstruct.view_intrinsics import centred_intrinsics
from rig.core.camera import Intrinsics
from rig.core.geometry import rotation_angle_deg

logger = logging.getLogger(__name__)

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
    R1, R2, _ = essential_rotations(E)
    identity = np.eye(3)
    return np.minimum(rotation_angle_deg(identity, R1), rotation_angle_deg(identity, R2))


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


# ----------------------------------------------------------------------------------------------
# Self-calibration of the pipeline (stage 4): the pairs' F, then one of the searches above


@dataclass(frozen=True, slots=True)
class SelfCalibrationConfig:
    """enabled: estimate the focal before RANSAC when the intrinsics were only guessed.
    search_range: (min, max) focal as multiples of max(w, h).
    min_inliers: pairs whose fundamental matrix has fewer RANSAC inliers are left out.
    min_rotation_deg: with priors, so are pairs whose tagged orientations differ by less (their
        rotation says nothing about the focal).
    early_fraction: the pipelined SIFT front end estimates the focal from the pairs among the
        first `early_fraction` of the images (by index, the order they are extracted in) as soon
        as their F are in, and verifies every pair from then on as its features arrive, so that
        verification overlaps extraction; 1.0 waits for every pair's F, and so do stacks whose
        early set has fewer than `early_min_pairs` pairs or whose early estimate finds no focal."""

    enabled: bool = True
    search_range: tuple[float, float] = (0.3, 3.0)
    min_inliers: int = 30
    min_rotation_deg: float = 3.0
    early_fraction: float = 0.5
    early_min_pairs: int = 10

    def __post_init__(self) -> None:
        lo, hi = self.search_range
        if not 0 < lo < hi:
            raise InputError(f"SelfCalibrationConfig.search_range must be 0 < min < max, got {self.search_range}")
        if self.min_inliers < 0 or not self.min_rotation_deg >= 0:
            raise InputError(f"SelfCalibrationConfig: min_inliers ({self.min_inliers}) and min_rotation_deg "
                             f"({self.min_rotation_deg}) must be >= 0")
        if self.early_min_pairs < 1:
            raise InputError(f"SelfCalibrationConfig.early_min_pairs must be >= 1, got {self.early_min_pairs}")
        if not 0 < self.early_fraction <= 1:
            raise InputError(f"SelfCalibrationConfig.early_fraction must be in (0, 1], got {self.early_fraction}")


@dataclass(frozen=True, slots=True)
class SelfCalibration:
    """What the self-calibration did: `focal_px` None when it kept the guess (`reason` says why);
    `first_images`: the estimate used only the pairs among that many first images (the early
    estimate of the pipelined front end), None: every pair."""

    used: bool
    method: str | None = None
    pairs: int = 0
    focal_px: float | None = None
    cost: float | None = None
    focal_guess_px: float | None = None
    reason: str | None = None
    first_images: int | None = None

    def as_report(self) -> dict:
        """The report.json section: used and reason for a refusal, else every field (reason
        only when the guess was kept)."""
        if self.method is None:
            return {"used": self.used, "reason": self.reason}
        section = {"used": self.used, "method": self.method, "pairs": self.pairs, "focal_px": self.focal_px,
                   "cost": self.cost, "focal_guess_px": self.focal_guess_px, "first_images": self.first_images}
        return section if self.reason is None else section | {"reason": self.reason}


def pair_fundamental(p1: np.ndarray, p2: np.ndarray, threshold_px: float, seed: int) -> tuple[np.ndarray | None, int]:
    """F of a pair from its (N, 2) undistorted matches by OpenCV's USAC with local optimisation
    (USAC_ACCURATE: more inliers than 7-point RANSAC in less time). Returns (F or None, inliers)."""
    keep = finite_rows(p1, p2)
    p1, p2 = np.ascontiguousarray(p1[keep], np.float64), np.ascontiguousarray(p2[keep], np.float64)
    if len(p1) < 15:
        return None, 0
    cv2.setRNGSeed(seed)
    try:  # USAC asserts (!model.empty()) on degenerate pairs, e.g. almost no texture
        F, mask = cv2.findFundamentalMat(p1, p2, cv2.USAC_ACCURATE, threshold_px, 0.999, 2000)
    except cv2.error as exc:
        estimator_failure("fundamental-matrix fit", f"pair of {len(p1)} matches", exc)
        return None, 0
    if F is None or F.shape != (3, 3) or mask is None or not np.isfinite(F).all():
        return None, 0
    return F, int(mask.sum())


def mixed_image_sizes(intrinsics: Sequence[Intrinsics]) -> SelfCalibration | None:
    """The self-calibration's refusal when the images do not share one size (one focal for all
    needs one camera), else None."""
    sizes = {(k.width_px, k.height_px) for k in intrinsics}
    if len(sizes) == 1:
        return None
    return SelfCalibration(used=False, reason=f"images of {len(sizes)} different sizes")


def self_calibrate(intrinsics: Sequence[Intrinsics], pairs: Sequence[tuple[int, int]],
                   fits: Sequence[tuple[np.ndarray | None, int]], priors: Sequence[np.ndarray] | None,
                   config: SelfCalibrationConfig = SelfCalibrationConfig()) -> tuple[list[Intrinsics], SelfCalibration]:
    """One focal for all images (of one size) from the pairs' (F, inlier count) `fits`: with
    (4, 4) world_T_cam `priors` by the rotation angles against the tags', else by
    Mendonca-Cipolla. Images with the first image's guessed K get the focal (principal point at
    the centre, no distortion); the others are returned unchanged."""
    keep = [k for k, (F, n_in) in enumerate(fits) if F is not None and n_in >= config.min_inliers]
    first = intrinsics[0]
    size_px, principal = max(first.width_px, first.height_px), first.K[:2, 2]
    if priors is not None:
        angles = np.array([rotation_angle_deg(priors[pairs[k][0]][:3, :3], priors[pairs[k][1]][:3, :3])
                           for k in keep])
        turned = angles >= config.min_rotation_deg
        keep, angles = [k for k, t in zip(keep, turned) if t], angles[turned]
        method = "prior rotation angles"
        focal, cost = focal_from_prior_rotations([fits[k][0] for k in keep], angles, [fits[k][1] for k in keep],
                                                 principal, size_px, config.search_range)
    else:
        method = "Mendonca-Cipolla"
        focal, cost = focal_from_fundamentals([fits[k][0] for k in keep], [fits[k][1] for k in keep],
                                              principal, size_px, config.search_range)
    guess = float(first.K[0, 0])
    if focal is None:
        return list(intrinsics), SelfCalibration(False, method, len(keep), None, cost, guess,
                                                 f"no interior minimum of the {method} cost (kept the guess)")
    logger.info("self-calibration (%s): focal %.1f px from %d pairs (guess %.1f)", method, focal, len(keep), guess)
    return with_focal(intrinsics, focal, first), SelfCalibration(True, method, len(keep), focal, cost, guess)


def with_focal(intrinsics: Sequence[Intrinsics], focal_px: float, reference: Intrinsics) -> list[Intrinsics]:
    """The images whose K is the `reference`'s guessed K get `focal_px` (principal point at the
    centre, no distortion); the others are returned unchanged."""
    return [centred_intrinsics(focal_px, k.width_px, k.height_px) if np.allclose(k.K, reference.K) else k
            for k in intrinsics]


def shared_focal(intrinsics: Sequence[Intrinsics], pairs: Sequence[tuple[int, int]],
                 fits: Sequence[tuple[np.ndarray | None, int]],
                 priors: Sequence[np.ndarray] | None,
                 config: SelfCalibrationConfig) -> tuple[list[Intrinsics], SelfCalibration]:
    """Stage 4 of either front end: one shared focal from the pairs' (F or None, inliers) `fits`
    (`self_calibrate`, with the priors whose rotations are known), or the
    refusal of a set of mixed image sizes."""
    refusal = mixed_image_sizes(intrinsics)
    if refusal is not None:
        return list(intrinsics), refusal
    return self_calibrate(intrinsics, pairs, fits, priors, config)
