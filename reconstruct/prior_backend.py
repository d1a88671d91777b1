"""The back end for datasets with pose priors: triangulation at the tag poses, then bundle
adjustments with pose priors run from an explicit schedule of rounds (`round_schedule`).

The default schedule has three rounds. "coarse": a subset of the landmarks (`landmark_subset`,
at most `initial_bundle_max_track_length` observations each, so that its cost does not grow
with the track lengths of a denser stack), a capped number of iterations, the hand-eye mount offset estimated when asked for; it only has to bring the cameras
and the calibration close, because every track is re-triangulated with the refined cameras after
it. "gated": every landmark, the mount offset held (priors = tag * offset: estimating the shared
variable again couples every camera for no change of the poses), its filter gated at
`final_gate_sigmas` robust sigmas of the errors, whose heavy tail (leaf edges, occlusions) would
otherwise bend the cameras. "polish": the same on what that filter kept, to convergence, from a
small first damping (`polish_lambda_initial`), since it starts next to the gated optimum. With
`final_gate_sigmas` = 0 the last two are one full round with the fixed gate only.

A full round with more observations than `observation_cap` (a per-image share, never below a
floor that small stacks stay under) optimises the cameras on a well-spread subset of them and
refines every other landmark with the cameras held fixed (`reconstruct.covered_bundle`), so
that its memory grows with the images, not with the tracks.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from reconstruct.allocator import release_free_heap
from reconstruct.backend import BackEndResult
from reconstruct.bundle import BundleConfig, bundle_adjust, bundled_landmarks, problem_from_landmarks
from reconstruct.covered_bundle import covered_bundle_adjust
from reconstruct.errors import InputError
from reconstruct.triangulate import TriangulationConfig, triangulate_tracks
from reconstruct.types import Features, Landmarks, Track
from rig.core.camera import Intrinsics

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class PriorBackEndConfig:
    """The pose-prior back end (stage 7 with priors).

    hand_eye: estimate one shared camera-mount offset (tag_T_cam) with the pose priors; None =
        when the dataset says its tags are commanded kinematics (`Dataset.estimate_mount_offset`,
        e.g. an imported ROMI scan). Off for tags that are already the camera pose: the offset
        is then only weakly observable on a partial arc and drifts with the tags' noise.
    initial_triangulation_px: reprojection gate of the first triangulation at the tag poses
        (tags and a guessed focal are approximate; the re-triangulation uses the pipeline's
        `TriangulationConfig`).
    initial_bundle_max_iterations / initial_bundle_max_points: iteration cap and landmark count
        (`landmark_subset`; 0 = all) of the coarse round.
    initial_bundle_max_track_length: observations kept per landmark of that subset (evenly spaced
        over its images; 0 = all), which keeps the coarse round's cost growing with the stack.
    final_gate_sigmas: the gated round drops observations beyond this many robust sigmas of its
        errors (`BundleConfig.inlier_gate_sigmas`) and a polish follows; 0 = no gated round.
    gated_bundle_max_iterations: iteration cap of the gated round: it only has to bring the
        errors close enough to judge the observations by; the polish converges.
    full_bundle_observations_per_image: a full round keeps at most this many observations per
        image in its factor graph (`observation_cap`; 0 = always every observation): GTSAM's
        memory is about proportional to the observations in the graph (bench/RESULTS.md).
    full_bundle_min_observations: the cap never goes below this many observations, so that a
        small stack keeps its whole-track rounds.
    full_bundle_min_per_image: under the cap, every image keeps at least this many
        observations in the graph (`reconstruct.landmark_cover`).
    min_landmark_observations: an image observing fewer landmarks is reported unregistered.
    polish_lambda_initial: the polish's first Levenberg-Marquardt damping
        (`BundleConfig.lambda_initial`): it starts next to the gated round's optimum, where
        GTSAM's default 1e-5 damps the weak focal-depth direction so that it creeps towards the
        optimum and the relative tolerance stops it short; near-Gauss-Newton steps reach it
        in fewer iterations (bench/RESULTS.md).
    """

    hand_eye: bool | None = None
    initial_triangulation_px: float = 10.0
    initial_bundle_max_iterations: int = 15
    initial_bundle_max_points: int = 3000
    initial_bundle_max_track_length: int = 8
    final_gate_sigmas: float = 3.0
    gated_bundle_max_iterations: int = 5
    full_bundle_observations_per_image: int = 80
    full_bundle_min_observations: int = 80_000
    full_bundle_min_per_image: int = 30
    min_landmark_observations: int = 6
    polish_lambda_initial: float = 1e-8

    def __post_init__(self) -> None:
        if self.initial_bundle_max_iterations < 1 or self.gated_bundle_max_iterations < 1:
            raise InputError("PriorBackEndConfig: initial_bundle_max_iterations "
                             f"({self.initial_bundle_max_iterations}) and gated_bundle_max_iterations "
                             f"({self.gated_bundle_max_iterations}) must be >= 1")
        if not self.final_gate_sigmas >= 0:
            raise InputError(f"PriorBackEndConfig.final_gate_sigmas must be >= 0, got {self.final_gate_sigmas}")
        if not self.polish_lambda_initial > 0:
            raise InputError(f"PriorBackEndConfig.polish_lambda_initial must be > 0, got {self.polish_lambda_initial}")
        if self.initial_bundle_max_points < 0 or self.min_landmark_observations < 0:
            raise InputError("PriorBackEndConfig: initial_bundle_max_points and min_landmark_observations must be >= 0")
        if self.full_bundle_observations_per_image < 0 or self.full_bundle_min_observations < 0 or not (
                0 <= self.full_bundle_min_per_image <= max(2, self.full_bundle_observations_per_image)
                or self.full_bundle_observations_per_image == 0):
            raise InputError("PriorBackEndConfig: full_bundle_observations_per_image "
                             f"({self.full_bundle_observations_per_image}) and full_bundle_min_observations "
                             f"({self.full_bundle_min_observations}) must be >= 0, full_bundle_min_per_image "
                             f"({self.full_bundle_min_per_image}) in [0, full_bundle_observations_per_image] when that is > 0")
        if self.initial_bundle_max_track_length != 0 and self.initial_bundle_max_track_length < 2:
            raise InputError("PriorBackEndConfig.initial_bundle_max_track_length must be 0 (whole tracks) or >= 2, "
                             f"got {self.initial_bundle_max_track_length}")


@dataclass(frozen=True, slots=True)
class BundleRound:
    """One adjustment of the schedule.

    landmarks: "subset" (`landmark_subset` of the current landmarks) or "all".
    estimate_mount: estimate the hand-eye mount offset in this round (when hand-eye is on);
        otherwise it is held at the last estimate.
    inlier_gate_sigmas: the round's `BundleConfig.inlier_gate_sigmas` (0 = fixed gate only).
    max_iterations: the round's Levenberg-Marquardt cap.
    retriangulate_after: re-triangulate every track with the round's cameras afterwards.
    lambda_initial: the round's first Levenberg-Marquardt damping.
    """

    name: str
    landmarks: Literal["subset", "all"]
    estimate_mount: bool
    inlier_gate_sigmas: float
    max_iterations: int
    lambda_initial: float
    retriangulate_after: bool = False


def round_schedule(config: PriorBackEndConfig, bundle: BundleConfig) -> tuple[BundleRound, ...]:
    """The rounds for `config` (see the module docstring), iteration caps no higher than `bundle`'s,
    `bundle`'s first damping but for the polish's."""
    cap, lam = bundle.max_iterations, bundle.lambda_initial
    coarse = BundleRound("coarse", "subset", True, bundle.inlier_gate_sigmas,
                         min(cap, config.initial_bundle_max_iterations), lam, retriangulate_after=True)
    if config.final_gate_sigmas <= 0:
        return coarse, BundleRound("full", "all", False, 0.0, cap, lam)
    return (coarse,
            BundleRound("gated", "all", False, config.final_gate_sigmas, min(cap, config.gated_bundle_max_iterations),
                        lam),
            BundleRound("polish", "all", False, 0.0, cap, config.polish_lambda_initial))


def observation_cap(config: PriorBackEndConfig, num_images: int) -> int:
    """The most observations a full round's factor graph holds for `num_images` images
    (0 = no cap): the per-image share, at least `full_bundle_min_observations`."""
    if config.full_bundle_observations_per_image <= 0:
        return 0
    return max(config.full_bundle_min_observations, config.full_bundle_observations_per_image * num_images)


def _spread(observations: np.ndarray, max_length: int) -> np.ndarray:
    """At most `max_length` of a track's (T, 2) observations, evenly spaced over its images."""
    if max_length <= 0 or len(observations) <= max_length:
        return observations
    order = np.argsort(observations[:, 0], kind="stable")
    return observations[order[np.round(np.linspace(0, len(observations) - 1, max_length)).astype(np.int64)]]


