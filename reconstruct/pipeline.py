"""The reconstruction pipeline: a Dataset in, a sparse model, report.json and exports out.

Stages (each timed in the report):
1. images: decode (downscaled to `ImagesConfig.max_image_px`), SIFT, DBSCAN repeated-texture
   filter, per image in the worker pool; a file that cannot be decoded is reported and skipped;
2. pairs (`reconstruct.pairs`): from the pose priors, else exhaustive (or sequential);
3. matching: two-nearest-neighbour ratio test split into hypothesis / validation sets per pair;
4. self-calibration (estimated intrinsics only, `reconstruct.focal`): one shared focal length
   from the pairs' fundamental matrices;
5. verification: two-set RANSAC per pair; failed pairs are reported with their reason;
6. tracks (union-find);
7. back end: with priors (`reconstruct.prior_backend`), triangulation at the tag poses and the
   schedule of bundle adjustments with pose priors (coarse on a subset, gated, polish); without
   (`reconstruct.backend`), incremental reconstruction, then a calibrating adjustment when the
   intrinsics were estimated;
8. outputs: PLY, COLMAP text model, cameras.json, camera plot, report.json.

Expected failures are report data: whatever could be reconstructed is kept and written.

Stages 1-5 of the SIFT route run pipelined (`reconstruct.sift_front_end`) on one pool of
`workers` processes (`reconstruct.workers`, running the tasks of `reconstruct.store_tasks`): the
pairs are known before the images are decoded, so each pair is matched and verified as soon as
its two images' features are in the feature store (`reconstruct.feature_store`, features.db in
the output folder), which a re-run with the same front-end settings reads instead of
recomputing. The main process holds keypoints, colours and verified inliers, never descriptors.
While the back end runs, one more process imports matplotlib and then draws the camera plot
beside the other exports. Workers are started with the "forkserver" method: a script that calls
`reconstruct` with workers > 1 needs the usual `if __name__ == "__main__":` guard.
"""

from __future__ import annotations

import logging
import tempfile
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from reconstruct.allocator import keep_large_blocks_in_heap
from reconstruct.backend import BackEndResult, MountOffset, assemble_model, failed_back_end, reconstruct_incremental
from reconstruct.bundle import BundleConfig
from reconstruct.config import ImagesConfig, PipelineConfig
from reconstruct.errors import ReconstructError
from reconstruct.image_size import DEFAULT_MAX_IMAGE_PX
from reconstruct.feature_store import STORE_FILE, FeatureStore, StoreConfig
from reconstruct.export import SparseModel, export_model, plot_camera_sets, prepare_plotting
from reconstruct.georeference import georeference
from reconstruct.klt_front_end import extract_corners, fit_klt_pair, verify_klt_pairs
from reconstruct.focal import SelfCalibration, shared_focal
from reconstruct.inputs import Dataset, load_dataset
from reconstruct.orientation import ModelFrame, orient_model
from reconstruct.pairs import PairingConfig, PairSelection
from reconstruct.sift_front_end import pair_selection, run_sift_front_end
from reconstruct.store_tasks import peak_rss_mb
from reconstruct.prior_backend import PriorBackEndConfig, reconstruct_with_priors
from reconstruct.progress import ProgressCallback
from reconstruct.report import (LapTimer, images_section, landmarks_section, pairs_section, reconstruction_section,
                                registration_section, tracks_section, write_report)
from reconstruct.tasks import ImageFeatures, init_worker
from reconstruct.tracks import TrackReport, build_tracks_with_report
from reconstruct.types import Features, PairMatches, Track, TwoViewResult
from reconstruct.workers import WorkerPool
from rig.core.camera import Intrinsics
from rig.core.errors import GeometryError

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ReconstructionResult:
    """model: the sparse model over ALL dataset views (failed / unregistered ones have None
    poses). report: the report.json content. files: written outputs by kind (empty when
    `out_dir` is None). intrinsics_estimated: the focal was guessed or self-calibrated.
    mount_offset: the estimated hand-eye camera mount, when one was estimated."""

    model: SparseModel
    report: dict
    files: dict[str, str] = field(default_factory=dict)
    intrinsics_estimated: bool = False
    mount_offset: MountOffset | None = None

    @property
    def num_registered(self) -> int:
        return len(self.model.registered)


