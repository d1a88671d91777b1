"""report.json: what every stage of a reconstruction did, as plain JSON data, so that a failed or
partial run can be understood without rerunning it.

The pipeline builds the sections with the pure builders below (stage products in, dicts out)
and `write_report` writes them atomically. Times come from `LapTimer`.

Sections: "input" (source, intrinsics, settings), "images" (loaded / failed with reasons,
features per image, DBSCAN kept and rejected), "self_calibration" (when the focal was
estimated), "pairs" (selection, hypothesis / validation matches, verified and failed pairs with
reasons, inlier ratios), "tracks", "reconstruction" (back-end mode, triangulations, every bundle
round's errors, estimated intrinsics and hand-eye offset), "registration" (registered and
unregistered images with reasons), "landmarks" (count, track length, reprojection error),
"intrinsics_estimated" (when estimated or calibrated), "stage_errors", "laps_s".
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from rig.core.atomic import atomic_write_text
from rig.core.configio import to_plain
from reconstruct.backend import BackEndResult
from reconstruct.bundle import BundleReport
from reconstruct.progress import ProgressCallback, item_counter, iteration_reporter
from reconstruct.tracks import TrackReport
from reconstruct.triangulate import TriangulationReport
from reconstruct.types import Landmarks, Track, TwoViewResult

logger = logging.getLogger(__name__)

REPORT_VERSION = 1


class LapTimer:
    """Wall-clock seconds per named stage: `with timer.lap("features", total=n): ...`; with a
    `progress` callback (`reconstruct.progress`), each lap also reports its start and end."""

    def __init__(self, progress: ProgressCallback | None = None) -> None:
        self.laps_s: dict[str, float] = {}
        self.progress = progress

    @contextmanager
    def lap(self, name: str, total: int | None = None):
        t0 = time.perf_counter()
        if self.progress is not None:
            self.progress(name, 0, total)
        try:
            yield
        finally:
            self.laps_s[name] = self.laps_s.get(name, 0.0) + time.perf_counter() - t0
        if self.progress is not None:
            self.progress(name, 1 if total is None else total, 1 if total is None else total)

    def items(self, name: str, total: int):
        """The `done -> None` callback of lap `name`'s `total` items (None without a progress callback)."""
        return item_counter(self.progress, name, total)

    def iterations(self, name: str, label: str = ""):
        """The bundle adjustment's iteration callback inside lap `name` (None without a progress callback)."""
        return iteration_reporter(self.progress, name, label)


def _ratio(num: int, den: int) -> float | None:
    return None if den == 0 else num / den


def images_section(names: Sequence[str], num_detected: Sequence[int | None], num_kept: Sequence[int | None],
                   num_clusters: Sequence[int | None], failures: dict[int, str],
                   skipped: Sequence[tuple[str, str]] = ()) -> dict:
    """Per image: features detected, kept / rejected by DBSCAN; failed images with reasons."""
    per_image = []
    for i, name in enumerate(names):
        if i in failures:
            per_image.append({"name": name, "loaded": False, "reason": failures[i]})
            continue
        det, kept = int(num_detected[i]), int(num_kept[i])
        per_image.append({"name": name, "loaded": True, "features_detected": det, "features_kept": kept,
                          "dbscan_rejected": det - kept, "dbscan_clusters": num_clusters[i]})
    loaded = [p for p in per_image if p["loaded"]]
    return {
        "num_images": len(names) + len(skipped), "num_loaded": len(loaded),
        "num_failed": len(names) - len(loaded) + len(skipped),
        "failed": [{"name": p["name"], "reason": p["reason"]} for p in per_image if not p["loaded"]]
        + [{"name": n, "reason": r} for n, r in skipped],
        "features_detected_total": sum(p["features_detected"] for p in loaded),
        "features_kept_total": sum(p["features_kept"] for p in loaded),
        "per_image": per_image,
    }


def pairs_section(names: Sequence[str], selection: str, results: Sequence[TwoViewResult]) -> dict:
    """Matches per pair (hypothesis / validation, as the verification counted them), verified and
    failed pairs with reasons."""
    per_pair = []
    for res in results:
        r = res.report
        entry = {"pair": [names[res.i1], names[res.i2]], "images": [res.i1, res.i2],
                 "hypothesis": r.num_hypothesis, "validation": r.num_validation,
                 "inliers_hypothesis": r.num_inliers_hypothesis, "inliers_validation": r.num_inliers_validation,
                 "inlier_ratio_hypothesis": _ratio(r.num_inliers_hypothesis, r.num_hypothesis),
                 "inlier_ratio_validation": _ratio(r.num_inliers_validation, r.num_validation),
                 "iterations": r.iterations, "verified": res.valid(), "reason": r.reason}
        per_pair.append(entry)
    ok = [p for p in per_pair if p["verified"]]
    hyp = sum(p["hypothesis"] for p in ok)
    inl = sum(p["inliers_hypothesis"] for p in ok)
    return {
        "selection": selection, "num_pairs": len(per_pair), "num_verified": len(ok),
        "num_failed": len(per_pair) - len(ok),
        "matches_hypothesis_total": sum(p["hypothesis"] for p in per_pair),
        "matches_validation_total": sum(p["validation"] for p in per_pair),
        "inliers_total": sum(p["inliers_hypothesis"] + p["inliers_validation"] for p in ok),
        "inlier_ratio_hypothesis_verified": _ratio(inl, hyp),
        "failed": [{"pair": p["pair"], "reason": p["reason"]} for p in per_pair if not p["verified"]],
        "per_pair": per_pair,
    }