def landmark_subset(landmarks: Landmarks, num_images: int, max_points: int, max_track_length: int = 0) -> Landmarks:
    """At most about `max_points` landmarks for a coarse adjustment: the longest tracks first,
    then any further landmark seen by an image that has fewer than its share
    (2 * max_points / num_images observations) so that every image keeps its constraints. With
    `max_track_length` > 0 a longer track keeps only that many of its observations, evenly spaced
    over its images: eliminating a landmark costs the square of its observations, and on a dense
    circle the longest tracks grow with the number of images, so uncapped they made the coarse
    round grow faster than the stack."""
    if max_points <= 0 or len(landmarks.tracks) <= max_points:
        return landmarks
    lengths = np.array([len(t.observations) for t in landmarks.tracks])
    order = np.argsort(-lengths, kind="stable")
    quota = max(1, 2 * max_points // max(1, num_images))
    counts = np.zeros(num_images, np.int64)
    chosen: dict[int, np.ndarray] = {}
    for p in order.tolist():
        obs = _spread(landmarks.tracks[p].observations, max_track_length)
        cams = obs[:, 0]
        if len(chosen) < max_points or np.any(counts[cams] < quota):
            chosen[p] = obs
            counts[cams] += 1
    idx = np.sort(np.fromiter(chosen, dtype=np.int64, count=len(chosen)))
    return Landmarks(landmarks.points_world[idx], landmarks.colors_rgb[idx],
                     tuple(landmarks.tracks[i] if len(chosen[i]) == len(landmarks.tracks[i].observations)
                           else Track(chosen[i]) for i in idx.tolist()))


def reconstruct_with_priors(tracks: list[Track], features: Sequence[Features], intrinsics: Sequence[Intrinsics],
                            priors: Sequence[np.ndarray], bundle: BundleConfig, triangulation: TriangulationConfig,
                            config: PriorBackEndConfig, timer, prior_sigmas: np.ndarray | None = None
                            ) -> BackEndResult:
    """Poses and landmarks of the loaded images from their (4, 4) world_T_cam `priors`: the
    initial triangulation, then `round_schedule`'s adjustments (`bundle` carries the
    calibration, hand-eye and prior sigmas already resolved for the dataset; `prior_sigmas`,
    (n, 2) position m / rotation deg, are per-tag ones that replace them). `timer` is the
    pipeline's `LapTimer`. `tracks` (a list) is emptied once every track is re-triangulated, so
    that the caller's tracks are freed before the full rounds (a caller that still needs them
    passes a copy); each round's landmarks lose their tracks once its problem holds the
    observations."""
    release_free_heap()  # the front end's freed blocks
    tri0 = replace(triangulation, max_reprojection_error_px=max(config.initial_triangulation_px,
                                                                triangulation.max_reprojection_error_px))
    with timer.lap("triangulation"):
        lm0, rep0 = triangulate_tracks(tracks, features, intrinsics, priors, tri0)
    poses, intr_now, lm = list(priors), list(intrinsics), lm0
    initial_points = lm0.points_world
    del lm0  # its tracks are not needed after the first round
    rounds, names, mount, rep = [], [], None, None
    schedule = round_schedule(config, bundle)
    last_retriangulation = max((k for k, spec in enumerate(schedule) if spec.retriangulate_after), default=-1)
    full_cap = observation_cap(config, len(poses))  # the same in every round: each keeps all the poses
    for k_round, spec in enumerate(schedule):
        if lm.points_world.shape[0] == 0:
            break
        with timer.lap("bundle"):
            tagged = list(priors) if mount is None else [T @ mount for T in priors]
            sub = landmark_subset(lm, len(features), config.initial_bundle_max_points,
                                  config.initial_bundle_max_track_length) if spec.landmarks == "subset" else lm
            problem = problem_from_landmarks(sub, features, intr_now, poses, tagged, prior_sigmas=prior_sigmas)
            colors = sub.colors_rgb
            del sub, lm  # the problem holds their observations; the tracks are rebuilt from it
            round_config = replace(bundle, hand_eye=bundle.hand_eye and spec.estimate_mount,
                                   inlier_gate_sigmas=spec.inlier_gate_sigmas, max_iterations=spec.max_iterations,
                                   lambda_initial=spec.lambda_initial)
            cap = full_cap if spec.landmarks == "all" else 0
            if cap and problem.obs_cam.size > cap:
                per_image = cap // max(1, len(poses))
                res = covered_bundle_adjust(problem, round_config, per_image,
                                            min(config.full_bundle_min_per_image, per_image),
                                            timer.iterations("bundle", spec.name))
            else:
                res = bundle_adjust(problem, round_config, on_iteration=timer.iterations("bundle", spec.name))
            lm = bundled_landmarks(colors, problem, res)
            del problem, colors
            release_free_heap()  # the round's factor graph and temporaries
        poses = [res.world_T_cams[k] for k in range(len(poses))]
        intr_now = list(res.intrinsics)
        if res.tag_T_cam is not None:
            mount = res.tag_T_cam
        rounds.append(res.report)
        names.append(spec.name)
        logger.info("bundle round %s: %d landmarks (%d more refined with fixed cameras), %d iterations, %.3f s per "
                    "iteration", spec.name, res.report.num_points, res.report.points_refined_fixed_cameras,
                    res.report.iterations, res.report.seconds_per_iteration or 0.0)
        if spec.retriangulate_after:
            with timer.lap("triangulation"):
                lm, rep = triangulate_tracks(tracks, features, intr_now, poses, triangulation)
            if k_round == last_retriangulation:
                tracks.clear()
    counts = np.bincount(np.concatenate([t.observations[:, 0] for t in lm.tracks]) if lm.tracks else
                         np.zeros(0, np.int64), minlength=len(features))
    unregistered = {i: f"pose prior only: {int(counts[i])} landmark observations < {config.min_landmark_observations}"
                    for i in range(len(features)) if counts[i] < config.min_landmark_observations}
    return BackEndResult("priors", tuple(poses), tuple(priors), initial_points, lm, tuple(intr_now), unregistered,
                         bundle_rounds=tuple(rounds), round_names=tuple(names), triangulation_initial=rep0,
                         triangulation=rep, tag_T_cam=mount)
