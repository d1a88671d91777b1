"""The first paper's two-set RANSAC for the essential matrix of an image pair (section 4.1.2).

The ratio test splits nearest-neighbour matches into a *hypothesis* set (passes) and a
*validation* set (fails; on repeated texture most matches land there, many of them still correct).
Minimal samples of 5 are drawn only from the hypothesis set, each solved by the 5-point solver of
`reconstruct.five_point` (`SAMPLE_BATCH` samples at a time, up to 10 candidates each), and every
candidate is scored on both sets, so the validation matches vote without being able to propose:
- score = inliers(hypothesis) + w * inliers(validation) ("ransac"), or the MSAC truncated cost
  sum(min(e^2, T^2)) over the hypothesis set plus w times that over the validation set ("msac"),
  e the Sampson distance in pixels under the candidate's F = K2^-T E K1^-1;
- the iteration count adapts to the hypothesis inlier ratio; a hypothesis set small enough that
  all C(M, 5) samples fit in the budget is searched exhaustively;
- the winner is refitted from all its inliers (`_refit`): candidates from a 5-point
  least-median-of-squares fit over them, linear eight-point least squares and Levenberg-Marquardt
  on the pixel Sampson error, each kept while the truncated cost drops.

With a pose prior (`prior_i2_T_i1`, e.g. the robot's pose tags) the prior's E is scored as one
more candidate, and a *guided* phase first samples the hypothesis matches within a gate of the
prior's epipolar geometry, tightest gate (`prior_gates_px`) first: an accurate prior puts nearly
only inliers in a tight pool, so the adaptive count stops after tens of samples; a wrong prior
never converges within `prior_guided_max_iters` and the unguided sampling continues with the
remaining budget, so a bad prior costs time, not the pose.

All randomness comes from `numpy.random.default_rng(config.seed)`. Pixels are undistorted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from reconstruct.epipolar import (
    essential_from_pose,
    essential_least_squares,
    homogeneous_t,
    refine_essential_sampson,
    sampson_sq_h,
)
from reconstruct.errors import InputError
from reconstruct.five_point import essential_five_point
from reconstruct.ransac import adaptive_iterations, lmeds_iterations, sample_batches

MIN_SAMPLE = 5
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
            raise InputError(f"TwoSetRansacConfig.validation_weight must be >= 0, got {self.validation_weight}")
        if not self.threshold_px > 0:
            raise InputError(f"TwoSetRansacConfig.threshold_px must be > 0, got {self.threshold_px}")
        if self.max_iters < 1 or not 0 <= self.min_iters <= self.max_iters:
            raise InputError("TwoSetRansacConfig needs 0 <= min_iters <= max_iters and max_iters >= 1, "
                             f"got min_iters={self.min_iters}, max_iters={self.max_iters}")
        if not 0 < self.confidence < 1:
            raise InputError(f"TwoSetRansacConfig.confidence must be in (0, 1), got {self.confidence}")
        if self.scoring not in ("ransac", "msac"):
            raise InputError(f"TwoSetRansacConfig.scoring must be 'ransac' or 'msac', got {self.scoring!r}")
        if self.refit_lmeds_iters < 1 or self.prior_refit_lmeds_iters < 1:
            raise InputError("TwoSetRansacConfig.refit_lmeds_iters and prior_refit_lmeds_iters must be >= 1, got "
                             f"{self.refit_lmeds_iters} and {self.prior_refit_lmeds_iters}")
        if self.refit_lmeds_max_points < 0:
            raise InputError("TwoSetRansacConfig.refit_lmeds_max_points must be >= 0, got "
                             f"{self.refit_lmeds_max_points}")
        if self.max_validation_scored < 0:
            raise InputError(f"TwoSetRansacConfig.max_validation_scored must be >= 0, got {self.max_validation_scored}")
        if (any(not g > 0 for g in self.prior_gates_px) or list(self.prior_gates_px) != sorted(self.prior_gates_px)
                or self.prior_min_pool < MIN_SAMPLE or self.prior_guided_max_iters < 1 or self.prior_min_iters < 0):
            raise InputError("TwoSetRansacConfig needs increasing prior_gates_px > 0, prior_min_pool >= "
                             f"{MIN_SAMPLE}, prior_guided_max_iters >= 1, prior_min_iters >= 0; got "
                             f"{self.prior_gates_px}, {self.prior_min_pool}, {self.prior_guided_max_iters}, "
                             f"{self.prior_min_iters}")
        if self.min_inliers < MIN_SAMPLE:
            raise InputError(f"TwoSetRansacConfig.min_inliers must be >= {MIN_SAMPLE}, got {self.min_inliers}")


@dataclass(frozen=True, slots=True)
class MatchSets:
    """Pixel (h1, h2, v1, v2: (M, 2) / (K, 2) float64) and normalised (h1n ...) coordinates of a
    pair's hypothesis (h) and validation (v) matches in images 1 and 2."""

    h1: np.ndarray
    h2: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    h1n: np.ndarray
    h2n: np.ndarray
    v1n: np.ndarray
    v2n: np.ndarray


