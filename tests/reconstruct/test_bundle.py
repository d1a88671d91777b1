"""GTSAM bundle adjustment on a seeded 24-camera circle around a ~0.2 m object (f = 500 px,
640x480, 0.5 px pixel noise).

Absolute accuracy with pose tags is bounded by the tags: the reconstruction's 7-DoF placement
is the average of 24 tags, so with every tag 10 mm / 1 deg off the median camera-centre error
cannot fall much below 10 mm / sqrt(24) ~ 2 mm (about 1.5-4.5 mm over seeds). The tests
therefore check the absolute error against that bound, and the shape (after a similarity
alignment) at sub-millimetre level.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from sfm_scene import K_TRUE, camera_centres, make_scene, perturb_pose, verified_pairs

from reconstruct.bundle import (
    BundleConfig,
    BundleProblem,
    bundle_adjust,
    landmarks_after_bundle,
    problem_from_landmarks,
    robust_sigma_px,
)
from reconstruct.bundle_factors import _tag_errors
from reconstruct.errors import InputError
from rig.core.geometry import (
    apply_similarity,
    invert_transform,
    make_transform,
    rotation_angle_deg,
    rotation_from_rotvec,
    umeyama_similarity,
)
from reconstruct.tracks import build_tracks
from reconstruct.triangulate import TriangulationConfig, triangulate_tracks
from rig.core.camera import Intrinsics

# tags 1 cm off give ~15 px initial errors: triangulate generously, BA re-filters tightly
LOOSE = TriangulationConfig(max_reprojection_error_px=40.0)
TAG_CFG = BundleConfig(prior_position_sigma_m=0.01, prior_rotation_sigma_deg=1.0)


def _truth_points(scene, landmarks):
    return scene.points_world[[scene.feature_point[i][f] for i, f in (t.observations[0] for t in landmarks.tracks)]]


def _setup(scene, tags, intrinsics=None, tri=LOOSE):
    n = len(scene.features)
    intr = [intrinsics or scene.intrinsics] * n
    lm, _ = triangulate_tracks(build_tracks(verified_pairs(scene)), scene.features, intr, tags, tri)
    return lm, problem_from_landmarks(lm, scene.features, intr, tags, tags)


@pytest.fixture(scope="module")
def circle():
    return make_scene(0, num_points=400)


@pytest.fixture(scope="module")
def tags(circle):
    rng = np.random.default_rng(1)
    return [perturb_pose(rng, T, 0.01, 1.0) for T in circle.world_T_cams]


def test_pose_priors_recover_cameras_and_landmarks(circle, tags):
    lm, problem = _setup(circle, tags)
    res = bundle_adjust(problem, TAG_CFG)
    rep = res.report
    truth_c = camera_centres(circle.world_T_cams)
    err_c = np.linalg.norm(camera_centres(res.world_T_cams) - truth_c, axis=1)
    err_tag = np.linalg.norm(camera_centres(tags) - truth_c, axis=1)
    assert np.median(err_c) < 2.5e-3 < np.median(err_tag) / 3
    out = landmarks_after_bundle(lm, problem, res)
    err_p = np.linalg.norm(out.points_world - _truth_points(circle, out), axis=1)
    assert np.median(err_p) < 2.5e-3
    # shape: after removing the tag-limited similarity, sub-millimetre
    est_c = camera_centres(res.world_T_cams)
    s, R, t = umeyama_similarity(est_c, truth_c)
    assert np.median(np.linalg.norm(apply_similarity(s, R, t, est_c) - truth_c, axis=1)) < 3e-4
    rot = [rotation_angle_deg(a[:3, :3], b[:3, :3]) for a, b in zip(res.world_T_cams, circle.world_T_cams)]
    assert np.median(rot) < 0.6  # these tags' mean rotation error is 0.36 deg (the gauge)
    rel = [rotation_angle_deg(a[:3, :3].T @ res.world_T_cams[0][:3, :3], b[:3, :3].T @ circle.world_T_cams[0][:3, :3])
           for a, b in zip(res.world_T_cams, circle.world_T_cams)]
    assert np.median(rel) < 0.05  # relative rotations are set by the images
    assert rep.initial_rmse_px > 5.0 and rep.final_rmse_px < 1.0
    assert 0.5 < rep.final_rmse_px  # ~0.5 * sqrt(2): the noise, not overfitting
    assert rep.num_priors == 24 and rep.gauge == "tags" and rep.iterations >= 1
    assert set(rep.lap_times_s) == {"build", "optimize", "filter"}
    assert len(out.tracks) == len(lm.tracks) and out.colors_rgb.shape == (len(lm.tracks), 3)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_loss_survives_gross_outliers(circle, tags, loss):
    _, problem = _setup(circle, tags)
    rng = np.random.default_rng(5)
    bad = rng.random(problem.obs_px.shape[0]) < 0.10
    px = problem.obs_px.copy()
    px[bad] = rng.uniform([0, 0], [639, 479], (int(bad.sum()), 2))
    corrupted = dataclasses.replace(problem, obs_px=px)
    res = bundle_adjust(corrupted, dataclasses.replace(TAG_CFG, robust_loss=loss))
    err_c = np.linalg.norm(camera_centres(res.world_T_cams) - camera_centres(circle.world_T_cams), axis=1)
    assert np.median(err_c) < 3e-3
    assert (~res.observation_inlier[bad]).mean() > 0.97
    assert res.observation_inlier[~bad].mean() > 0.99
    assert res.report.final_rmse_px < 1.0
    # the same data without a robust loss is dragged off by the outliers
    plain = bundle_adjust(corrupted, dataclasses.replace(TAG_CFG, robust_loss="none"))
    drift = np.linalg.norm(camera_centres(plain.world_T_cams) - camera_centres(circle.world_T_cams), axis=1)
    assert np.median(drift) > 5e-3


def test_calibration_in_graph_recovers_focal_and_k1():
    scene = make_scene(1, num_points=400, dist=np.array([-0.05, 0.0, 0.0, 0.0, 0.0]))
    rng = np.random.default_rng(4)
    tags = [perturb_pose(rng, T, 0.005, 0.5) for T in scene.world_T_cams]
    K0 = K_TRUE.copy()
    K0[0, 0] = K0[1, 1] = 550.0  # 10 % off
    _, problem = _setup(scene, tags, Intrinsics(K0, np.zeros(5), 640, 480))
    res = bundle_adjust(problem, BundleConfig(calibrate=True))
    assert res.report.focal_px == pytest.approx(500.0, rel=0.01)
    assert res.report.k1 == pytest.approx(-0.05, abs=0.005)
    assert res.intrinsics[0].K[0, 0] == res.report.focal_px and res.intrinsics[0].dist[0] == res.report.k1
    assert res.report.final_rmse_px < 1.0
    err_c = np.linalg.norm(camera_centres(res.world_T_cams) - camera_centres(scene.world_T_cams), axis=1)
    assert np.median(err_c) < 2e-3


def test_calibration_needs_one_shared_camera(circle, tags):
    _, problem = _setup(circle, tags)
    other = Intrinsics(K_TRUE * np.array([[1.1], [1.1], [1.0]]), np.zeros(5), 640, 480)
    mixed = dataclasses.replace(problem, intrinsics=(other,) + problem.intrinsics[1:])
    with pytest.raises(InputError, match="camera 0"):
        bundle_adjust(mixed, BundleConfig(calibrate=True))


def test_hand_eye_recovers_mount_offset():
    # varied elevations and roll: rotations about non-parallel axes make the mount observable
    scene = make_scene(2, num_points=400, elevations_deg=(20.0, 40.0, 60.0), roll_deg=15.0)
    mount = make_transform(rotation_from_rotvec(np.radians(2.0) * np.array([0.6, 0.8, 0.0])),
                           np.array([0.012, -0.016, 0.0]))  # 2 cm, 2 deg
    rng = np.random.default_rng(5)
    tags = [perturb_pose(rng, T @ invert_transform(mount), 0.002, 0.2) for T in scene.world_T_cams]
    _, problem = _setup(scene, tags, tri=TriangulationConfig(max_reprojection_error_px=100.0))
    cfg = BundleConfig(hand_eye=True, prior_position_sigma_m=0.002, prior_rotation_sigma_deg=0.2)
    res = bundle_adjust(problem, cfg)
    assert np.linalg.norm(res.tag_T_cam[:3, 3] - mount[:3, 3]) < 2e-3
    assert rotation_angle_deg(res.tag_T_cam[:3, :3], mount[:3, :3]) < 0.2
    assert res.report.hand_eye_translation_mm == pytest.approx(20.0, abs=2.0)
    assert res.report.hand_eye_rotation_deg == pytest.approx(2.0, abs=0.2)
    err_c = np.linalg.norm(camera_centres(res.world_T_cams) - camera_centres(scene.world_T_cams), axis=1)
    assert np.median(err_c) < 3e-3
    # without hand-eye the cameras stay near the (offset) tags
    plain = bundle_adjust(problem, dataclasses.replace(cfg, hand_eye=False))
    offset = np.linalg.norm(camera_centres(plain.world_T_cams) - camera_centres(scene.world_T_cams), axis=1)
    assert np.median(offset) > 1e-2


def test_hand_eye_factor_jacobians_match_numerical():
    """The stacked tag factor of three cameras: its Jacobians against central differences, and
    each camera's block of the error is that camera's Log(tag^-1 * cam * mount^-1)."""
    rng = np.random.default_rng(6)

    def pose(scale):
        return gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, scale, 3)), rng.normal(0, 1, 3))

    tags, cams, mount = [pose(1.0) for _ in range(3)], [pose(1.0) for _ in range(3)], pose(0.3)
    keys = [0, 1, 2, 3]
    noise = gtsam.noiseModel.Unit.Create(18)
    factor = gtsam.CustomFactor(noise, keys, lambda f, v, H: _tag_errors([t.inverse() for t in tags], f, v, H))
    values = gtsam.Values()
    for key, p in zip(keys, cams + [mount]):
        values.insert(key, p)
    e = factor.unwhitenedError(values)
    for i in range(3):
        np.testing.assert_allclose(e[6 * i:6 * i + 6],
                                   gtsam.Pose3.Logmap(tags[i].inverse() * cams[i] * mount.inverse()), atol=1e-12)
    lin = factor.linearize(values)
    A, b = lin.jacobian()
    eps = 1e-6
    for k, key in enumerate(keys):
        for d in range(6):
            delta = np.zeros(6)
            delta[d] = eps
            v2 = gtsam.Values(values)
            v2.update(key, values.atPose3(key).retract(delta))
            e_plus = factor.unwhitenedError(v2)
            delta[d] = -eps
            v2.update(key, values.atPose3(key).retract(delta))
            e_minus = factor.unwhitenedError(v2)
            np.testing.assert_allclose(A[:, 6 * k + d], (e_plus - e_minus) / (2 * eps), atol=1e-5)


def test_robust_sigma_ignores_a_heavy_tail():
    rng = np.random.default_rng(3)
    noise = np.linalg.norm(rng.normal(0.0, 0.3, (20000, 2)), axis=1)
    assert robust_sigma_px(noise) == pytest.approx(0.3, rel=0.02)
    tail = rng.uniform(1.0, 3.0, 2000)  # 9 % bad observations: the RMS grows 1.75x, the estimate 1.1x
    mixed = np.r_[noise, tail, np.inf, np.inf]
    assert np.sqrt(np.mean(mixed[np.isfinite(mixed)] ** 2)) > 1.6 * 0.3 * np.sqrt(2)
    assert robust_sigma_px(mixed) == pytest.approx(0.3, rel=0.15)
    assert robust_sigma_px(np.array([np.inf])) == np.inf


def test_inlier_gate_drops_moderate_outliers_the_fixed_gate_keeps(circle, tags):
    """10 % of the observations 2-2.8 px off (inside the fixed 3 px gate): the gate at 3 robust
    sigmas of the 0.5 px noise (about 1.5 px) drops them and keeps the rest."""
    _, problem = _setup(circle, tags)
    rng = np.random.default_rng(11)
    bad = rng.random(problem.obs_px.shape[0]) < 0.10
    angle = rng.uniform(0, 2 * np.pi, int(bad.sum()))
    px = problem.obs_px.copy()
    px[bad] += rng.uniform(2.0, 2.8, angle.size)[:, None] * np.c_[np.cos(angle), np.sin(angle)]
    corrupted = dataclasses.replace(problem, obs_px=px)
    fixed = bundle_adjust(corrupted, TAG_CFG)
    assert fixed.observation_inlier[bad].mean() > 0.8 and fixed.report.inlier_gate_px == 3.0
    gated = bundle_adjust(corrupted, dataclasses.replace(TAG_CFG, inlier_gate_sigmas=3.0))
    assert gated.report.inlier_gate_px == pytest.approx(3 * gated.report.robust_sigma_px) == pytest.approx(1.5, rel=0.2)
    assert (~gated.observation_inlier[bad]).mean() > 0.85
    assert gated.observation_inlier[~bad].mean() > 0.97
    # the same poses either way: only the filter after the optimisation differs
    np.testing.assert_allclose(gated.world_T_cams, fixed.world_T_cams, atol=1e-9)


@pytest.mark.parametrize("change", [{"linear_solver": "multifrontal_cholesky"}, {"linear_solver": "sequential_qr"},
                                    {"ordering": "schur_colamd"}, {"ordering": "colamd"}, {"ordering": "metis"}])
def test_linear_solvers_and_orderings_agree(circle, tags, change):
    _, problem = _setup(circle, tags)
    seq = bundle_adjust(problem, TAG_CFG)
    other = bundle_adjust(problem, dataclasses.replace(TAG_CFG, **change))
    np.testing.assert_allclose(seq.world_T_cams, other.world_T_cams, atol=1e-8)
    np.testing.assert_allclose(seq.points_world, other.points_world, atol=1e-8)
    assert other.report.iterations == seq.report.iterations


def test_first_damping_reaches_gtsam(circle, tags):
    """`lambda_initial` is Levenberg-Marquardt's first damping: from 1e-8 the first iteration is
    nearly Gauss-Newton's and lands next to the optimum; from 100 it is a short gradient step."""
    _, problem = _setup(circle, tags)
    ref = bundle_adjust(problem, dataclasses.replace(TAG_CFG, max_iterations=50, relative_error_tol=1e-12,
                                                     absolute_error_tol=0.0)).report
    first = {lam: bundle_adjust(problem, dataclasses.replace(TAG_CFG, max_iterations=1, lambda_initial=lam)).report
             for lam in (1e-8, 100.0)}
    assert all(r.iterations == 1 for r in first.values())
    assert first[1e-8].final_graph_error < 1.3 * ref.final_graph_error < 0.02 * ref.initial_graph_error
    assert first[100.0].final_graph_error > 0.9 * ref.initial_graph_error