@dataclass(frozen=True, slots=True)
class FrontEnd:
    """Stages 1-6's products. images: one per dataset view; loaded: the dataset indices of the
    decoded images, over which every other sequence runs (intrinsics after self-calibration;
    priors (4, 4) world_T_cam or None for a dataset without them). features hold no descriptors
    on the SIFT route (they stay in the feature store), and matches are None there unless the
    incremental back end needs them. summary: the report's "front_end" section (SIFT route).
    `reconstruct` empties tracks (and results, on the prior route) once their report sections
    are made, so that the back end can free them."""

    images: tuple[ImageFeatures, ...]
    texture_filter: bool
    loaded: tuple[int, ...]
    features: tuple[Features, ...]
    intrinsics: tuple[Intrinsics, ...]
    priors: tuple[np.ndarray, ...] | None
    selection: PairSelection
    self_calibration: SelfCalibration | None
    matches: tuple[PairMatches, ...] | None
    results: tuple[TwoViewResult, ...]
    tracks: tuple[Track, ...]
    track_report: TrackReport
    summary: dict | None = None

    @property
    def failures(self) -> dict[int, str]:
        """Dataset index -> why the image could not be loaded."""
        return {i: e.reason for i, e in enumerate(self.images) if e.features is None}


def reconstruct(dataset: Dataset, config: PipelineConfig = PipelineConfig(),
                out_dir: str | Path | None = None, progress: ProgressCallback | None = None) -> ReconstructionResult:
    """Run the whole pipeline on `dataset`; write outputs to `out_dir` when given; report each
    stage to `progress(stage, done, total)` (`reconstruct.progress`) when given. The feature
    store is `out_dir`/features.db when outputs are written (reused by the next run with the same
    front-end settings, `config.store`), else a temporary file."""
    timer = LapTimer(progress)
    writing = out_dir is not None and config.write_outputs
    with tempfile.TemporaryDirectory(prefix="rig-store-") as scratch, WorkerPool(config.workers, init_worker) as pool:
        front = _front_end(dataset, config, timer, pool, Path(out_dir if writing else scratch) / STORE_FILE)
    sections = _front_sections(dataset, front)
    tracks = list(front.tracks)  # handed to the back end, which frees them once they are re-triangulated
    front = replace(front, tracks=(), results=() if _prior_route(dataset, front) else front.results)
    plotting = out_dir is not None and config.write_outputs and config.plot
    with WorkerPool(1 if config.workers > 1 else 0) as plot_pool:
        if plotting:  # matplotlib's import runs beside the back end
            plot_pool.submit(prepare_plotting)
        back, stage_errors = _back_end(dataset, config, front, tracks, timer)
        back, frame = orient_model(back, front.priors is not None and (back.georeference or {}).get("applied", True))
        plot = _submit_plot(plot_pool, back, Path(out_dir) / "cameras.png") if plotting else None
        return _outputs(dataset, config, front, sections, back, stage_errors, timer, out_dir, plot, frame)


def _front_end(dataset: Dataset, config: PipelineConfig, timer: LapTimer, pool: WorkerPool,
               store_path: Path) -> FrontEnd:
    """Stages 1-6: features, pairs, matching, self-calibration, verification, tracks (the SIFT
    route pipelined over the feature store at `store_path`, `reconstruct.sift_front_end`)."""
    if config.front_end == "klt":
        return _klt_front_end(dataset, config, timer, pool)
    if not config.store.reuse and store_path.exists():
        logger.info("feature store %s: not reused (fresh run), starting it over", store_path)
        for stale in store_path.parent.glob(store_path.name + "*"):
            stale.unlink()
    incremental = not (dataset.has_priors and dataset.prior_rotation_known)
    with FeatureStore(store_path) as store:
        front = run_sift_front_end(dataset, config, timer, pool, store, keep_matches=incremental)
    images = front.images
    texture = config.images.texture_filter is not None and (
        dataset.has_priors or config.images.texture_filter_without_priors)
    feats = [images[i].features for i in front.loaded]
    return _with_tracks(images, texture, front.loaded, feats, front.intrinsics, front.priors, front.selection,
                        front.self_calibration, front.matches, front.results, timer, front.summary)