class _Scorer:
    """Scores stacked essential candidates on both sets (higher is better).

    During sampling (`score`) the validation set may be a seeded random subset of at most
    `max_validation_scored` matches, its weight scaled by |V| / |subset| so the score estimates
    the full one; `combine_full` and `truncated_cost` always use every match.
    """

    def __init__(self, sets: MatchSets, K1, K2, config: TwoSetRansacConfig, rng: np.random.Generator):
        self.sets, self.K1, self.K2, self.config = sets, K1, K2, config
        self.K1i, self.K2iT = np.linalg.inv(K1), np.linalg.inv(K2).T
        self.t2 = config.threshold_px ** 2
        self.h1t, self.h2t = homogeneous_t(sets.h1), homogeneous_t(sets.h2)
        self.v1t, self.v2t = homogeneous_t(sets.v1), homogeneous_t(sets.v2)
        nv, cap = len(sets.v1), config.max_validation_scored
        sub = np.sort(rng.choice(nv, cap, replace=False)) if 0 < cap < nv else np.arange(nv)
        # both sets side by side (hypothesis first): one Sampson evaluation per candidate stack
        self.full1t, self.full2t = np.hstack([self.h1t, self.v1t]), np.hstack([self.h2t, self.v2t])
        self.sub1t, self.sub2t = np.hstack([self.h1t, self.v1t[:, sub]]), np.hstack([self.h2t, self.v2t[:, sub]])
        self.sub_weight = config.validation_weight * (nv / len(sub) if len(sub) else 0.0)

    def _errors(self, Es, x1t, x2t):
        err = sampson_sq_h(self.K2iT @ Es @ self.K1i, x1t, x2t)
        m = self.h1t.shape[1]
        return err[..., :m], err[..., m:]

    def errors(self, Es: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared pixel Sampson errors on the hypothesis and the full validation set."""
        return self._errors(Es, self.full1t, self.full2t)

    def _truncated(self, eh, ev, w):
        return np.minimum(eh, self.t2).sum(axis=-1) + w * np.minimum(ev, self.t2).sum(axis=-1)

    def _combine(self, eh, ev, w):
        ih, iv = eh < self.t2, ev < self.t2
        if self.config.scoring == "msac":
            return -self._truncated(eh, ev, w) / self.t2, ih, iv
        return ih.sum(axis=-1) + w * iv.sum(axis=-1), ih, iv

    def score(self, Es: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sampling-time (C,) scores and (C, M) hypothesis, (C, K') validation-subset inlier masks."""
        eh, ev = self._errors(Es, self.sub1t, self.sub2t)
        return self._combine(eh, ev, self.sub_weight)

    def combine_full(self, eh: np.ndarray, ev: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C,) scores and (C, M), (C, K) inlier masks on the full sets, from the candidates'
        squared errors (`errors`)."""
        return self._combine(eh, ev, self.config.validation_weight)

    def truncated_cost(self, eh: np.ndarray, ev: np.ndarray) -> np.ndarray:
        """(C,) MSAC cost sum(min(e^2, T^2)) over both full sets (validation weighted), in px^2,
        from the candidates' squared errors (`errors`)."""
        return self._truncated(eh, ev, self.config.validation_weight)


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
    for batch in sample_batches(n, MIN_SAMPLE, SAMPLE_BATCH, cap, rng):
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


@dataclass(frozen=True, slots=True)
class _Scored:
    """A refit candidate: E (3, 3), its squared pixel errors on the hypothesis (M,) and validation
    (K,) sets and its truncated cost."""

    E: np.ndarray
    eh: np.ndarray
    ev: np.ndarray
    cost: float


def _scored(Es: list[np.ndarray], scorer: _Scorer) -> list[_Scored]:
    """Errors and truncated costs of candidates `Es` (solved together)."""
    if not Es:
        return []
    eh, ev = scorer.errors(np.stack(Es))
    cost = scorer.truncated_cost(eh, ev)
    return [_Scored(E, eh[k], ev[k], float(cost[k])) for k, E in enumerate(Es)]


def _refit(E: np.ndarray, scorer: _Scorer, lmeds_iters: int, lmeds_rounds: int = 2, rounds: int = 10) -> _Scored:
    """Candidates from the current inliers - the 5-point LMedS over them
    (`_robust_refit`, `lmeds_iters` samples), linear least squares (`essential_least_squares`) and the
    Sampson refinement of the current E - kept while the truncated cost improves (the inlier set
    is re-selected each round; the LMedS candidate only in the first `lmeds_rounds` rounds,
    later rounds polish). Returns the final E with its errors.

    Each candidate's errors are computed once: the kept one's give the next round's inliers, and
    the LMedS and linear candidates of an inlier set that did not change are the last round's."""
    s = scorer.sets
    current = _scored([E], scorer)[0]
    fitted_on, robust, linear = None, None, None   # the inlier masks the LMedS and linear fits are of
    for rnd in range(rounds):
        ih, iv = current.eh < scorer.t2, current.ev < scorer.t2
        if ih.sum() + iv.sum() < MIN_SAMPLE:
            break
        if fitted_on is None or not (np.array_equal(fitted_on[0], ih) and np.array_equal(fitted_on[1], iv)):
            fitted_on, robust, linear = (ih, iv), None, None
        p1, p2 = np.vstack([s.h1[ih], s.v1[iv]]), np.vstack([s.h2[ih], s.v2[iv]])
        use_robust = rnd < lmeds_rounds
        fit_robust, fit_linear = use_robust and robust is None, linear is None
        if fit_robust or fit_linear:
            x1n, x2n = np.vstack([s.h1n[ih], s.v1n[iv]]), np.vstack([s.h2n[ih], s.v2n[iv]])
        new_robust = list(_robust_refit(x1n, x2n, scorer, lmeds_iters)) if fit_robust else []
        new_linear = [e for e in [essential_least_squares(x1n, x2n)] if e is not None] if fit_linear else []
        scored = _scored(new_robust + new_linear + [refine_essential_sampson(current.E, p1, p2, scorer.K1, scorer.K2)],
                         scorer)
        if fit_robust:
            robust = scored[:len(new_robust)]
        if fit_linear:
            linear = scored[len(new_robust):-1]
        cand = (robust if use_robust else []) + linear + [scored[-1], current]
        # judged by the truncated (MSAC) cost whatever the scoring: counting is blind to accuracy
        k = int(np.argmin([c.cost for c in cand]))
        if k == len(cand) - 1:
            break
        current = cand[k]
    return current


@dataclass(frozen=True, slots=True)
class Consensus:
    """The two-set RANSAC's answer. E: (3, 3) float64 essential matrix (None when no sample gave
    one); hypothesis_inliers (M,), validation_inliers (K,): bool masks under E on the full sets;
    score: its full-set score; iterations: minimal samples drawn (guided and unguided)."""

    E: np.ndarray | None
    hypothesis_inliers: np.ndarray
    validation_inliers: np.ndarray
    score: float
    iterations: int


def two_set_consensus(sets: MatchSets, K1: np.ndarray, K2: np.ndarray, config: TwoSetRansacConfig,
                      prior_i2_T_i1: np.ndarray | None = None) -> Consensus:
    """Essential matrix of a pair's match sets (at least `MIN_SAMPLE` hypothesis matches) by the
    two-set RANSAC of the module docstring, guided by `prior_i2_T_i1` (4, 4) when given."""
    m = len(sets.h1)
    if m < MIN_SAMPLE:
        raise InputError(f"two_set_consensus needs >= {MIN_SAMPLE} hypothesis matches, got {m}")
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
        return Consensus(None, np.zeros(m, bool), np.zeros(len(sets.v1), bool), -np.inf, iterations)
    if config.refit:
        # a winner that agrees with the prior is near the right geometry: its inliers are mostly
        # right, and the least-median refit needs far fewer samples to hit an all-inlier one
        final = _refit(best_E, scorer, config.prior_refit_lmeds_iters if guided else config.refit_lmeds_iters,
                       1 if guided else 2)
        best_E, errors = final.E, (final.eh[None], final.ev[None])
    else:
        errors = scorer.errors(best_E[None])
    score, in_h, in_v = scorer.combine_full(*errors)
    return Consensus(best_E, in_h[0], in_v[0], float(score[0]), iterations)
