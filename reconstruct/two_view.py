"""Relative pose of an image pair by the first paper's two-set RANSAC (section 4.1.2).

The ratio test splits nearest-neighbour matches into a *hypothesis* set (passes) and a
*validation* set (fails; on repeated texture most matches land here, many of them still correct).
Modified RANSAC:
- minimal samples of 5 matches are drawn ONLY from the hypothesis set; each gives up to 10
  essential-matrix candidates (the 5-point solver of `reconstruct.five_point` on normalised
  coordinates, `SAMPLE_BATCH` samples at a time) and every candidate is scored;
- score = inliers(hypothesis) + w * inliers(validation) ("ransac"), or the MSAC truncated cost
  sum(min(e^2, T^2)) over the hypothesis set plus w times that over the validation set ("msac"),
  where e is the Sampson distance in pixels of the candidate's fundamental matrix K2^-T E K1^-1;
- the iteration count adapts to the hypothesis inlier ratio (confidence `confidence`); when the
  hypothesis set is so small that all C(M, 5) samples fit in the budget, every sample is tried;
- the winner is refitted from all its inliers (a 5-point least-median-of-squares fit over them,
  its samples solved together by `reconstruct.five_point`; linear eight-point least squares
  projected onto the essential manifold; Levenberg-Marquardt on the pixel Sampson error; a
  candidate is kept when the truncated cost drops), R and t are recovered with the cheirality
  check (`cv2.recoverPose`), and a median rotation-compensated parallax below
  `min_parallax_deg` is reported as degenerate.

Addition to the paper's method, used only when the pair carries a pose prior (`prior_i2_T_i1`,
e.g. from the robot's pose tags): the prior's essential matrix is scored as one extra candidate,
and a *guided* phase first draws the minimal samples from the hypothesis matches that lie within
a gate of the prior's epipolar geometry (still only from the hypothesis set; every candidate is
still scored on both full sets). The gates `prior_gates_px` are tried tightest first (an
accurate prior puts nearly only inliers in a 2 px pool; an approximate one needs a wider gate,
which on repeated texture also admits look-alikes lying near the epipolar lines). Each gate's
adaptive stopping uses the best model's inlier ratio inside its pool, which is high when the
prior is right, so the loop stops after tens of samples instead of thousands on
low-inlier-ratio pairs. When no gate converges within `prior_guided_max_iters` (the prior is
wrong) the paper's unguided sampling continues with the remaining budget, so a bad prior costs
time, not the pose.

Expected failures (too few hypothesis matches, no consensus, no point in front of both cameras,
pure rotation) are returned as `TwoViewReport.reason`, never raised. All randomness comes from
`numpy.random.default_rng(config.seed)`.

Pixel coordinates are assumed undistorted (undistort first when `Intrinsics.dist` is non-zero).
`plain_ransac` is the textbook baseline (ratio test + `cv2.findEssentialMat` RANSAC on the
hypothesis set only) for comparisons.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import cv2
import numpy as np

from reconstruct.five_point import essential_five_point
from reconstruct.types import PairMatches, TwoViewReport, TwoViewResult

logger = logging.getLogger(__name__)

MIN_SAMPLE = 5
LMEDS_OUTLIER_RATIO = 0.45
SAMPLE_BATCH = 8  # minimal samples solved and scored together (the adaptive count is checked per batch)


@dataclass(frozen=True, slots=True)
class TwoSetRansacConfig:
    """Two-set RANSAC settings.

    validation_weight: w in score = inliers(hypothesis) + w * inliers(validation); 0 gives plain
        RANSAC restricted to the hypothesis set. Default 0.5: a validation match is worth half a
        hypothesis match (it is less trustworthy but there are many of them).
    threshold_px: Sampson-distance inlier threshold in pixels (of image 2 / image 1).
    max_iters: upper bound on sampled minimal sets. min_iters: lower bound (unless every
        sample has been tried).
    confidence: probability of drawing at least one all-inlier hypothesis sample.
    scoring: "ransac" (inlier counting) or "msac" (truncated quadratic cost).
    min_inliers: fewer verified inliers (both sets, after cheirality) is a failure.
    min_parallax_deg: median rotation-compensated ray angle of the inliers below this is reported
        as degenerate (pure rotation / tiny baseline).
    refit: refit E on all inliers after RANSAC.
    refit_lmeds_iters: samples of the least-median-of-squares candidate of each refit round, at
        most (`lmeds_iterations`: never more than enough for 45 % outliers at `confidence`, 134
        at 0.999, OpenCV's LMedS rule); prior_refit_lmeds_iters: the same when the winner came
        from a converged guided phase.
    refit_lmeds_max_points: the least-median candidate's median is taken over a seeded random
        subset of at most this many of the current inliers (for Gaussian data a sample median of
        500 has a standard error of 1.25 / sqrt(500) = 6 % of the spread); 0 = all of them.
    max_validation_scored: while sampling, score the validation set on a seeded random subset of
        at most this many matches (weight scaled up to compensate); 0 = always all. The final
        inliers, refit and report always use the whole set.
    prior_gates_px: with a pose prior, hypothesis matches whose Sampson distance (pixels) to the
        prior's epipolar geometry is below a gate form a guided sampling pool; gates are tried in
        increasing order until one converges; () = no guided phase (the prior is then only
        scored as a candidate).
    prior_min_pool: a gate whose pool has fewer matches than this (or no more than the previous
        gate's) is skipped.
    prior_min_iters: min_iters of the guided phase (its pools are mostly inliers).
    prior_guided_max_iters: iteration cap of the whole guided phase (counted in `max_iters`).
    seed: seed of the numpy Generator that draws the samples.
    """

    validation_weight: float = 0.5
    threshold_px: float = 2.0
    max_iters: int = 2000
    min_iters: int = 50
    confidence: float = 0.999
    scoring: Literal["ransac", "msac"] = "ransac"
    min_inliers: int = 8
    min_parallax_deg: float = 0.5
    refit: bool = True
    refit_lmeds_iters: int = 300
    prior_refit_lmeds_iters: int = 60
    refit_lmeds_max_points: int = 500
    max_validation_scored: int = 2000
    prior_gates_px: tuple[float, ...] = (2.0, 5.0, 20.0)
    prior_min_pool: int = 12
    prior_min_iters: int = 10
    prior_guided_max_iters: int = 300
    seed: int = 0

    def __post_init__(self) -> None:
        if self.validation_weight < 0:
            raise ValueError(f"TwoSetRansacConfig.validation_weight must be >= 0, got {self.validation_weight}")
        if not self.threshold_px > 0:
            raise ValueError(f"TwoSetRansacConfig.threshold_px must be > 0, got {self.threshold_px}")
        if self.max_iters < 1 or not 0 <= self.min_iters <= self.max_iters:
            raise ValueError("TwoSetRansacConfig needs 0 <= min_iters <= max_iters and max_iters >= 1, "
                             f"got min_iters={self.min_iters}, max_iters={self.max_iters}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"TwoSetRansacConfig.confidence must be in (0, 1), got {self.confidence}")
        if self.scoring not in ("ransac", "msac"):
            raise ValueError(f"TwoSetRansacConfig.scoring must be 'ransac' or 'msac', got {self.scoring!r}")
        if self.refit_lmeds_iters < 1 or self.prior_refit_lmeds_iters < 1:
            raise ValueError("TwoSetRansacConfig.refit_lmeds_iters and prior_refit_lmeds_iters must be >= 1, got "
                             f"{self.refit_lmeds_iters} and {self.prior_refit_lmeds_iters}")
        if self.refit_lmeds_max_points < 0:
            raise ValueError("TwoSetRansacConfig.refit_lmeds_max_points must be >= 0, got "
                             f"{self.refit_lmeds_max_points}")
        if self.max_validation_scored < 0:
            raise ValueError(f"TwoSetRansacConfig.max_validation_scored must be >= 0, got {self.max_validation_scored}")
        if (any(not g > 0 for g in self.prior_gates_px) or list(self.prior_gates_px) != sorted(self.prior_gates_px)
                or self.prior_min_pool < MIN_SAMPLE or self.prior_guided_max_iters < 1 or self.prior_min_iters < 0):
            raise ValueError("TwoSetRansacConfig needs increasing prior_gates_px > 0, prior_min_pool >= "
                             f"{MIN_SAMPLE}, prior_guided_max_iters >= 1, prior_min_iters >= 0; got "
                             f"{self.prior_gates_px}, {self.prior_min_pool}, {self.prior_guided_max_iters}, "
                             f"{self.prior_min_iters}")
        if self.min_inliers < MIN_SAMPLE:
            raise ValueError(f"TwoSetRansacConfig.min_inliers must be >= {MIN_SAMPLE}, got {self.min_inliers}")


# ---------------------------------------------------------------------------------------------
# Epipolar helpers (shared with aerial.py)


def skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix [v]x of a (3,) vector."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def to_normalised(points_px: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixel positions -> (N, 2) normalised image coordinates K^-1 [x, y, 1]."""
    pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    h = np.column_stack([pts, np.ones(len(pts))]) @ np.linalg.inv(K).T
    return h[:, :2] / h[:, 2:3]


def fundamental_from_essential(E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """F = K2^-T E K1^-1 (pixel-to-pixel epipolar constraint x2^T F x1 = 0). Accepts (..., 3, 3)."""
    return np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)


def skew_stack(v: np.ndarray) -> np.ndarray:
    """(B, 3, 3) cross-product matrices of (B, 3) vectors."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def essential_from_pose(i2_T_i1: np.ndarray) -> np.ndarray | None:
    """(3, 3) essential matrix [t]x R (unit t) of a (4, 4) relative pose; None when the
    translation is zero or not finite (no epipolar geometry)."""
    T = np.asarray(i2_T_i1, dtype=np.float64)
    n = float(np.linalg.norm(T[:3, 3]))
    if not np.isfinite(T).all() or n < 1e-12:
        return None
    return skew(T[:3, 3] / n) @ T[:3, :3]


def homogeneous_t(points: np.ndarray) -> np.ndarray:
    """(N, 2) points -> (3, N) homogeneous columns (the layout `sampson_sq_h` wants)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.vstack([pts.T, np.ones(len(pts))])


def sampson_sq_h(F: np.ndarray, x1t: np.ndarray, x2t: np.ndarray) -> np.ndarray:
    """Squared Sampson distances for (3, N) homogeneous columns; F (3, 3) -> (N,), (C, 3, 3) -> (C, N)."""
    Fx1 = F @ x1t                                   # (..., 3, N)
    Ftx2 = np.swapaxes(F, -1, -2) @ x2t
    num = (x2t * Fx1).sum(axis=-2) ** 2
    den = Fx1[..., 0, :] ** 2 + Fx1[..., 1, :] ** 2 + Ftx2[..., 0, :] ** 2 + Ftx2[..., 1, :] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = num / den
    return np.where(den > 0, out, np.inf)


def sampson_signed_h(F: np.ndarray, x1t: np.ndarray, x2t: np.ndarray) -> np.ndarray:
    """Signed Sampson residuals (x2^T F x1 / gradient norm; squares are `sampson_sq_h`) for
    (3, N) homogeneous columns under (..., 3, 3) F -> (..., N); 0 where the gradient vanishes."""
    Fx1 = F @ x1t
    Ftx2 = np.swapaxes(F, -1, -2) @ x2t
    den = Fx1[..., 0, :] ** 2 + Fx1[..., 1, :] ** 2 + Ftx2[..., 0, :] ** 2 + Ftx2[..., 1, :] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (x2t * Fx1).sum(axis=-2) / np.sqrt(den)
    return np.where(den > 0, out, 0.0)


def sampson_sq(F: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Squared Sampson distances of (N, 2) correspondences under (3, 3) or stacked (C, 3, 3) F.

    Units are those of p1/p2 squared (px^2 for pixel coordinates). Returns (N,) or (C, N).
    """
    return sampson_sq_h(F, homogeneous_t(p1), homogeneous_t(p2))


def adaptive_iterations(inlier_ratio: float, sample_size: int, confidence: float, cap: int) -> int:
    """RANSAC iterations needed to draw one all-inlier sample with probability `confidence`."""
    if inlier_ratio <= 0:
        return cap
    p_good = inlier_ratio ** sample_size
    if p_good >= 1:
        return 1
    n = math.log(1 - confidence) / math.log(1 - p_good)
    return int(min(cap, math.ceil(n)))


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle in degrees of the rotation R_a R_b^T (0 when the rotations agree)."""
    c = (np.trace(R_a @ R_b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def median_parallax_deg(R: np.ndarray, x1n: np.ndarray, x2n: np.ndarray) -> float:
    """Median angle (degrees) between the rays of image 2 and the rotated rays of image 1."""
    if len(x1n) == 0:
        return 0.0
    r1 = np.column_stack([x1n, np.ones(len(x1n))]) @ R.T
    r2 = np.column_stack([x2n, np.ones(len(x2n))])
    r1 /= np.linalg.norm(r1, axis=1, keepdims=True)
    r2 /= np.linalg.norm(r2, axis=1, keepdims=True)
    return float(np.degrees(np.median(np.arccos(np.clip((r1 * r2).sum(axis=1), -1.0, 1.0)))))


def essential_least_squares(x1n: np.ndarray, x2n: np.ndarray) -> np.ndarray | None:
    """(3, 3) linear least-squares essential matrix of >= 8 normalised correspondences (N, 2):
    the eight-point null vector (isotropically conditioned), projected onto the essential
    manifold (singular values 1, 1, 0). None with fewer than 8 points."""
    if len(x1n) < 8:
        return None

    def conditioner(x):
        c = x.mean(axis=0)
        s = np.sqrt(2.0) / max(float(np.mean(np.linalg.norm(x - c, axis=1))), 1e-12)
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    T1, T2 = conditioner(x1n), conditioner(x2n)
    a, b = homogeneous_t(x1n).T @ T1.T, homogeneous_t(x2n).T @ T2.T
    A = (b[:, :, None] * a[:, None, :]).reshape(-1, 9)   # row k: kron(b_k, a_k), b^T M a = 0
    M = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 3)
    E = T2.T @ M @ T1
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def unstack_solutions(M: np.ndarray | None) -> np.ndarray:
    """OpenCV's (3C, 3) stacked solver output -> (C, 3, 3) float64 finite matrices (C may be 0)."""
    if M is None or M.size == 0 or M.shape[0] % 3:
        return np.zeros((0, 3, 3))
    Ms = M.reshape(-1, 3, 3).astype(np.float64)
    return Ms[np.all(np.isfinite(Ms), axis=(1, 2))]


# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Sets:
    """Pixel and normalised coordinates of the hypothesis (h) and validation (v) matches."""

    h1: np.ndarray
    h2: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    h1n: np.ndarray
    h2n: np.ndarray
    v1n: np.ndarray
    v2n: np.ndarray


def _gather(points1_px, points2_px, K1, K2, matches: PairMatches) -> _Sets:
    p1 = np.asarray(points1_px, dtype=np.float64).reshape(-1, 2)
    p2 = np.asarray(points2_px, dtype=np.float64).reshape(-1, 2)
    for name, idx, n in (("hypothesis[:, 0]", matches.hypothesis[:, 0], len(p1)),
                         ("hypothesis[:, 1]", matches.hypothesis[:, 1], len(p2)),
                         ("validation[:, 0]", matches.validation[:, 0], len(p1)),
                         ("validation[:, 1]", matches.validation[:, 1], len(p2))):
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(f"pair ({matches.i1}, {matches.i2}): {name} indices out of range "
                             f"[0, {n}) (min {idx.min()}, max {idx.max()})")
    h1, h2 = p1[matches.hypothesis[:, 0]], p2[matches.hypothesis[:, 1]]
    v1, v2 = p1[matches.validation[:, 0]], p2[matches.validation[:, 1]]
    return _Sets(h1, h2, v1, v2, to_normalised(h1, K1), to_normalised(h2, K2),
                 to_normalised(v1, K1), to_normalised(v2, K2))


class _Scorer:
    """Scores stacked essential candidates on both sets (higher is better).

    During sampling (`score`) the validation set may be a seeded random subset of at most
    `max_validation_scored` matches, its weight scaled by |V| / |subset| so the score estimates
    the full one; `score_full` and `truncated_cost` always use every match.
    """

    def __init__(self, sets: _Sets, K1, K2, config: TwoSetRansacConfig, rng: np.random.Generator):
        self.sets, self.K1, self.K2, self.config = sets, K1, K2, config
        self.K1i, self.K2iT = np.linalg.inv(K1), np.linalg.inv(K2).T
        self.t2 = config.threshold_px ** 2
        self.h1t, self.h2t = homogeneous_t(sets.h1), homogeneous_t(sets.h2)
        self.v1t, self.v2t = homogeneous_t(sets.v1), homogeneous_t(sets.v2)
        nv, cap = len(sets.v1), config.max_validation_scored
        sub = np.sort(rng.choice(nv, cap, replace=False)) if 0 < cap < nv else np.arange(nv)
        self.s1t, self.s2t = self.v1t[:, sub], self.v2t[:, sub]
        self.sub_weight = config.validation_weight * (nv / len(sub) if len(sub) else 0.0)

    def _errors(self, Es, v1t, v2t):
        F = self.K2iT @ Es @ self.K1i
        return sampson_sq_h(F, self.h1t, self.h2t), sampson_sq_h(F, v1t, v2t)

    def errors(self, Es: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared pixel Sampson errors on the hypothesis and the full validation set."""
        return self._errors(Es, self.v1t, self.v2t)

    def _combine(self, eh, ev, w):
        ih, iv = eh < self.t2, ev < self.t2
        if self.config.scoring == "msac":
            cost = np.minimum(eh, self.t2).sum(axis=-1) + w * np.minimum(ev, self.t2).sum(axis=-1)
            return -cost / self.t2, ih, iv
        return ih.sum(axis=-1) + w * iv.sum(axis=-1), ih, iv

    def score(self, Es: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sampling-time (C,) scores and (C, M) hypothesis, (C, K') validation-subset inlier masks."""
        eh, ev = self._errors(Es, self.s1t, self.s2t)
        return self._combine(eh, ev, self.sub_weight)

    def score_full(self, Es: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C,) scores and (C, M), (C, K) inlier masks on the full sets."""
        eh, ev = self.errors(Es)
        return self._combine(eh, ev, self.config.validation_weight)

    def truncated_cost(self, Es: np.ndarray) -> np.ndarray:
        """(C,) MSAC cost sum(min(e^2, T^2)) over both full sets (validation weighted), in px^2."""
        eh, ev = self.errors(Es)
        w = self.config.validation_weight
        return np.minimum(eh, self.t2).sum(axis=-1) + w * np.minimum(ev, self.t2).sum(axis=-1)


def _sample_batches(m: int, cap: int, rng: np.random.Generator):
    """Yield (B, 5) index samples from range(m), `SAMPLE_BATCH` at a time: every combination
    when there are at most `cap` of them, else random draws (without repetition in a sample)."""
    if math.comb(m, MIN_SAMPLE) <= cap:
        combos = np.array(list(combinations(range(m), MIN_SAMPLE)), dtype=np.int64).reshape(-1, MIN_SAMPLE)
        for k in range(0, len(combos), SAMPLE_BATCH):
            yield combos[k:k + SAMPLE_BATCH]
        return
    while True:
        yield np.array([rng.choice(m, MIN_SAMPLE, replace=False) for _ in range(SAMPLE_BATCH)])


@dataclass(slots=True)
class _Best:
    """The best candidate so far: sampling-time score, E (3, 3), hypothesis inlier mask (M,)."""

    score: float = -np.inf
    E: np.ndarray | None = None
    h: np.ndarray | None = None

    def offer(self, Es: np.ndarray, scorer: _Scorer) -> bool:
        """Score (C, 3, 3) candidates; keep the best if it beats the current one."""
        scores, ih, _ = scorer.score(Es)
        k = int(np.argmax(scores))
        if scores[k] > self.score:
            self.score, self.E, self.h = float(scores[k]), Es[k], ih[k]
            return True
        return False

    def ratio(self, pool: np.ndarray) -> float:
        """Inlier ratio of the best candidate among hypothesis matches `pool` (0 without one)."""
        return float(self.h[pool].mean()) if self.h is not None and len(pool) else 0.0


def _sample_loop(pool: np.ndarray, best: _Best, scorer: _Scorer, config: TwoSetRansacConfig,
                 rng: np.random.Generator, cap: int, min_iters: int) -> tuple[int, bool]:
    """Minimal samples drawn from hypothesis indices `pool` until the adaptive count (on the
    best candidate's inlier ratio within `pool`, never below `min_iters`) or `cap` iterations.

    Returns (iterations, converged): converged when every sample was tried or the adaptive
    count was reached within the cap."""
    s = scorer.sets
    n = len(pool)
    exhaustive = math.comb(n, MIN_SAMPLE) <= cap
    needed = adaptive_iterations(best.ratio(pool), MIN_SAMPLE, config.confidence, config.max_iters + 1)
    iterations = 0
    for batch in _sample_batches(n, cap, rng):
        if iterations >= cap or (not exhaustive and iterations >= max(needed, min_iters)):
            break
        batch = batch[: cap - iterations]
        iterations += len(batch)
        idx = pool[batch]
        Es, _ = essential_five_point(s.h1n[idx], s.h2n[idx])
        if len(Es) and best.offer(Es, scorer):
            needed = adaptive_iterations(best.ratio(pool), MIN_SAMPLE, config.confidence, config.max_iters + 1)
    return iterations, exhaustive or needed <= iterations


def _guided_phase(E_prior: np.ndarray, best: _Best, scorer: _Scorer, config: TwoSetRansacConfig,
                  rng: np.random.Generator) -> tuple[int, bool]:
    """Sampling from the prior-gated pools, tightest gate first, until one converges.

    Returns (iterations, converged)."""
    F = scorer.K2iT @ E_prior @ scorer.K1i
    err_sq = sampson_sq_h(F, scorer.h1t, scorer.h2t)
    budget = min(config.prior_guided_max_iters, config.max_iters)
    iterations, previous = 0, 0
    for gate in config.prior_gates_px:
        pool = np.flatnonzero(err_sq < gate ** 2)
        if len(pool) < config.prior_min_pool or len(pool) <= previous:
            continue
        previous = len(pool)
        done, converged = _sample_loop(pool, best, scorer, config, rng, budget - iterations, config.prior_min_iters)
        iterations += done
        if converged:
            return iterations, True
        if iterations >= budget:
            break
    return iterations, False


def _tangent_basis(t: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane orthogonal to the unit vector t."""
    a = np.eye(3)[int(np.argmin(np.abs(t)))]
    b1 = np.cross(t, a)
    b1 /= np.linalg.norm(b1)
    return np.column_stack([b1, np.cross(t, b1)])


def _refine_sampson(E: np.ndarray, p1: np.ndarray, p2: np.ndarray, K1, K2, max_iters: int = 15) -> np.ndarray:
    """Levenberg-Marquardt on the signed pixel Sampson residuals of inliers; E = [t]x R.

    Five parameters: a rotation vector applied to the decomposition's R0 and a step of the unit
    translation in its tangent plane. Forward-difference Jacobian from one stacked evaluation of
    the 6 perturbed models. Stops when the cost decreases by less than 1e-6 relatively."""
    # E ~ +-[t]x R0 for either rotation of the decomposition; the sign does not affect Sampson.
    R0, _, t0 = cv2.decomposeEssentialMat(E)
    t0 = t0.ravel() / np.linalg.norm(t0)
    B = _tangent_basis(t0)
    K1i, K2iT = np.linalg.inv(K1), np.linalg.inv(K2).T
    x1t, x2t = homogeneous_t(p1), homogeneous_t(p2)
    step = 1e-7

    def models(X: np.ndarray) -> np.ndarray:              # (S, 5) -> (S, 3, 3) essential matrices
        R = np.array([cv2.Rodrigues(w)[0] for w in X[:, :3]]) @ R0
        t = t0 + X[:, 3:] @ B.T
        return skew_stack(t / np.linalg.norm(t, axis=1, keepdims=True)) @ R

    def residuals(X: np.ndarray) -> np.ndarray:           # (S, 5) -> (S, N)
        return sampson_signed_h(K2iT @ models(X) @ K1i, x1t, x2t)

    x, lam = np.zeros(5), 1e-3
    stack = residuals(np.vstack([x, x + step * np.eye(5)]))
    r, cost = stack[0], float(stack[0] @ stack[0])
    for _ in range(max_iters):
        J = ((stack[1:] - r) / step).T                    # (N, 5)
        H, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(8):
            try:
                dx = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            except np.linalg.LinAlgError:
                break
            x_new = x + dx
            stack_new = residuals(np.vstack([x_new, x_new + step * np.eye(5)]))
            cost_new = float(stack_new[0] @ stack_new[0])
            if cost_new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        decrease = (cost - cost_new) / max(cost, 1e-300)
        x, stack, r, cost, lam = x_new, stack_new, stack_new[0], cost_new, max(lam / 10.0, 1e-9)
        if decrease < 1e-6:
            break
    return models(x[None])[0]


def _failure(matches: PairMatches, reason: str, iterations: int = 0, ih: int = 0, iv: int = 0) -> TwoViewResult:
    logger.info("pair (%d, %d): two-view estimation failed: %s", matches.i1, matches.i2, reason)
    report = TwoViewReport(len(matches.hypothesis), len(matches.validation), ih, iv, iterations, reason)
    return TwoViewResult(matches.i1, matches.i2, None, None, np.zeros((0, 2), np.int64), report)


def _finish(E: np.ndarray, in_h: np.ndarray, in_v: np.ndarray, sets: _Sets, matches: PairMatches,
            iterations: int, min_inliers: int, min_parallax_deg: float) -> TwoViewResult:
    """Cheirality (cv2.recoverPose) and parallax checks of a chosen E with its inlier masks."""
    x1 = np.vstack([sets.h1n[in_h], sets.v1n[in_v]])
    x2 = np.vstack([sets.h2n[in_h], sets.v2n[in_v]])
    pairs = np.vstack([matches.hypothesis[in_h], matches.validation[in_v]]).astype(np.int64)
    nh = int(in_h.sum())
    if len(x1) < min_inliers:
        return _failure(matches, f"no consensus: {len(x1)} inliers < min_inliers {min_inliers}",
                        iterations, nh, int(in_v.sum()))
    # Degeneracy first: under a pure rotation E is arbitrary, but one of its two rotations
    # explains the motion and leaves no parallax. (The twisted-pair rotation of a genuine motion is
    # 180 degrees off and never passes.)
    R_a, R_b, _ = cv2.decomposeEssentialMat(E)
    parallax = min(median_parallax_deg(R_a, x1, x2), median_parallax_deg(R_b, x1, x2))
    if parallax < min_parallax_deg:
        return _failure(matches, f"degenerate: median parallax {parallax:.3f} deg < {min_parallax_deg} deg "
                        "(pure rotation or tiny baseline)", iterations, nh, int(in_v.sum()))
    _, R, t, mask = cv2.recoverPose(E, x1, x2, np.eye(3))
    front = mask.ravel() > 0
    front_h, front_v = front[:nh], front[nh:]
    if front.sum() < min_inliers:
        return _failure(matches, f"cheirality: only {int(front.sum())} of {len(x1)} inliers in front of "
                        f"both cameras (< {min_inliers})", iterations, int(front_h.sum()), int(front_v.sum()))
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).ravel()
    t /= np.linalg.norm(t)
    report = TwoViewReport(len(matches.hypothesis), len(matches.validation), int(front_h.sum()),
                           int(front_v.sum()), iterations)
    return TwoViewResult(matches.i1, matches.i2, R, t, pairs[front], report)


def estimate_two_set_ransac(points1_px: np.ndarray, points2_px: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                            matches: PairMatches, config: TwoSetRansacConfig = TwoSetRansacConfig(),
                            prior_i2_T_i1: np.ndarray | None = None) -> TwoViewResult:
    """Relative pose i2_T_i1 (R, unit t) of a pair from its hypothesis and validation matches.

    points1_px: (N1, 2) float64 undistorted feature positions of image i1 (pixels);
    points2_px: (N2, 2) of image i2; K1, K2: (3, 3) camera matrices; matches index into them.
    prior_i2_T_i1: optional (4, 4) prior relative pose (any translation scale): scored as a
        candidate and used for the guided sampling phase (module docstring).
    Returns TwoViewResult whose inliers are drawn from both sets; failures are report reasons.
    """
    sets = _gather(points1_px, points2_px, K1, K2, matches)
    m = len(sets.h1)
    if m < MIN_SAMPLE:
        return _failure(matches, f"too few hypothesis matches: {m} < {MIN_SAMPLE}")
    rng = np.random.default_rng(config.seed)
    scorer = _Scorer(sets, K1, K2, config, rng)
    best = _Best()
    iterations, converged = 0, False
    E_prior = None if prior_i2_T_i1 is None else essential_from_pose(prior_i2_T_i1)
    guided = False
    if E_prior is not None:
        best.offer(E_prior[None], scorer)
        iterations, converged = _guided_phase(E_prior, best, scorer, config, rng)
        guided = converged
    if not converged and iterations < config.max_iters:
        more, _ = _sample_loop(np.arange(m), best, scorer, config, rng, config.max_iters - iterations,
                               config.min_iters)
        iterations += more
    best_E = best.E
    if best_E is None:
        return _failure(matches, "no consensus: no sample gave an essential matrix", iterations)
    if config.refit:
        # a winner that agrees with the prior is near the right geometry: its inliers are mostly
        # right, and the least-median refit needs far fewer samples to hit an all-inlier one
        best_E = _refit(best_E, scorer, config.prior_refit_lmeds_iters if guided else config.refit_lmeds_iters,
                        1 if guided else 2)
    best_score, in_h, in_v = scorer.score_full(best_E[None])
    logger.debug("pair (%d, %d): %d iterations, score %.2f, %d + %d inliers", matches.i1, matches.i2,
                 iterations, float(best_score[0]), in_h.sum(), in_v.sum())
    return _finish(best_E, in_h[0], in_v[0], sets, matches, iterations, config.min_inliers,
                   config.min_parallax_deg)


def lmeds_iterations(confidence: float, cap: int) -> int:
    """Samples of the least-median refit: enough to draw one all-inlier 5-sample with
    probability `confidence` when 45 % of the points are outliers (the assumption of OpenCV's
    LMedS, whose count this is), at most `cap`, at least 3."""
    p_good = (1.0 - LMEDS_OUTLIER_RATIO) ** MIN_SAMPLE
    return max(3, min(cap, round(math.log(1.0 - confidence) / math.log(1.0 - p_good))))


def _robust_refit(x1n: np.ndarray, x2n: np.ndarray, scorer: _Scorer, lmeds_iters: int) -> np.ndarray:
    """(C, 3, 3) candidates (C <= 1) of a least-median-of-squares fit over the current inliers of
    both sets: `lmeds_iterations` random 5-samples (seeded with `seed`), all solved at once by
    `essential_five_point`; the candidate with the smallest median squared Sampson distance
    (normalised coordinates; over at most `refit_lmeds_max_points` of the inliers) wins. It
    escapes a wrong winner whose inliers are partly matches of the right geometry (repeated
    texture; few hypothesis matches, section 4.1.2's extreme case)."""
    n = len(x1n)
    if n <= MIN_SAMPLE:
        return np.zeros((0, 3, 3))
    rng = np.random.default_rng(scorer.config.seed)
    samples = lmeds_iterations(scorer.config.confidence, lmeds_iters)
    idx = np.argpartition(rng.random((samples, n)), MIN_SAMPLE, axis=1)[:, :MIN_SAMPLE]
    Es, _ = essential_five_point(x1n[idx], x2n[idx])
    if len(Es) == 0:
        return np.zeros((0, 3, 3))
    m = scorer.config.refit_lmeds_max_points
    if 0 < m < n:  # drawn after the samples: their draw does not depend on the subset
        sub = rng.choice(n, m, replace=False)
        x1n, x2n, n = x1n[sub], x2n[sub], m
    err = sampson_sq_h(Es, homogeneous_t(x1n), homogeneous_t(x2n))
    median = np.partition(err, n // 2, axis=1)[:, n // 2]
    return Es[[int(np.argmin(median))]]


def _refit(E: np.ndarray, scorer: _Scorer, lmeds_iters: int, lmeds_rounds: int = 2, rounds: int = 10) -> np.ndarray:
    """Candidates from the current inliers - the 5-point LMedS over them
    (`_robust_refit`, `lmeds_iters` samples), linear least squares (`essential_least_squares`) and the
    Sampson refinement of the current E - kept while the truncated cost improves (the inlier set
    is re-selected each round; the LMedS candidate only in the first `lmeds_rounds` rounds,
    later rounds polish)."""
    s = scorer.sets
    for rnd in range(rounds):
        _, ih, iv = scorer.score_full(E[None])
        ih, iv = ih[0], iv[0]
        if ih.sum() + iv.sum() < MIN_SAMPLE:
            break
        x1n, x2n = np.vstack([s.h1n[ih], s.v1n[iv]]), np.vstack([s.h2n[ih], s.v2n[iv]])
        p1, p2 = np.vstack([s.h1[ih], s.v1[iv]]), np.vstack([s.h2[ih], s.v2[iv]])
        candidates = list(_robust_refit(x1n, x2n, scorer, lmeds_iters)) if rnd < lmeds_rounds else []
        linear = essential_least_squares(x1n, x2n)
        if linear is not None:
            candidates.append(linear)
        candidates.append(_refine_sampson(E, p1, p2, scorer.K1, scorer.K2))
        cand = np.stack(candidates + [E])
        # judged by the truncated (MSAC) cost whatever the scoring: counting is blind to accuracy
        k = int(np.argmin(scorer.truncated_cost(cand)))
        if k == len(cand) - 1:
            break
        E = cand[k]
    return E


def plain_ransac(points1_px: np.ndarray, points2_px: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                 matches: PairMatches, config: TwoSetRansacConfig = TwoSetRansacConfig()) -> TwoViewResult:
    """Baseline: cv2.findEssentialMat (RANSAC) on the hypothesis set only, then cv2.recoverPose.

    The pixel threshold is converted to normalised units with the mean focal length of both
    cameras; cv2's RNG is seeded with `config.seed`. The validation set is ignored. cv2 does not
    report its iteration count, so the report's `iterations` is the cap `max_iters`.
    """
    sets = _gather(points1_px, points2_px, K1, K2, matches)
    m = len(sets.h1)
    if m < MIN_SAMPLE:
        return _failure(matches, f"too few hypothesis matches: {m} < {MIN_SAMPLE}")
    focal = float(np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]]))
    cv2.setRNGSeed(config.seed)
    E, mask = cv2.findEssentialMat(sets.h1n, sets.h2n, np.eye(3), method=cv2.RANSAC,
                                   prob=config.confidence, threshold=config.threshold_px / focal,
                                   maxIters=config.max_iters)
    if E is None or E.shape[0] < 3:
        return _failure(matches, "no consensus: cv2.findEssentialMat found no model")
    E = E[:3].astype(np.float64)
    in_h = mask.ravel() > 0
    in_v = np.zeros(len(sets.v1), bool)
    return _finish(E, in_h, in_v, sets, matches, config.max_iters, config.min_inliers, config.min_parallax_deg)
