"""What a back end (stage 7) hands the outputs, the back end for datasets without pose priors
(incremental registration, then a calibrating adjustment when the intrinsics were estimated), and
the model over all dataset views assembled from it.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np

from reconstruct.bundle import BundleConfig, BundleReport, bundle_adjust, landmarks_after_bundle, problem_from_landmarks
from reconstruct.export import SparseModel
from reconstruct.incremental import IncrementalConfig, incremental_reconstruct
from reconstruct.tracks import restrict_inliers
from reconstruct.triangulate import TriangulationReport
from reconstruct.types import Features, Landmarks, PairMatches, Track, TwoViewResult, stack_observations, tracks_from_rows
from rig.core.camera import Intrinsics
from rig.core.geometry import invert_transform

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class MountOffset:
    """The estimated hand-eye camera mount: tag_T_cam (4, 4), its translation (mm) and rotation (deg)."""

    tag_T_cam: np.ndarray
    translation_mm: float
    rotation_deg: float


@dataclass(frozen=True, slots=True)
class BackEndResult:
    """Poses and landmarks over the loaded images (index k of the front end's lists).

    world_T_cams: (4, 4) refined poses or None. initial_world_T_cams: the state before the
    optimisation (tags or the incremental engine's poses); initial_points_world: (Q, 3) its
    landmarks. intrinsics: per image, refined when calibrated. unregistered: image -> reason.
    bundle_rounds / round_names: every adjustment's report and its schedule name.
    triangulation_initial / triangulation: reports of the triangulations (None when not run).
    tag_T_cam: the hand-eye mount estimate. initial_pair / reverified_tracks: incremental only.
    georeference: how the poses were put into the position priors' frame (`reconstruct.georeference`).
    """

    mode: Literal["priors", "incremental", "none"]
    world_T_cams: tuple[np.ndarray | None, ...]
    initial_world_T_cams: tuple[np.ndarray | None, ...]
    initial_points_world: np.ndarray
    landmarks: Landmarks
    intrinsics: tuple[Intrinsics, ...]
    unregistered: Mapping[int, str]
    bundle_rounds: tuple[BundleReport, ...] = ()
    round_names: tuple[str, ...] = ()
    triangulation_initial: TriangulationReport | None = None
    triangulation: TriangulationReport | None = None
    tag_T_cam: np.ndarray | None = None
    initial_pair: tuple[int, int] | None = None
    reverified_tracks: int | None = None
    georeference: dict | None = None

    @property
    def mount_offset(self) -> MountOffset | None:
        """The hand-eye mount of the last round that estimated it (None when none did)."""
        rounds = [r for r in self.bundle_rounds if r.hand_eye_translation_mm is not None]
        if not rounds or self.tag_T_cam is None:
            return None
        return MountOffset(self.tag_T_cam, rounds[-1].hand_eye_translation_mm, rounds[-1].hand_eye_rotation_deg)


def failed_back_end(num_images: int, intrinsics: Sequence[Intrinsics], reason: str) -> BackEndResult:
    """No poses and no landmarks: every loaded image unregistered for `reason`."""
    empty = Landmarks(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), ())
    return BackEndResult("none", (None,) * num_images, (None,) * num_images, np.zeros((0, 3)), empty,
                         tuple(intrinsics), {i: reason for i in range(num_images)})


def reconstruct_incremental(results: Sequence[TwoViewResult], matches: Sequence[PairMatches],
                            features: Sequence[Features], intrinsics: Sequence[Intrinsics], names: Sequence[str],
                            calibrate: bool, config: IncrementalConfig, bundle: BundleConfig, timer) -> BackEndResult:
    """Poses and landmarks without priors: the incremental engine on the verified pairs (with
    `config.hypothesis_tracks`, only their inliers among the ratio-test matches), then, with
    `calibrate`, one adjustment estimating focal and radial distortion. `timer`: a `LapTimer`."""
    if config.hypothesis_tracks:
        results = restrict_inliers(results, [pm.hypothesis for pm in matches])
    verified = [r for r in results if r.valid()]
    with timer.lap("incremental"):
        inc = incremental_reconstruct(features, verified, intrinsics, config, names, matches)
    poses, lm, intr_now = list(inc.world_T_cams), inc.landmarks, list(intrinsics)
    rounds = list(inc.bundle_reports)
    if calibrate and inc.initial_pair is not None and lm.points_world.shape[0]:
        with timer.lap("bundle"):
            problem = problem_from_landmarks(lm, features, intrinsics, poses, None, inc.initial_pair)
            res = bundle_adjust(problem, replace(bundle, calibrate=True), timer.iterations("bundle", "calibration"))
            lm = landmarks_after_bundle(lm, problem, res)
        for k, i in enumerate(i for i, T in enumerate(poses) if T is not None):
            poses[i] = res.world_T_cams[k]
            intr_now[i] = res.intrinsics[k]
        rounds.append(res.report)
    unregistered = {r.image: r.reason or "not registered" for r in inc.registrations if not r.registered}
    return BackEndResult("incremental", tuple(poses), tuple(inc.world_T_cams), inc.landmarks.points_world, lm,
                         tuple(intr_now), unregistered, bundle_rounds=tuple(rounds),
                         triangulation=inc.triangulation_report, initial_pair=inc.initial_pair,
                         reverified_tracks=inc.reverified_tracks)


def landmark_errors_px(landmarks: Landmarks, features: Sequence[Features], intrinsics: Sequence[Intrinsics],
                       world_T_cams: Sequence[np.ndarray | None]) -> np.ndarray:
    """(P,) mean reprojection error (raw pixels, with distortion) of each landmark over its
    observations in posed images (NaN when none)."""
    P = landmarks.points_world.shape[0]
    total = np.zeros(P)
    count = np.zeros(P)
    if P == 0:
        return total
    pairs, owner = stack_observations(landmarks.tracks)
    obs = np.column_stack([owner, pairs])
    del pairs, owner
    for i in np.unique(obs[:, 1]):
        T = world_T_cams[i]
        if T is None:
            continue
        sel = obs[obs[:, 1] == i]
        cam_T_world = invert_transform(T)
        rv, _ = cv2.Rodrigues(cam_T_world[:3, :3])
        px, _ = cv2.projectPoints(landmarks.points_world[sel[:, 0]], rv, cam_T_world[:3, 3],
                                  intrinsics[i].K, intrinsics[i].dist)
        err = np.linalg.norm(px.reshape(-1, 2) - features[i].points_px[sel[:, 2]], axis=1)
        np.add.at(total, sel[:, 0], err)
        np.add.at(count, sel[:, 0], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count


def assemble_model(names: Sequence[str], intrinsics_all: Sequence[Intrinsics | None], loaded: Sequence[int],
                   features: Sequence[Features], backend: BackEndResult) -> SparseModel:
    """The sparse model over ALL dataset views from the back end's result over the `loaded`
    ones (failed and unregistered views get None poses); `intrinsics_all` as decoded."""
    n_all = len(names)
    poses: list[np.ndarray | None] = [None] * n_all
    initial: list[np.ndarray | None] = [None] * n_all
    intr = list(intrinsics_all)
    feats_px = [np.zeros((0, 2)) for _ in range(n_all)]
    for k, i in enumerate(loaded):
        poses[i] = None if k in backend.unregistered else backend.world_T_cams[k]
        initial[i] = backend.initial_world_T_cams[k]
        intr[i] = backend.intrinsics[k]
        feats_px[i] = features[k].points_px
    lm = backend.landmarks
    lm_all = lm if tuple(loaded) == tuple(range(n_all)) else replace(lm, tracks=_reindexed(lm.tracks, loaded))
    errors = landmark_errors_px(lm, features, backend.intrinsics, backend.world_T_cams) if len(loaded) \
        else np.zeros(0)
    return SparseModel(tuple(names), tuple(intr), tuple(poses), tuple(feats_px), lm_all,
                       np.asarray(errors, dtype=np.float64), tuple(initial), backend.initial_points_world)


def _reindexed(tracks: Sequence[Track], loaded: Sequence[int]) -> tuple[Track, ...]:
    """The tracks with their image column mapped from loaded-image index k to the dataset index
    loaded[k]: all observations mapped at once, then split back into row slices (`tracks_from_rows`)."""
    if not tracks:
        return ()
    obs, _ = stack_observations(tracks)
    obs = np.column_stack([np.asarray(loaded, dtype=np.int64)[obs[:, 0]], obs[:, 1]])
    ends = np.cumsum([len(t.observations) for t in tracks], dtype=np.int64)
    return tracks_from_rows(obs, np.r_[0, ends[:-1]], ends)
