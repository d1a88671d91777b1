"""The SIFT front end (stages 1-5) pipelined over the worker pool and the feature store.

The pairs are chosen before any image is decoded (from the pose priors, or exhaustive /
sequential by index), so a pair is matched and verified as soon as both its images' features are
in the store: extraction and pair work share the cores instead of following each other. Every
product is written to the store as it arrives and read from it on a re-run with the same
settings (`reconstruct.feature_store`); the main process keeps only keypoints, colours and
verified inliers, and at most `StoreConfig.memory_budget_mb` of extraction runs at once.

With an estimated focal length (self-calibration), the pipelined pass matches and fits each pair's
F until the pairs among the first images give the shared focal (`reconstruct.early_focal`, whose
pairs go first); from then on each pair is verified as soon as its features exist, and the pairs
only fitted before go back to be verified (all of them after the last extraction when there is no
early estimate: the focal then comes from every pair). If an image cannot be decoded, the pairs are
chosen again among the decoded images and any pair whose position (hence seed) changed is redone,
so the results do not depend on the order the tasks finish in.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from reconstruct.feature_store import FeatureStore, image_key, pair_key
from reconstruct.early_focal import EarlyFocal
from reconstruct.extraction_budget import extractions_at_once
from reconstruct.focal import SelfCalibration, shared_focal, with_focal
from reconstruct.inputs import Dataset
from reconstruct.pairs import PairSelection, select_pairs
from reconstruct.store_tasks import (Extracted, Fit, MissingEntry, PairJob, PairOutcome, extract_image, fit_from_record,
                                     fit_record, peak_rss_mb, result_from_record, result_record, run_pair,
                                     stored_matches)
from reconstruct.tasks import ImageFeatures
from reconstruct.types import PairMatches, TwoViewReport, TwoViewResult
from reconstruct.workers import WorkerPool
from rig.core.camera import Intrinsics
from rig.core.geometry import invert_transform

logger = logging.getLogger(__name__)



@dataclass(frozen=True, slots=True)
class SiftFrontEnd:
    """Stages 1-5: `images` one per view (features without descriptors), `loaded` the decoded
    views' indices, intrinsics (after self-calibration) and priors over them, the pair
    selection, one verification result per pair, the pairs' matches when `keep_matches` asked for
    them (else None), and the report's "front_end" section."""

    images: tuple[ImageFeatures, ...]
    loaded: tuple[int, ...]
    intrinsics: tuple[Intrinsics, ...]
    priors: tuple[np.ndarray, ...] | None
    selection: PairSelection
    self_calibration: SelfCalibration | None
    results: tuple[TwoViewResult, ...]
    matches: tuple[PairMatches, ...] | None
    summary: dict


def pair_selection(num_images: int, priors: Sequence[np.ndarray] | None, dataset: Dataset, config) -> PairSelection:
    """The pairs of `num_images` images with these priors under the pipeline's pairing settings."""
    pairing = config.pairing
    if pairing.mode == "auto" and priors is None and config.front_end == "klt":
        pairing = replace(pairing, mode="sequential")  # KLT follows small motions: a sequence's neighbours
    return select_pairs(num_images, priors, pairing, positions_only=not dataset.prior_rotation_known)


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


