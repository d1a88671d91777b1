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

from reconstruct.early_focal import EarlyFocal
from reconstruct.extraction_budget import extractions_at_once
from reconstruct.feature_store import FeatureStore
from reconstruct.focal import SelfCalibration, shared_focal, with_focal
from reconstruct.front_end_run import FrontEndRun
from reconstruct.inputs import Dataset
from reconstruct.pairs import PairSelection, select_pairs
from reconstruct.store_tasks import (MissingEntry, PairJob, PairOutcome, extract_image, peak_rss_mb, run_pair,
                                     stored_matches)
from reconstruct.tasks import ImageFeatures
from reconstruct.types import PairMatches, TwoViewResult
from reconstruct.workers import WorkerPool
from rig.core.camera import Intrinsics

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


def run_sift_front_end(dataset: Dataset, config, timer, pool: WorkerPool, store: FeatureStore,
                       keep_matches: bool) -> SiftFrontEnd:
    """Stages 1-5 pipelined (module docstring); `keep_matches`: also return every pair's matches
    (read back from the store, for the incremental back end's re-verification). The summary
    counts images extracted / read from the store, pair tasks run (with self-calibration a pair
    may run its F fit, then its verification), pairs whose verification was read from the store,
    tasks that read stored matches, damaged entries; the tasks' own seconds and the peak RSS of
    this process and of the largest worker (MB)."""
    run = FrontEndRun(dataset, config, pool, store)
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
            redone = _pump(run, [], [final[k] for k in redo], lambda j, a, b: first_job(redo[j], a, b), None, None)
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


def _verified(run: FrontEndRun, final: Sequence[tuple[int, int]], outcomes: dict[int, PairOutcome],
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
        done = _pump(run, [], [final[k] for k in left], lambda j, a, b: job(left[j], a, b), None,
                        timer.items("verification", len(left)))
    return kept | {left[j]: out for j, out in done.items()}


def _pipelined(run: FrontEndRun, todo: Sequence[int], pairs: Sequence[tuple[int, int]], make_job, timer) -> dict:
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

    outcomes = _pump(run, todo, pairs, make_job, on_image, on_pair)
    end = time.perf_counter()
    timer.laps_s["features"] = timer.laps_s.get("features", 0.0) + last - t0
    timer.laps_s["matching"] = timer.laps_s.get("matching", 0.0) + end - last
    if progress is not None and todo:
        progress("matching", len(pairs), len(pairs))
    return outcomes


def _matches(run: FrontEndRun, job: PairJob, index: dict[int, int]) -> PairMatches:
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


def _pump(run: FrontEndRun, todo: Sequence[int], pairs: Sequence[tuple[int, int]],
          make_job: Callable[[int, int, int], PairJob], on_image: Callable[[int], None] | None,
          on_pair: Callable[[int], None] | None) -> dict[int, PairOutcome]:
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
            if run.images[a] is None or run.images[b] is None or k in queued:
                continue
            if run.images[a].features is None or run.images[b].features is None:
                continue  # a pair of an undecodable image: dropped when the pairs are chosen again
            queued.add(k)
            if run.early is not None and k in run.early.waiting:
                ready.appendleft(k)
            else:
                ready.append(k)

    def focal_found() -> None:  # the early focal: the pairs only fitted so far go back to be verified
        ready.extend(j for j, out in outcomes.items() if out.job.verify is None)

    def landed(k: int) -> None:
        """Pair k's outcome is in: its F goes to the early self-calibration; with the early
        focal found before, a pair that was only fitted goes back to be verified."""
        out = outcomes[k]
        if run.early is not None and out.fit is not None and run.early.fitted(k, out.fit, out.job.intrinsics):
            focal_found()
        elif run.early is not None and run.early.calibration is not None and out.job.verify is None:
            ready.append(k)

    def undecodable(i: int) -> None:
        if run.early is not None and run.images[i].features is None and run.early.image_failed(i):
            focal_found()

    def next_job() -> tuple[int, PairJob] | None:
        """The next ready pair's job, built (its store keys hashed) only now, so that the
        workers start on the first one while the others wait; the ready pairs whose
        products are stored are taken from the store on the way."""
        while ready:
            k = ready.popleft()
            gone = [i for i in pairs[k] if run.images[i] is None]
            if gone:  # an image of it is being extracted again (`_extract_again`): the pair waits for it
                queued.discard(k)
                for i in gone:
                    waiting.setdefault(i, []).append(k)
                continue
            job = make_job(k, *pairs[k])
            stored = run.from_store(job)
            if stored is None:
                return k, job
            outcomes[k] = stored
            landed(k)
            if on_pair is not None:
                on_pair(len(outcomes))
        return None

    for i in {i for ab in pairs for i in ab}:
        if run.images[i] is not None:
            release(i)
    images = deque(todo)
    at_once = extractions_at_once([run.dataset.views[i] for i in todo], run.config.images.max_image_px,
                                  run.config.store.memory_budget_mb, run.pool.workers) if todo else 1
    in_flight: dict = {}
    done_images = 0
    workers = max(1, run.pool.workers)
    while images or ready or in_flight:
        extracting = sum(1 for kind, _ in in_flight.values() if kind == "image")
        while len(in_flight) < workers + 1 and (ready or (images and extracting < at_once)):
            if ready:
                if (item := next_job()) is not None:
                    in_flight[run.pool.run(run_pair, run.store, item[1])] = ("pair", item)
            else:
                i = images.popleft()
                in_flight[run.pool.run(extract_image, i, run.dataset.views[i], run.config.images.max_image_px,
                                        run.config.images.sift, run.texture)] = ("image", i)
                extracting += 1
        for future in run.pool.completed(list(in_flight)):
            kind, item = in_flight.pop(future)
            if kind == "image":
                run.image_done(future.result())
                done_images += 1
                if on_image is not None:
                    on_image(done_images)
                undecodable(item)
                release(item)
                continue
            k, job = item
            try:
                outcomes[k] = run.keep(future.result())
            except MissingEntry as exc:
                if _extract_again(run, k, pairs[k], exc, images, waiting):
                    queued.discard(k)  # runs again once its images are back
                    continue
                outcomes[k] = run.failed_pair(job, exc)
            landed(k)
            if on_pair is not None:
                on_pair(len(outcomes))
    return outcomes

def _extract_again(run: FrontEndRun, k: int, pair: tuple[int, int], exc: MissingEntry, images: deque,
                   waiting: dict) -> bool:
    """Pair k found a stored image damaged: extract its images again (once per run) and run
    the pair when they are back; False when that was done already."""
    fresh = [exc.image] if exc.image in pair and exc.image not in run.reextracted else []
    if not fresh and all(run.images[i] is not None for i in pair):
        return False
    if fresh:
        logger.warning("%s: extracting %s again", exc, ", ".join(run.dataset.views[i].name for i in fresh))
    for i in fresh:
        run.reextracted.add(i)
        run.images[i] = None
        images.append(i)
    for i in pair:
        if run.images[i] is None:
            waiting.setdefault(i, []).append(k)
    return True
