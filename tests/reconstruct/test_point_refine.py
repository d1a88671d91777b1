"""Fixed-camera refinement of landmarks against a seeded synthetic scene with known truth."""

from __future__ import annotations

import numpy as np
import pytest
from sfm_scene import K_TRUE, make_scene

from reconstruct.bundle import reprojection_errors, rmse_px
from reconstruct.errors import InputError
from reconstruct.point_refine import refine_points


def _observations(scene):
    cams, pts, px = [], [], []
    for i, (f, idx) in enumerate(zip(scene.features, scene.feature_point)):
        cams.append(np.full(idx.size, i))
        pts.append(idx)
        px.append(f.points_px)
    return np.concatenate(cams).astype(np.int64), np.concatenate(pts).astype(np.int64), np.concatenate(px)


@pytest.fixture(scope="module")
def scene():
    return make_scene(3, num_cameras=12, num_points=300, noise_px=0.5)


def test_points_moved_off_the_truth_come_back_to_it(scene):
    cams, pts, px = _observations(scene)
    poses = np.array(scene.world_T_cams)
    K = np.repeat(K_TRUE[None], len(poses), 0)
    rng = np.random.default_rng(4)
    start = scene.points_world + rng.normal(0, 0.005, scene.points_world.shape)
    # a tenth of the points also get one gross outlier observation (30 px off)
    px = px.copy()
    bad = rng.choice(np.flatnonzero(np.isin(pts, np.arange(0, 300, 10))), 30, replace=False)
    px[bad] += 30.0
    refined, iterations = refine_points(start, cams, pts, px, poses, K, huber_px=2.0)
    err_start = reprojection_errors(poses, start, cams, pts, px, K, None)
    err = reprojection_errors(poses, refined, cams, pts, px, K, None)
    good = np.ones(len(cams), bool)
    good[bad] = False
    assert rmse_px(err[good]) < 0.75 < 5.0 < rmse_px(err_start[good])
    to_truth = np.linalg.norm(refined - scene.points_world, axis=1)
    assert np.median(to_truth) < 3e-4 and to_truth.max() < 2e-3  # from 5 mm per axis
    assert 1 < iterations <= 10


def test_refinement_names_mismatched_arrays(scene):
    cams, pts, px = _observations(scene)
    with pytest.raises(InputError, match="meas_px"):
        refine_points(scene.points_world, cams, pts, px[:-1], np.array(scene.world_T_cams),
                      np.repeat(K_TRUE[None], 12, 0), 2.0)