def _klt_front_end(dataset: Dataset, config: PipelineConfig, timer: LapTimer, pool: WorkerPool) -> FrontEnd:
    """Stages 1-6 by the second paper's route (`reconstruct.klt_front_end`): corners, pairs,
    KLT tracks and MSAC on F, self-calibration from those F, E and cheirality, tracks."""
    klt = config.klt
    with tempfile.TemporaryDirectory(prefix="rig-klt-") as scratch:
        with timer.lap("features", len(dataset.views)):
            images = pool.map(extract_corners, [(v, i, config.images.max_image_px, klt, scratch)
                                                for i, v in enumerate(dataset.views)],
                              timer.items("features", len(dataset.views)))
        loaded, feats, intr, priors, poses, selection = _loaded(dataset, images, config)
        with timer.lap("matching", len(selection.pairs)):
            fits = pool.map(fit_klt_pair, [(scratch, loaded[a], loaded[b], feats[a].points_px, feats[b].points_px,
                                            intr[a], intr[b], klt, klt.msac.seed + k)
                                           for k, (a, b) in enumerate(selection.pairs)],
                            timer.items("matching", len(selection.pairs)))
    fits = [replace(f, matches=replace(f.matches, i1=a, i2=b)) for f, (a, b) in zip(fits, selection.pairs)]
    calibration = None
    if dataset.intrinsics_estimated and config.self_calibration.enabled and fits:
        with timer.lap("self_calibration"):
            intr, calibration = shared_focal(intr, selection.pairs, [(f.F, int(f.inliers.sum())) for f in fits], poses,
                                             config.self_calibration)
    with timer.lap("verification"):
        results = verify_klt_pairs(fits, feats, intr, klt)
    return _with_tracks(images, False, loaded, feats, intr, priors, selection, calibration,
                        [f.matches for f in fits], results, timer)


def _loaded(dataset: Dataset, images: list[ImageFeatures], config: PipelineConfig):
    """The decoded images' indices, features and intrinsics, their priors (None without), the
    priors whose rotations are known (None when positions only) and the pairs to match."""
    loaded = tuple(i for i, e in enumerate(images) if e.features is not None)
    feats = [images[i].features for i in loaded]
    intr = [images[i].intrinsics for i in loaded]
    priors = tuple(dataset.views[i].prior_world_T_cam for i in loaded) if dataset.has_priors else None
    poses = priors if dataset.prior_rotation_known else None
    return loaded, feats, intr, priors, poses, pair_selection(len(loaded), priors, dataset, config)


def _with_tracks(images, texture_filter, loaded, feats, intr, priors, selection, calibration, matches, results,
                 timer: LapTimer, summary: dict | None = None) -> FrontEnd:
    """Stage 6 and the front end's product."""
    with timer.lap("tracks"):
        tracks, track_report = build_tracks_with_report([r for r in results if r.valid()])
    return FrontEnd(tuple(images), texture_filter, loaded, tuple(feats), tuple(intr), priors, selection,
                    calibration, None if matches is None else tuple(matches), tuple(results), tuple(tracks),
                    track_report, summary)


def _front_sections(dataset: Dataset, front: FrontEnd) -> dict:
    """The report's "pairs" and "tracks" sections, made before the back end so that the pair
    results and tracks need not be kept through it."""
    names = [dataset.views[i].name for i in front.loaded]
    return {"pairs": pairs_section(names, front.selection.description, front.results),
            "tracks": tracks_section(front.track_report, front.tracks)}


def _prior_route(dataset: Dataset, front: FrontEnd) -> bool:
    """The back end with pose priors runs (on the tracks; the pair results are not needed)."""
    return front.priors is not None and dataset.prior_rotation_known and len(front.loaded) >= 2


