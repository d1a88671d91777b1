"""A full bundle round on an observation cover (cameras in GTSAM on a subset, every other landmark
refined with the cameras fixed) against the whole-track round, on a seeded 30-camera circle with
tags 10 mm / 1 deg off and 0.5 px noise; and the pose-prior back end with its cap biting."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from sfm_scene import camera_centres, make_scene, perturb_pose, verified_pairs

from reconstruct.bundle import BundleConfig, bundle_adjust, problem_from_landmarks
from reconstruct.covered_bundle import covered_bundle_adjust
from reconstruct.errors import InputError
from reconstruct.prior_backend import PriorBackEndConfig, observation_cap, reconstruct_with_priors
from reconstruct.report import LapTimer
from reconstruct.tracks import build_tracks
from reconstruct.triangulate import TriangulationConfig, triangulate_tracks

CFG = BundleConfig(prior_position_sigma_m=0.01, prior_rotation_sigma_deg=1.0, inlier_gate_sigmas=3.0)
NUM_CAMERAS = 30


@pytest.fixture(scope="module")
def setup():
    scene = make_scene(0, num_cameras=NUM_CAMERAS, num_points=800)
    rng = np.random.default_rng(1)
    tags = [perturb_pose(rng, T, 0.01, 1.0) for T in scene.world_T_cams]
    intr = [scene.intrinsics] * NUM_CAMERAS
    tracks = build_tracks(verified_pairs(scene, max_gap=4))
    lm, _ = triangulate_tracks(tracks, scene.features, intr, tags, TriangulationConfig(max_reprojection_error_px=40.0))
    return scene, tags, intr, tracks, lm


def test_covered_round_gives_the_whole_track_cameras_within_a_fraction_of_a_millimetre(setup):
    scene, tags, intr, _, lm = setup
    problem = problem_from_landmarks(lm, scene.features, intr, tags, tags)
    # gross outliers on 1 % of the observations: the filter must still find them among all
    rng = np.random.default_rng(2)
    bad = rng.choice(problem.obs_cam.size, problem.obs_cam.size // 100, replace=False)
    obs_px = problem.obs_px.copy()
    obs_px[bad] += rng.choice([-1.0, 1.0], (bad.size, 2)) * 25.0
    problem = replace(problem, obs_px=obs_px)
    whole = bundle_adjust(problem, CFG)
    cov = covered_bundle_adjust(problem, CFG, per_camera=120, min_per_camera=30)
    rep = cov.report
    assert rep.num_observations <= NUM_CAMERAS * 120 + 2 * NUM_CAMERAS * 30 + 2 * NUM_CAMERAS * (NUM_CAMERAS - 1) // 2
    assert rep.num_observations < 0.2 * problem.obs_cam.size
    assert rep.points_refined_fixed_cameras > 0 and rep.num_points + rep.points_refined_fixed_cameras == 800
    assert cov.observation_inlier.shape == (problem.obs_cam.size,) and cov.points_world.shape == (800, 3)
    assert not cov.observation_inlier[bad].any()
    assert abs(rep.observations_removed - whole.report.observations_removed) < 0.1 * whole.report.observations_removed
    diff = np.linalg.norm(camera_centres(cov.world_T_cams) - camera_centres(whole.world_T_cams), axis=1)
    assert np.median(diff) < 5e-4 and diff.max() < 1e-3  # the tags alone are 10 mm off
    truth = camera_centres(scene.world_T_cams)
    err_whole = np.median(np.linalg.norm(camera_centres(whole.world_T_cams) - truth, axis=1))
    err_cov = np.median(np.linalg.norm(camera_centres(cov.world_T_cams) - truth, axis=1))
    assert err_cov < 1.2 * err_whole + 2e-4 and err_whole < 2.5e-3
    assert np.median(np.linalg.norm(cov.points_world - whole.points_world, axis=1)) < 1e-4
    assert cov.report.final_rmse_px < 1.1 * whole.report.final_rmse_px


def test_prior_back_end_with_the_cap_biting_stays_with_the_uncapped_run(setup):
    scene, tags, intr, tracks, _ = setup
    tri = TriangulationConfig()
    runs = {}
    for name, config in (("whole", PriorBackEndConfig()),
                         ("capped", PriorBackEndConfig(full_bundle_observations_per_image=120,
                                                       full_bundle_min_observations=0))):
        given = list(tracks)  # a copy: the back end empties the list once it has re-triangulated the tracks
        runs[name] = reconstruct_with_priors(given, scene.features, intr, tags, CFG, tri, config, LapTimer())
        assert given == [] and len(tracks) > 0
    assert observation_cap(PriorBackEndConfig(), NUM_CAMERAS) > 20000  # the floor: the whole run is not capped
    whole, capped = runs["whole"], runs["capped"]
    assert capped.round_names == whole.round_names == ("coarse", "gated", "polish")
    assert [r.points_refined_fixed_cameras for r in whole.bundle_rounds] == [0, 0, 0]
    assert all(r.points_refined_fixed_cameras > 0 for r in capped.bundle_rounds[1:])
    assert all(r.num_observations <= NUM_CAMERAS * 120 + 2 * 435 + 60 * 30 for r in capped.bundle_rounds[1:])
    diff = np.linalg.norm(camera_centres(capped.world_T_cams) - camera_centres(whole.world_T_cams), axis=1)
    assert diff.max() < 1e-3
    n_whole, n_capped = len(whole.landmarks.tracks), len(capped.landmarks.tracks)
    assert abs(n_capped - n_whole) <= 0.02 * n_whole


def test_observation_cap_is_a_per_image_share_above_a_floor():
    config = PriorBackEndConfig()
    assert [observation_cap(config, n) for n in (60, 1000, 2500)] == [80_000, 80_000, 200_000]
    assert observation_cap(PriorBackEndConfig(full_bundle_observations_per_image=0), 5000) == 0
    with pytest.raises(InputError, match="full_bundle_min_per_image"):
        PriorBackEndConfig(full_bundle_observations_per_image=20, full_bundle_min_per_image=21)
    with pytest.raises(InputError, match="full_bundle_observations_per_image"):
        PriorBackEndConfig(full_bundle_observations_per_image=-1)
