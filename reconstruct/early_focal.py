"""The pipelined SIFT front end's self-calibration, done early: one shared focal from the F of
the pairs among the first images, found as soon as those are fitted, so that every later pair is
verified while the remaining images are still being extracted
(`SelfCalibrationConfig.early_fraction`)."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from reconstruct.focal import SelfCalibration, SelfCalibrationConfig, shared_focal, with_focal
from reconstruct.types import ViewInput
from reconstruct.tasks import ImageFeatures
from rig.core.camera import Intrinsics
from rig.core.images import image_size_px

logger = logging.getLogger(__name__)


class EarlyFocal:
    """Waits for the F fits of the pairs (a < b) among the first `ceil(early_fraction * N)`
    views of `pairs`, then estimates the focal from them (with `priors`, (4, 4) world_T_cam per
    view, or None). `calibration` is set once a focal was found; until then (and for good when the
    early estimate found none, when the views' headers give more than one size, or when every
    view is among the first) the pairs are only fitted and the focal waits for all of them.
    `seconds`: the wall time spent here (the headers read and the estimate)."""

    def __init__(self, views: Sequence[ViewInput], pairs: Sequence[tuple[int, int]],
                 priors: Sequence[np.ndarray] | None, config: SelfCalibrationConfig):
        t0 = time.perf_counter()
        self.first_views = math.ceil(config.early_fraction * len(views))
        self.pairs, self.priors, self.config = pairs, priors, config
        self.waiting = {k for k, (a, b) in enumerate(pairs) if max(a, b) < self.first_views}
        self.fits: dict[int, tuple[np.ndarray | None, int]] = {}
        self.calibration: SelfCalibration | None = None
        self.reference: Intrinsics | None = None
        self.open = self.first_views < len(views) and bool(self.waiting) and self._one_size(views)
        self.seconds = time.perf_counter() - t0

    @staticmethod
    def _one_size(views: Sequence[ViewInput]) -> bool:
        sizes = {image_size_px(v.path) for v in views}
        return len(sizes) == 1 and None not in sizes

    def fitted(self, k: int, fit: tuple[np.ndarray | None, int], images: Sequence[ImageFeatures | None]) -> bool:
        """Pair k's (F or None, inliers) is in; True when it was the last one of the early set and
        a focal was found from them (`images`: the views' features so far)."""
        if not self.open or k not in self.waiting:
            return False
        self.waiting.discard(k)
        self.fits[k] = fit
        if self.waiting:
            return False
        self.open = False
        t0 = time.perf_counter()
        ks = sorted(self.fits)
        used = sorted({i for k in ks for i in self.pairs[k]})
        at = {i: p for p, i in enumerate(used)}
        intrinsics = [images[i].intrinsics for i in used]
        priors = None if self.priors is None else [self.priors[i] for i in used]
        _, calibration = shared_focal(intrinsics, [(at[self.pairs[k][0]], at[self.pairs[k][1]]) for k in ks],
                                      [self.fits[k] for k in ks], priors, self.config)
        self.seconds += time.perf_counter() - t0
        if calibration.focal_px is None:
            logger.info("early self-calibration from the first %d images found no focal (%s): waiting for every pair",
                        self.first_views, calibration.reason)
            return False
        logger.info("early self-calibration: focal %.1f px from the %d pairs among the first %d images; the pairs "
                    "are verified from now on", calibration.focal_px, len(ks), self.first_views)
        self.calibration, self.reference = replace(calibration, first_images=self.first_views), intrinsics[0]
        return True

    def close(self) -> None:
        """The pipelined pass is over: pairs fitted later are not of the early set."""
        self.open = False

    def intrinsics(self, image: ImageFeatures) -> Intrinsics:
        """An image's intrinsics with the early focal (which must have been found)."""
        return with_focal([image.intrinsics], self.calibration.focal_px, self.reference)[0]
