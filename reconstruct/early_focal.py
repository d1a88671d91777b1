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
from rig.core.camera import Intrinsics

logger = logging.getLogger(__name__)


class EarlyFocal:
    """Waits for the F fits of the pairs (a < b) among the first `ceil(early_fraction * N)`
    views (by index) of `pairs`, then estimates the focal from them (with `priors`, (4, 4)
    world_T_cam per view, or None). A pair of an image that cannot be decoded leaves the set.
    `calibration` is set once a focal was found; until then, and for good when the estimate found
    none, when the early set holds fewer than `early_min_pairs` pairs, when the views' known
    sizes (their intrinsics, from the headers) differ or when every view is among the first, the
    pairs are only fitted and the focal waits for all of them. `seconds`: the wall time spent
    here (the estimate, inside the front end's features lap)."""

    def __init__(self, views: Sequence[ViewInput], pairs: Sequence[tuple[int, int]],
                 priors: Sequence[np.ndarray] | None, config: SelfCalibrationConfig):
        t0 = time.perf_counter()
        self.first_views = math.ceil(config.early_fraction * len(views))
        self.pairs, self.priors, self.config = pairs, priors, config
        self.waiting = {k for k, (a, b) in enumerate(pairs) if max(a, b) < self.first_views}
        self.fits: dict[int, tuple[np.ndarray | None, int]] = {}
        self.intrinsics_seen: dict[int, Intrinsics] = {}
        self.calibration: SelfCalibration | None = None
        self.reference: Intrinsics | None = None
        why = None
        if self.first_views >= len(views):
            why = "every image is among the first"
        elif len(self.waiting) < config.early_min_pairs:
            why = f"{len(self.waiting)} pairs among the first {self.first_views} images (< {config.early_min_pairs})"
        elif len(sizes := {(v.intrinsics.width_px, v.intrinsics.height_px) for v in views if v.intrinsics}) > 1:
            why = f"images of {len(sizes)} sizes"
        self.open = why is None
        if why is not None and config.early_fraction < 1:
            logger.info("no early self-calibration (%s): the focal waits for every pair", why)
        self.seconds = time.perf_counter() - t0

    def fitted(self, k: int, fit: tuple[np.ndarray | None, int], intrinsics: tuple[Intrinsics, Intrinsics]) -> bool:
        """Pair k's (F or None, inliers) is in, fitted with its images' `intrinsics`; True when it
        was the last one of the early set and a focal was found from them."""
        if not self.open or k not in self.waiting:
            return False
        self.waiting.discard(k)
        self.fits[k] = fit
        self.intrinsics_seen.update(zip(self.pairs[k], intrinsics))
        return self._estimate_when_complete()

    def image_failed(self, i: int) -> bool:
        """View i cannot be decoded: its pairs leave the early set (as they leave the selection);
        True when that completed the set and a focal was found."""
        if not self.open:
            return False
        self.waiting -= {k for k in self.waiting if i in self.pairs[k]}
        return self._estimate_when_complete()

    def _estimate_when_complete(self) -> bool:
        if self.waiting or not self.open:
            return False
        self.open = False
        if len(self.fits) < self.config.early_min_pairs:  # images of the first failed: too few left
            logger.info("no early self-calibration (%d pairs among the first %d images left): the focal waits for "
                        "every pair", len(self.fits), self.first_views)
            return False
        t0 = time.perf_counter()
        ks = sorted(self.fits)
        used = sorted({i for k in ks for i in self.pairs[k]})
        at = {i: p for p, i in enumerate(used)}
        intrinsics = [self.intrinsics_seen[i] for i in used]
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
        """The pipelined pass is over: pairs fitted later (of the redo pass, with their own
        indices) are not of the early set."""
        self.open = False

    def intrinsics(self, image_intrinsics: Intrinsics) -> Intrinsics:
        """An image's intrinsics with the early focal (which must have been found)."""
        return with_focal([image_intrinsics], self.calibration.focal_px, self.reference)[0]
