"""One SIFT front end's state over the feature store: the images and pair products so far, the
store keys of each pair's job (hashed once each), and the reads and writes of the store.

`reconstruct.sift_front_end` schedules the work; this module holds what it has produced and turns
a pair into the job a worker runs (`store_tasks.PairJob`), taking it from the store when an earlier
run with the same settings computed it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from reconstruct.early_focal import EarlyFocal
from reconstruct.feature_store import FeatureStore, image_key, pair_key
from reconstruct.inputs import Dataset
from reconstruct.store_tasks import (Extracted, PairJob, PairOutcome, fit_from_record, fit_record, result_from_record,
                                     result_record)
from reconstruct.tasks import ImageFeatures
from reconstruct.types import TwoViewReport, TwoViewResult
from reconstruct.workers import WorkerPool
from rig.core.camera import Intrinsics
from rig.core.geometry import invert_transform

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class _VerifyKey:
    """A pair's verification store key and what it was hashed from that can change within a run:
    both cameras' K as bytes (the shared focal refines) and the images' intrinsics objects (the
    same objects unless an image is re-extracted)."""

    K_bytes: tuple[bytes, bytes]
    ia: object
    ib: object
    key: str

    def made_with(self, K_bytes: tuple[bytes, bytes], ia: object, ib: object) -> bool:
        return self.K_bytes == K_bytes and self.ia is ia and self.ib is ib


class FrontEndRun:
    """One front end's state: the images and pair outcomes so far, their counts, and the store keys."""

    def __init__(self, dataset: Dataset, config, pool: WorkerPool, store: FeatureStore):
        self.dataset, self.config, self.pool, self.store = dataset, config, pool, store
        images = config.images
        self.texture = images.texture_filter if dataset.has_priors or images.texture_filter_without_priors else None
        self.keys = [image_key(v, images.max_image_px, images.sift, self.texture) for v in dataset.views]
        self.images: list[ImageFeatures | None] = [None] * len(dataset.views)
        self.selfcal = dataset.intrinsics_estimated and config.self_calibration.enabled
        self.poses = [v.prior_world_T_cam for v in dataset.views] \
            if dataset.has_priors and dataset.prior_rotation_known else None
        self.counts = {"images_extracted": 0, "images_from_store": 0, "pairs_computed": 0, "pairs_from_store": 0,
                       "matches_from_store": 0, "store_entries_damaged": 0}
        self.task_s = {"extraction": 0.0, "pairs": 0.0}
        self.worker_peak_mb = 0.0
        self.reextracted: set[int] = set()
        self.early: EarlyFocal | None = None
        self.stored_verifications: set[str] = set()
        # store keys already hashed (a pair's job is built two or three times): matches per (a, b),
        # verification per (k, a, b) with the K bytes and the image intrinsics it was made with
        self.match_keys: dict[tuple[int, int], str] = {}
        self.verify_keys: dict[tuple[int, int, int], _VerifyKey] = {}

    # -------------------------------------------------------------- jobs

    def job(self, k: int, a: int, b: int, intrinsics: Callable[[int], Intrinsics] | None) -> PairJob:
        """The job of pair k between views a < b; with `intrinsics` (view index -> its
        intrinsics) it verifies, else (self-calibration pending) it fits F."""
        ia, ib = self.images[a].intrinsics, self.images[b].intrinsics
        cfg = self.config
        match_key = self.match_keys.get((a, b))
        if match_key is None:
            match_key = self.match_keys[a, b] = pair_key("matches", self.keys[a], self.keys[b], cfg.ratio_test)
        fit = verify = None
        if intrinsics is None:
            thr, seed = cfg.ransac.threshold_px, cfg.ransac.seed + k
            fit = (pair_key("fundamental", match_key, ia, ib, thr, seed), thr, seed)
        else:
            ransac = replace(cfg.ransac, seed=cfg.ransac.seed + k)
            prior = None if self.poses is None else invert_transform(self.poses[b]) @ self.poses[a]
            K1, K2 = intrinsics(a).K, intrinsics(b).K
            made, K_bytes = self.verify_keys.get((k, a, b)), (K1.tobytes(), K2.tobytes())
            if made is None or not made.made_with(K_bytes, ia, ib):
                made = self.verify_keys[k, a, b] = _VerifyKey(K_bytes, ia, ib, pair_key(
                    "verification", match_key, ia, ib, K1, K2, ransac, prior))
            verify = (made.key, K1, K2, ransac, prior)
        return PairJob(k, a, b, (self.keys[a], self.keys[b]), (ia, ib), match_key, cfg.ratio_test, fit, verify)

    def _record(self, key: str, read: Callable):
        record = self.store.get("pairs", key)
        try:
            return None if record is None else read(record)
        except (KeyError, ValueError):
            return self.store.damaged("pairs", key, key, "arrays of the wrong shape")

    def from_store(self, job: PairJob) -> PairOutcome | None:
        """The job's products from the store, when all of them are there (a fresh run's store
        was started over by the pipeline, so it holds only this run's)."""
        fit = result = None
        if job.fit is not None and (fit := self._record(job.fit[0], fit_from_record)) is None:
            return None
        if job.verify is not None:
            result = self._record(job.verify[0], lambda r: result_from_record(job.i1, job.i2, r))
            if result is None:
                return None
            self.stored_verifications.add(job.verify[0])
        counts = (result.report.num_hypothesis, result.report.num_validation) if result is not None else (-1, -1)
        return PairOutcome(job, None, *counts, fit, result, 0.0, 0.0)

    def keep(self, out: PairOutcome) -> PairOutcome:
        """Write a computed pair's new products to the store."""
        job = out.job
        self.counts["pairs_computed"] += 1
        self.counts["matches_from_store"] += out.matches_record is None
        self.task_s["pairs"] += out.seconds
        self.worker_peak_mb = max(self.worker_peak_mb, out.peak_rss_mb)
        name = f"pair ({self.dataset.views[job.i1].name}, {self.dataset.views[job.i2].name})"
        if out.matches_record is not None:
            self.store.put("pairs", job.match_key, name + " matches", out.matches_record)
        if out.fit is not None:
            self.store.put("pairs", job.fit[0], name + " F", fit_record(out.fit))
        if out.result is not None:
            self.store.put("pairs", job.verify[0], name + " verification", result_record(out.result))
        return out

    def failed_pair(self, job: PairJob, exc: Exception) -> PairOutcome:
        """A pair whose task found its features missing: reported, never a crash."""
        logger.error("pair (%d, %d): %s", job.i1, job.i2, exc)
        reason = f"features missing from the store: {exc}"
        result = None if job.verify is None else TwoViewResult(
            job.i1, job.i2, None, None, np.zeros((0, 2), np.int64), TwoViewReport(0, 0, 0, 0, 0, reason))
        return PairOutcome(job, None, 0, 0, None if job.fit is None else (None, 0), result, 0.0, 0.0)

    # -------------------------------------------------------------- images

    def image_done(self, ex: Extracted) -> None:
        self.images[ex.index] = ex.image
        self.counts["images_extracted"] += 1
        self.task_s["extraction"] += ex.seconds
        self.worker_peak_mb = max(self.worker_peak_mb, ex.peak_rss_mb)
        if ex.records is not None:
            view = self.dataset.views[ex.index]
            self.store.put("descriptors", self.keys[ex.index], view.name, ex.records[1])
            self.store.put("images", self.keys[ex.index], view.name, ex.records[0])

    def stored_images(self) -> list[int]:
        """Fill in the images the store holds (none when the pipeline started it over for a
        fresh run); the indices still to extract."""
        held = set(self.store.image_keys())
        for i, key in enumerate(self.keys):
            stored = self.store.image(key) if key in held else None
            if stored is not None:
                self.images[i] = ImageFeatures(stored.features, stored.intrinsics, stored.num_detected,
                                               stored.num_clusters, None)
                self.counts["images_from_store"] += 1
        return [i for i, e in enumerate(self.images) if e is None]