def test_report_gives_seconds_per_iteration(circle, tags):
    _, problem = _setup(circle, tags)
    rep = bundle_adjust(problem, TAG_CFG).report
    assert rep.seconds_per_iteration == pytest.approx(rep.lap_times_s["optimize"] / rep.iterations)
    assert dataclasses.replace(rep, iterations=0).seconds_per_iteration is None


def test_problem_from_landmarks_names_a_missing_feature(circle, tags):
    lm, _ = _setup(circle, tags)
    obs = lm.tracks[0].observations.copy()
    obs[0, 1] = len(circle.features[obs[0, 0]])
    broken = dataclasses.replace(lm, tracks=(dataclasses.replace(lm.tracks[0], observations=obs),) + lm.tracks[1:])
    with pytest.raises(InputError, match=f"landmark 0 observes feature {obs[0, 1]} of image {obs[0, 0]}"):
        problem_from_landmarks(broken, circle.features, [circle.intrinsics] * len(circle.features), tags, tags)


def test_gauge_without_priors_fixes_first_camera_and_scale(circle):
    """No tags: camera 0 stays put, the 0-1 distance is kept, the shape converges to truth."""
    rng = np.random.default_rng(7)
    n = len(circle.features)
    start = [circle.world_T_cams[0]] + [perturb_pose(rng, T, 0.003, 0.3) for T in circle.world_T_cams[1:]]
    start[1] = circle.world_T_cams[1]
    lm, _ = triangulate_tracks(build_tracks(verified_pairs(circle)), circle.features, [circle.intrinsics] * n,
                               start, LOOSE)
    problem = problem_from_landmarks(lm, circle.features, [circle.intrinsics] * n, start, None)
    res = bundle_adjust(problem)
    np.testing.assert_allclose(res.world_T_cams[0], circle.world_T_cams[0], atol=1e-5)
    d = np.linalg.norm(res.world_T_cams[1][:3, 3] - res.world_T_cams[0][:3, 3])
    assert d == pytest.approx(np.linalg.norm(start[1][:3, 3] - start[0][:3, 3]), rel=1e-4)
    err_c = np.linalg.norm(camera_centres(res.world_T_cams) - camera_centres(circle.world_T_cams), axis=1)
    assert np.median(err_c) < 1e-3
    assert res.report.num_priors == 0 and "camera 0 fixed" in res.report.gauge