def registration_section(names: Sequence[str], registered: Sequence[bool], reasons: dict[int, str]) -> dict:
    """Registered images and unregistered ones with their reasons."""
    return {
        "num_registered": int(sum(registered)),
        "registered": [n for n, r in zip(names, registered) if r],
        "unregistered": [{"name": names[i], "reason": reasons.get(i, "not registered")}
                         for i, r in enumerate(registered) if not r],
    }


def tracks_section(report: TrackReport, tracks: Sequence[Track]) -> dict:
    """Tracks built, matches used, inconsistent and too-short tracks dropped, mean length."""
    return {"num_tracks": report.num_tracks, "num_matches": report.num_matches,
            "inconsistent_dropped": report.num_inconsistent, "too_short": report.num_too_short,
            "mean_length": float(np.mean([len(t.observations) for t in tracks])) if tracks else None}


def bundle_summary(r: BundleReport) -> dict:
    """One bundle adjustment: size, errors before / after, iterations and seconds per iteration,
    filter, calibration, mount, its lap times."""
    return {"cameras": r.num_cameras, "points": r.num_points, "observations": r.num_observations,
            "priors": r.num_priors, "gauge": r.gauge, "rmse_before_px": r.initial_rmse_px,
            "rmse_after_px": r.final_rmse_px, "rmse_after_all_px": r.final_rmse_all_px,
            "iterations": r.iterations, "robust_sigma_px": r.robust_sigma_px, "inlier_gate_px": r.inlier_gate_px,
            "observations_removed": r.observations_removed, "points_removed": r.points_removed,
            "focal_px": r.focal_px, "k1": r.k1, "hand_eye_translation_mm": r.hand_eye_translation_mm,
            "hand_eye_rotation_deg": r.hand_eye_rotation_deg,
            "optimize_s": r.lap_times_s.get("optimize"), "seconds_per_iteration": r.seconds_per_iteration,
            "points_refined_fixed_cameras": r.points_refined_fixed_cameras, "lap_times_s": dict(r.lap_times_s)}


def triangulation_summary(r: TriangulationReport) -> dict:
    """One triangulation: tracks in, landmarks out, removals per reason."""
    return {"tracks": r.num_tracks, "landmarks": r.num_landmarks,
            "removed": {"too_few_measurements": r.too_few_measurements, "cheirality": r.cheirality,
                        "reprojection": r.reprojection, "small_angle": r.small_angle},
            "observations_removed": r.observations_removed}


def reconstruction_section(backend: BackEndResult, names: Sequence[str]) -> dict:
    """The back end: its mode, triangulations, bundle rounds (named by the schedule when it has
    one) and, with priors, the hand-eye mount; `names` of the loaded images."""
    section: dict = {"mode": backend.mode}
    rounds = [bundle_summary(r) for r in backend.bundle_rounds]
    for entry, name in zip(rounds, backend.round_names):
        entry["round"] = name
    if backend.mode == "incremental":
        pair = backend.initial_pair
        section.update({"initial_pair": None if pair is None else [names[pair[0]], names[pair[1]]],
                        "frame": "camera of the initial pair's first image, unit baseline (scale arbitrary)",
                        "reverified_tracks": backend.reverified_tracks})
    if backend.triangulation_initial is not None:
        section["triangulation_initial"] = triangulation_summary(backend.triangulation_initial)
    if backend.triangulation is not None:
        section["triangulation"] = triangulation_summary(backend.triangulation)
    if backend.tag_T_cam is not None:
        section["hand_eye_tag_T_cam"] = backend.tag_T_cam
    if backend.mode != "none":
        section["bundle_rounds"] = rounds
    return section


def landmarks_section(landmarks: Landmarks, errors_px: np.ndarray) -> dict:
    """Landmark count, mean track length and mean reprojection error (px)."""
    return {"num_points": int(landmarks.points_world.shape[0]),
            "mean_track_length": float(np.mean([len(t.observations) for t in landmarks.tracks]))
            if landmarks.tracks else None,
            "mean_reprojection_error_px": float(np.nanmean(errors_px)) if errors_px.size else None}


def write_report(path: str | Path, sections: dict) -> Path:
    """Write {"version": 1, **sections} as JSON (atomically)."""
    path = Path(path)
    data = {"version": REPORT_VERSION, **to_plain(sections, finite=True)}
    atomic_write_text(path, json.dumps(data, indent=1, allow_nan=False))
    logger.info("report written to %s", path)
    return path