class _Run:
    """One front end's state: the images and pair outcomes so far, and the tasks in flight."""

    def __init__(self, dataset: Dataset, config, pool: WorkerPool, store: FeatureStore, timer):
        self.dataset, self.config, self.pool, self.store, self.timer = dataset, config, pool, store, timer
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

    # -------------------------------------------------------------- the loop

    def pump(self, todo: Sequence[int], pairs: Sequence[tuple[int, int]], make_job: Callable[[int, int, int], PairJob],
             on_image: Callable[[int], None] | None, on_pair: Callable[[int], None] | None) -> dict[int, PairOutcome]:
        """Extract `todo` and run pair k of `pairs` (views a < b) once both are decoded; pair
        tasks go first (those the early self-calibration waits for ahead of the others), extractions
        while the budget allows; once the early focal is found, the pairs only fitted so far are run
        again to be verified. Returns outcome per pair index."""
        waiting: dict[int, list[int]] = {}
        for k, (a, b) in enumerate(pairs):
            for i in (a, b):
                waiting.setdefault(i, []).append(k)
        outcomes: dict[int, PairOutcome] = {}
        ready: deque[int] = deque()
        queued: set[int] = set()

        def release(i: int) -> None:
            for k in waiting.pop(i, ()):
                a, b = pairs[k]
                if self.images[a] is None or self.images[b] is None or k in queued:
                    continue
                if self.images[a].features is None or self.images[b].features is None:
                    continue  # a pair of an undecodable image: dropped when the pairs are chosen again
                queued.add(k)
                if self.early is not None and k in self.early.waiting:
                    ready.appendleft(k)
                else:
                    ready.append(k)

        def focal_found() -> None:  # the early focal: the pairs only fitted so far go back to be verified
            ready.extend(j for j, out in outcomes.items() if out.job.verify is None)

        def landed(k: int) -> None:
            """Pair k's outcome is in: its F goes to the early self-calibration; with the early
            focal found before, a pair that was only fitted goes back to be verified."""
            out = outcomes[k]
            if self.early is not None and out.fit is not None and self.early.fitted(k, out.fit, out.job.intrinsics):
                focal_found()
            elif self.early is not None and self.early.calibration is not None and out.job.verify is None:
                ready.append(k)

        def undecodable(i: int) -> None:
            if self.early is not None and self.images[i].features is None and self.early.image_failed(i):
                focal_found()

        def next_job() -> tuple[int, PairJob] | None:
            """The next ready pair's job, built (its store keys hashed) only now, so that the
            workers start on the first one while the others wait; the ready pairs whose
            products are stored are taken from the store on the way."""
            while ready:
                k = ready.popleft()
                gone = [i for i in pairs[k] if self.images[i] is None]
                if gone:  # an image of it is being extracted again (`extract_again`): the pair waits for it
                    queued.discard(k)
                    for i in gone:
                        waiting.setdefault(i, []).append(k)
                    continue
                job = make_job(k, *pairs[k])
                stored = self.from_store(job)
                if stored is None:
                    return k, job
                outcomes[k] = stored
                landed(k)
                if on_pair is not None:
                    on_pair(len(outcomes))
            return None

        for i in {i for ab in pairs for i in ab}:
            if self.images[i] is not None:
                release(i)
        images = deque(todo)
        at_once = extractions_at_once([self.dataset.views[i] for i in todo], self.config.images.max_image_px,
                                      self.config.store.memory_budget_mb, self.pool.workers) if todo else 1
        in_flight: dict = {}
        done_images = 0
        workers = max(1, self.pool.workers)
        while images or ready or in_flight:
            extracting = sum(1 for kind, _ in in_flight.values() if kind == "image")
            while len(in_flight) < workers + 1 and (ready or (images and extracting < at_once)):
                if ready:
                    if (item := next_job()) is not None:
                        in_flight[self.pool.run(run_pair, self.store, item[1])] = ("pair", item)
                else:
                    i = images.popleft()
                    in_flight[self.pool.run(extract_image, i, self.dataset.views[i], self.config.images.max_image_px,
                                            self.config.images.sift, self.texture)] = ("image", i)
                    extracting += 1
            for future in self.pool.completed(list(in_flight)):
                kind, item = in_flight.pop(future)
                if kind == "image":
                    self.image_done(future.result())
                    done_images += 1
                    if on_image is not None:
                        on_image(done_images)
                    undecodable(item)
                    release(item)
                    continue
                k, job = item
                try:
                    outcomes[k] = self.keep(future.result())
                except MissingEntry as exc:
                    if self.extract_again(k, pairs[k], exc, images, waiting):
                        queued.discard(k)  # runs again once its images are back
                        continue
                    outcomes[k] = self.failed_pair(job, exc)
                landed(k)
                if on_pair is not None:
                    on_pair(len(outcomes))
        return outcomes

    def extract_again(self, k: int, pair: tuple[int, int], exc: MissingEntry, images: deque, waiting: dict) -> bool:
        """Pair k found a stored image damaged: extract its images again (once per run) and run
        the pair when they are back; False when that was done already."""
        fresh = [exc.image] if exc.image in pair and exc.image not in self.reextracted else []
        if not fresh and all(self.images[i] is not None for i in pair):
            return False
        if fresh:
            logger.warning("%s: extracting %s again", exc, ", ".join(self.dataset.views[i].name for i in fresh))
        for i in fresh:
            self.reextracted.add(i)
            self.images[i] = None
            images.append(i)
        for i in pair:
            if self.images[i] is None:
                waiting.setdefault(i, []).append(k)
        return True