@pytest.mark.parametrize("hand_eye", [False, True])
def test_tags_own_sigmas_let_exact_centres_outweigh_a_systematic_rotation_error(circle, hand_eye):
    """Every tag's rotation 4 deg off about one world axis, its centre exact: what a rigid-body
    model's tilt gives with a wrong centre of mass. Held at 0.5 deg, the rotations win and drag
    the cameras ~1 cm off their exact centres; with the sigma such a model states (3 deg per
    axis, `BundleProblem.prior_sigmas`) the centres and the images set the frame."""
    R_err = rotation_from_rotvec(np.radians([3.5, 2.0, 0.0]))
    tags = [make_transform(R_err @ T[:3, :3], T[:3, 3]) for T in circle.world_T_cams]
    _, problem = _setup(circle, tags)
    config = BundleConfig(hand_eye=hand_eye)
    errors = []
    for sigmas in (None, np.tile([0.005, 3.0], (24, 1))):
        res = bundle_adjust(dataclasses.replace(problem, prior_sigmas=sigmas), config)
        centre = np.linalg.norm(camera_centres(res.world_T_cams) - camera_centres(circle.world_T_cams), axis=1)
        rot = [rotation_angle_deg(a[:3, :3], b[:3, :3]) for a, b in zip(res.world_T_cams, circle.world_T_cams)]
        errors.append((np.median(centre), np.median(rot)))
    (tight_c, tight_r), (own_c, own_r) = errors
    assert tight_c > 0.008 and tight_r > 3.0, errors  # measured 11-15 mm, 3.7 deg
    assert own_c < 0.35 * tight_c and own_r < 0.3 * tight_r, errors  # measured 2.8-3.3 mm, 0.9 deg
    with pytest.raises(InputError, match="prior_sigmas"):
        dataclasses.replace(problem, prior_sigmas=np.ones((23, 2)))


def test_problem_validation_names_the_field(circle, tags):
    _, problem = _setup(circle, tags)
    with pytest.raises(InputError, match="obs_point"):
        dataclasses.replace(problem, obs_point=problem.obs_point + 10_000)
    with pytest.raises(InputError, match="obs_px"):
        dataclasses.replace(problem, obs_px=problem.obs_px.astype(np.float32))
    with pytest.raises(InputError, match="robust_loss"):
        BundleConfig(robust_loss="tukey")
    with pytest.raises(InputError, match="linear_solver"):
        BundleConfig(linear_solver="qr")
    with pytest.raises(InputError, match="ordering"):
        BundleConfig(ordering="amd")
    with pytest.raises(InputError, match="inlier_gate_sigmas"):
        BundleConfig(inlier_gate_sigmas=-1.0)
    with pytest.raises(InputError, match="hand-eye"):
        bundle_adjust(dataclasses.replace(problem, prior_world_T_cams=(None,) * 24), BundleConfig(hand_eye=True))
    assert isinstance(problem, BundleProblem)
