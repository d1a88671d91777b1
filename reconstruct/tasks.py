"""The tasks the worker pool runs: per-image feature extraction, and per-pair matching,
verification and fundamental fits. A pair task reads its two images through a `PairSource`
(`reconstruct.store_tasks.PairImages` reads them from the feature store), so nothing large
crosses a process boundary and no module holds state between tasks.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from reconstruct.allocator import keep_large_blocks_in_heap
from reconstruct.features import SiftConfig, detect_sift
from reconstruct.focal import pair_fundamental
from reconstruct.guard import ESTIMATOR_ERRORS, estimator_failure
from reconstruct.inputs import load_image
from reconstruct.matching import RatioTestConfig, ratio_test_split
from reconstruct.texture_filter import TextureFilterConfig, filter_features
from reconstruct.two_view import TwoSetRansacConfig, estimate_two_set_ransac
from reconstruct.types import Features, PairMatches, TwoViewReport, TwoViewResult, ViewInput

logger = logging.getLogger(__name__)


def init_worker() -> None:
    """Pool initialiser: single-threaded OpenCV, BLAS and OpenMP (the pool is the parallelism:
    nested thread pools oversubscribe the cores), large blocks kept in the heap
    (`reconstruct.allocator`)."""
    cv2.setNumThreads(1)
    keep_large_blocks_in_heap()
    threadpool_limits(1)


@dataclass(frozen=True, slots=True)
class ImageFeatures:
    """Stage 1's product for one view: features None when the image could not be decoded
    (`reason` says why); num_clusters None when the texture filter did not run."""

    features: Features | None
    intrinsics: Intrinsics | None
    num_detected: int
    num_clusters: int | None
    reason: str | None


def extract_features(view: ViewInput, max_image_px: int | None, sift: SiftConfig,
                     texture: TextureFilterConfig | None) -> ImageFeatures:
    """Decode (downscaled to `max_image_px`), detect SIFT and, with `texture`, drop repeated texture."""
    loaded = load_image(view, max_image_px)
    if loaded.image is None:
        return ImageFeatures(None, loaded.intrinsics, 0, None, loaded.reason)
    try:
        feats = detect_sift(loaded.image, sift)
    except ESTIMATOR_ERRORS as exc:
        return ImageFeatures(None, loaded.intrinsics, 0, None, estimator_failure("SIFT", view.name, exc))
    if texture is None:
        return ImageFeatures(feats, loaded.intrinsics, len(feats), None, None)
    try:
        kept, result = filter_features(feats, texture)
    except ESTIMATOR_ERRORS as exc:
        return ImageFeatures(None, loaded.intrinsics, len(feats), None,
                             estimator_failure("texture filter", view.name, exc))
    return ImageFeatures(kept, loaded.intrinsics, len(feats), result.report.num_clusters, None)


class PairSource(Protocol):
    """Where a pair task reads image i's features and its undistorted (F_i, 2) keypoints."""

    def features(self, i: int) -> Features: ...

    def undistorted_px(self, i: int) -> np.ndarray: ...


def match_pair(shared: PairSource, i1: int, i2: int, config: RatioTestConfig) -> PairMatches:
    """Ratio-test matches of images i1 and i2, split into hypothesis and validation sets (none
    when the matcher fails: verification then reports the pair as having too few matches)."""
    try:
        return ratio_test_split(shared.features(i1), shared.features(i2), i1, i2, config)
    except ESTIMATOR_ERRORS as exc:
        estimator_failure("matching", f"pair ({i1}, {i2})", exc)
        empty = np.zeros((0, 2), np.int64)
        return PairMatches(i1, i2, empty, empty)


def verify_pair(shared: PairSource, matches: PairMatches, K1: np.ndarray, K2: np.ndarray,
                config: TwoSetRansacConfig, prior_i2_T_i1: np.ndarray | None) -> TwoViewResult:
    """Two-set RANSAC of one pair on its undistorted keypoints; an estimator's error is the pair's reason."""
    try:
        return estimate_two_set_ransac(shared.undistorted_px(matches.i1), shared.undistorted_px(matches.i2), K1, K2,
                                       matches, config, prior_i2_T_i1)
    except ESTIMATOR_ERRORS as exc:
        reason = estimator_failure("two-view estimation", f"pair ({matches.i1}, {matches.i2})", exc)
        report = TwoViewReport(len(matches.hypothesis), len(matches.validation), 0, 0, 0, reason)
        return TwoViewResult(matches.i1, matches.i2, None, None, np.zeros((0, 2), np.int64), report)


def fit_pair_fundamental(shared: PairSource, matches: PairMatches, threshold_px: float,
                         seed: int) -> tuple[np.ndarray | None, int]:
    """F of one pair from its hypothesis matches (for the self-calibration)."""
    h = matches.hypothesis
    return pair_fundamental(shared.undistorted_px(matches.i1)[h[:, 0]], shared.undistorted_px(matches.i2)[h[:, 1]],
                            threshold_px, seed)