def _back_end(dataset: Dataset, config: PipelineConfig, front: FrontEnd, tracks: list[Track],
              timer: LapTimer) -> tuple[BackEndResult, list[str]]:
    """Stage 7 with the back end the dataset calls for on the front end's `tracks` (a list the
    prior back end empties); a back end's error becomes report data."""
    n = len(front.loaded)
    calibrate = dataset.intrinsics_estimated if config.calibrate is None else config.calibrate
    try:
        if _prior_route(dataset, front):
            bundle = _prior_bundle(dataset, config.bundle, config.priors, calibrate)
            return reconstruct_with_priors(tracks, front.features, front.intrinsics, front.priors, bundle,
                                           config.triangulation, config.priors, timer,
                                           _view_prior_sigmas(dataset, front.loaded, bundle)), []
        if n >= 2 and any(r.valid() for r in front.results):
            names = [dataset.views[i].name for i in front.loaded]
            back = reconstruct_incremental(front.results, front.matches, front.features, front.intrinsics, names,
                                           calibrate, config.incremental, config.bundle, timer)
            return (back if front.priors is None else georeference(back, front.priors, dataset.prior_position_sigma_m)), []
    except (ReconstructError, GeometryError) as exc:
        logger.error("reconstruction back end failed: %s", exc)
        return failed_back_end(n, front.intrinsics, f"back end: {exc}"), [f"back end: {exc}"]
    return failed_back_end(n, front.intrinsics, "fewer than 2 images loaded" if n < 2 else "no verified pair"), []


def _prior_bundle(dataset: Dataset, bundle: BundleConfig, priors: PriorBackEndConfig, calibrate: bool) -> BundleConfig:
    """The adjustment settings for the dataset: calibration, hand-eye (None: as the dataset
    says) and the stack's own prior sigmas where it gives them."""
    hand_eye = priors.hand_eye if priors.hand_eye is not None else dataset.estimate_mount_offset
    return replace(bundle, calibrate=calibrate, hand_eye=hand_eye,
                   prior_position_sigma_m=dataset.prior_position_sigma_m or bundle.prior_position_sigma_m,
                   prior_rotation_sigma_deg=dataset.prior_rotation_sigma_deg or bundle.prior_rotation_sigma_deg)


def _view_prior_sigmas(dataset: Dataset, loaded: tuple[int, ...], bundle: BundleConfig) -> np.ndarray | None:
    """(n, 2) per loaded view (position m, rotation deg) prior sigmas when some view states its
    own (`bundle`'s fill the rest), else None: one setting for every tag."""
    views = [dataset.views[i] for i in loaded]
    if all(v.prior_sigmas is None for v in views):
        return None
    default = (bundle.prior_position_sigma_m, bundle.prior_rotation_sigma_deg)
    logger.info("pose priors: the tags' own sigmas, position %.4g-%.4g m, rotation %.3g-%.3g deg",
                *(f(v.prior_sigmas[k] for v in views if v.prior_sigmas is not None) for k in (0, 1) for f in (min, max)))
    return np.array([v.prior_sigmas if v.prior_sigmas is not None else default for v in views], dtype=np.float64)


def _submit_plot(plot_pool: WorkerPool, back: BackEndResult, path: Path) -> Future:
    """Draw the camera plot in `plot_pool` while the model, the report and the other files are made."""
    registered = [T for k, T in enumerate(back.world_T_cams) if k not in back.unregistered]
    return plot_pool.submit(plot_camera_sets, [T for T in back.initial_world_T_cams if T is not None],
                            back.initial_points_world, registered, back.landmarks.points_world, path)


def _outputs(dataset: Dataset, config: PipelineConfig, front: FrontEnd, sections: dict, back: BackEndResult,
             stage_errors: list[str], timer: LapTimer, out_dir: str | Path | None, plot: Future | None,
             frame: ModelFrame | None = None) -> ReconstructionResult:
    """Stage 8: the model over all views, the report and (with `out_dir`) the files."""
    names = [v.name for v in dataset.views]
    model = assemble_model(names, [e.intrinsics for e in front.images], front.loaded, front.features, back)
    report = _report(dataset, config, front, sections, back, model, stage_errors)
    if frame is not None:
        report["frame"] = frame.as_report()
    writing = out_dir is not None and config.write_outputs
    files: dict[str, str] = {}
    if writing:
        with timer.lap("export"):
            files = export_model(model, out_dir, tuple(v.prior_world_T_cam for v in dataset.views), plot=False)
            if plot is not None:
                files["plot"] = str(plot.result())
    report["laps_s"] = dict(timer.laps_s)
    report["peak_rss_mb"] = round(peak_rss_mb(), 1)  # this process, over the whole run (workers: front_end)
    if writing:
        files["report"] = str(write_report(Path(out_dir) / "report.json", report))
    logger.info("reconstruction: %d of %d images registered, %d points", len(model.registered), len(names),
                model.landmarks.points_world.shape[0])
    return ReconstructionResult(model, report, files, dataset.intrinsics_estimated, back.mount_offset)