def run_sift_front_end(dataset: Dataset, config, timer, pool: WorkerPool, store: FeatureStore,
                       keep_matches: bool) -> SiftFrontEnd:
    """Stages 1-5 pipelined (module docstring); `keep_matches`: also return every pair's matches
    (read back from the store, for the incremental back end's re-verification). The summary
    counts images extracted / read from the store, pair tasks run (with self-calibration a pair
    may run its F fit, then its verification), pairs whose verification was read from the store,
    tasks that read stored matches, damaged entries; the tasks' own seconds and the peak RSS of
    this process and of the largest worker (MB)."""
    run = _Run(dataset, config, pool, store, timer)
    views = dataset.views
    priors_all = [v.prior_world_T_cam for v in views] if dataset.has_priors else None
    planned = pair_selection(len(views), priors_all, dataset, config).pairs
    todo = run.stored_images()

    if run.selfcal:
        run.early = EarlyFocal(views, planned, run.poses, config.self_calibration)

    def first_job(k: int, a: int, b: int) -> PairJob:
        if not run.selfcal:
            return run.job(k, a, b, lambda i: run.images[i].intrinsics)
        if run.early.calibration is not None:
            return run.job(k, a, b, lambda i: run.early.intrinsics(run.images[i].intrinsics))
        return run.job(k, a, b, None)

    outcomes = _pipelined(run, todo, planned, first_job, timer)
    if run.early is not None:
        run.early.close()
        timer.laps_s["self_calibration"] = run.early.seconds
    loaded = tuple(i for i, e in enumerate(run.images) if e.features is not None)
    priors = tuple(views[i].prior_world_T_cam for i in loaded) if dataset.has_priors else None
    selection = pair_selection(len(loaded), priors, dataset, config)
    final = [(loaded[a], loaded[b]) for a, b in selection.pairs]
    redo = [k for k, ab in enumerate(final) if k >= len(planned) or planned[k] != ab]
    if redo:  # an image failed: the pairs whose position moved are redone with their new seeds
        with timer.lap("matching", len(redo)):
            logger.info("%d pairs chosen again among the %d decoded images", len(redo), len(loaded))
            redone = run.pump([], [final[k] for k in redo], lambda j, a, b: first_job(redo[j], a, b), None, None)
            outcomes.update({redo[j]: out for j, out in redone.items()})
    intr = [run.images[i].intrinsics for i in loaded]
    calibration = None
    if run.selfcal and final:
        if run.early.calibration is not None:
            calibration = run.early.calibration
            intr = with_focal(intr, calibration.focal_px, run.early.reference)
        else:
            with timer.lap("self_calibration", len(final)):
                intr, calibration = shared_focal(intr, selection.pairs, [outcomes[k].fit for k in range(len(final))],
                                                 priors if run.poses is not None else None, config.self_calibration)
        outcomes = _verified(run, final, outcomes, dict(zip(loaded, intr)), timer)
    index = {full: k for k, full in enumerate(loaded)}
    results = tuple(replace(outcomes[k].result, i1=index[a], i2=index[b]) for k, (a, b) in enumerate(final))
    matches = None
    if keep_matches:
        matches = tuple(_matches(run, outcomes[k].job, index) for k in range(len(final)))
    run.counts["pairs_from_store"] = sum(out.job.verify is not None and out.job.verify[0] in run.stored_verifications
                                         for out in (outcomes[k] for k in range(len(final))))
    run.counts["store_entries_damaged"] = store.corrupt_entries
    summary = {"store": store.path.name, **run.counts, "extraction_task_s": round(run.task_s["extraction"], 3),
               "pair_task_s": round(run.task_s["pairs"], 3), "memory_budget_mb": config.store.memory_budget_mb,
               "peak_rss_mb": {"main": round(peak_rss_mb(), 1), "worker": round(run.worker_peak_mb, 1)}}
    logger.info("front end: %d images from the store, %d extracted; %d pairs from the store, %d computed (%s)",
                run.counts["images_from_store"], run.counts["images_extracted"], run.counts["pairs_from_store"],
                run.counts["pairs_computed"], store.path)
    return SiftFrontEnd(tuple(run.images), loaded, tuple(intr), priors, selection, calibration, results, matches,
                        summary)