def _report(dataset: Dataset, config: PipelineConfig, front: FrontEnd, sections: dict, back: BackEndResult,
            model: SparseModel, stage_errors: list[str]) -> dict:
    """report.json's sections (`reconstruct.report`; "pairs" and "tracks" from `_front_sections`),
    without the lap times."""
    names = [v.name for v in dataset.views]
    loaded_names = [names[i] for i in front.loaded]
    report: dict = {"input": {
        "source": dataset.source, "kind": dataset.kind, "num_views": len(names),
        "intrinsics_source": dataset.intrinsics_source, "intrinsics_estimated": dataset.intrinsics_estimated,
        "priors": dataset.has_priors, "prior_kind": dataset.prior_kind, "front_end": config.front_end, "max_image_px": config.images.max_image_px, "workers": config.workers,
        "sift_contrast_threshold": config.images.sift.contrast_threshold, "texture_filter": front.texture_filter}}
    report["images"] = images_section(
        names, [e.num_detected for e in front.images],
        [None if e.features is None else len(e.features) for e in front.images],
        [e.num_clusters for e in front.images], front.failures, dataset.skipped)
    if front.self_calibration is not None:
        report["self_calibration"] = front.self_calibration.as_report()
    report["pairs"] = sections["pairs"]
    report["tracks"] = sections["tracks"]
    report["reconstruction"] = reconstruction_section(back, loaded_names)
    reasons = front.failures | {front.loaded[k]: r for k, r in back.unregistered.items()}
    report["registration"] = registration_section(names, [T is not None for T in model.world_T_cams], reasons)
    if back.georeference is not None:
        report["georeference"] = back.georeference
    report["landmarks"] = landmarks_section(back.landmarks, model.point_errors_px)
    calibrate = dataset.intrinsics_estimated if config.calibrate is None else config.calibrate
    if calibrate or dataset.intrinsics_estimated:
        report["intrinsics_estimated"] = {names[i]: {"K": model.intrinsics[i].K, "dist": model.intrinsics[i].dist}
                                          for i in front.loaded[:1]}
    if front.summary is not None:
        report["front_end"] = front.summary
    report["stage_errors"] = stage_errors
    return report


def run_reconstruct(input_path: str | Path, out_dir: str | Path, intrinsics_file: str | Path | None = None,
                    no_priors: bool = False, max_image_px: int | None = DEFAULT_MAX_IMAGE_PX, workers: int = 2,
                    hand_eye: bool | None = None, front_end: str = "sift", pairs: str = "auto",
                    gps_priors: bool | None = None, progress: ProgressCallback | None = None,
                    reuse_features: bool = True, memory_budget_mb: float | None = None) -> ReconstructionResult:
    """Load a stack or image folder and reconstruct it into `out_dir` with the default settings
    but these (max_image_px None: full size; `reconstruct.image_size.parse_max_image_px` reads a
    user's value; front_end "sift" | "klt"; pairs a `PairingConfig.mode`; gps_priors: a photo
    folder's EXIF GPS as position priors, None = when every photo has it; reuse_features: read
    `out_dir`'s feature store, else start it over; memory_budget_mb None: `StoreConfig`'s
    default). This process's allocator is tuned as the workers' are (`reconstruct.allocator`)."""
    keep_large_blocks_in_heap()
    dataset = load_dataset(input_path, intrinsics_file, no_priors, gps_priors)
    config = PipelineConfig(workers=workers, front_end=front_end, pairing=replace(PairingConfig(), mode=pairs),
                            images=replace(ImagesConfig(), max_image_px=max_image_px),
                            priors=replace(PriorBackEndConfig(), hand_eye=hand_eye),
                            store=StoreConfig(reuse_features, memory_budget_mb or StoreConfig().memory_budget_mb))
    return reconstruct(dataset, config, out_dir, progress)