def _verified(run: _Run, final: Sequence[tuple[int, int]], outcomes: dict[int, PairOutcome],
              intrinsics: dict[int, Intrinsics], timer) -> dict[int, PairOutcome]:
    """Every final pair verified with the self-calibrated `intrinsics` (view -> its own): the
    pipelined pass's verifications with the same settings are kept, the rest run now."""
    def job(k: int, a: int, b: int) -> PairJob:
        return run.job(k, a, b, intrinsics.__getitem__)

    kept = {}
    for k, ab in enumerate(final):
        out = outcomes.get(k)
        if out is not None and out.result is not None and out.job.verify[0] == job(k, *ab).verify[0]:
            kept[k] = out
    left = [k for k in range(len(final)) if k not in kept]
    with timer.lap("verification", len(left)):
        done = run.pump([], [final[k] for k in left], lambda j, a, b: job(left[j], a, b), None,
                        timer.items("verification", len(left)))
    return kept | {left[j]: out for j, out in done.items()}


def _pipelined(run: _Run, todo: Sequence[int], pairs: Sequence[tuple[int, int]], make_job, timer) -> dict:
    """The pipelined pass, timed as two laps: "features" until the last image is extracted,
    "matching" for the pair work after it (progress: images, then the pairs left)."""
    t0 = last = time.perf_counter()
    progress = timer.progress
    state = {"images_done": not todo}
    if progress is not None:
        progress("features", 0, len(todo))

    def on_image(done: int) -> None:
        nonlocal last
        last = time.perf_counter()
        if progress is not None:
            progress("features", done, len(todo))
        state["images_done"] = done >= len(todo)
        if state["images_done"]:
            logger.info("features: the last of %d images is extracted", done)

    def on_pair(done: int) -> None:
        if progress is not None and state["images_done"]:
            progress("matching", done, len(pairs))

    outcomes = run.pump(todo, pairs, make_job, on_image, on_pair)
    end = time.perf_counter()
    timer.laps_s["features"] = timer.laps_s.get("features", 0.0) + last - t0
    timer.laps_s["matching"] = timer.laps_s.get("matching", 0.0) + end - last
    if progress is not None and todo:
        progress("matching", len(pairs), len(pairs))
    return outcomes


def _matches(run: _Run, job: PairJob, index: dict[int, int]) -> PairMatches:
    """One pair's matches from the store (recomputed in this process when the entry is gone)."""
    found = stored_matches(run.store, job)
    if found is None:
        try:
            run.keep(run_pair(run.store, replace(job, fit=None, verify=None)))
        except MissingEntry as exc:
            logger.error("pair (%d, %d): %s: its putative matches are left out", job.i1, job.i2, exc)
        found = stored_matches(run.store, job)
    if found is None:
        return PairMatches(index[job.i1], index[job.i2], np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64))
    return replace(found, i1=index[job.i1], i2=index[job.i2])
