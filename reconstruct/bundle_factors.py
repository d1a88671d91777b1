"""The GTSAM factor graph of a bundle adjustment (the first paper, section 4.2), built from a
`BundleProblem` and its `BundleConfig`.

Variables: one Pose3 `x_i` (world_T_cam) per camera, one Point3 `l_j` per landmark, optionally a
shared Cal3Bundler `k_0` (calibration in the graph) and a shared Pose3 `m_0` (hand-eye mount
`tag_T_cam`).

Factors:
- Projection factors with robust noise (Huber or Cauchy on an isotropic `pixel_sigma_px` model).
  Known intrinsics: observations are undistorted to the ideal pinhole K first
  (cv2.undistortPoints with P=K) and `GenericProjectionFactorCal3_S2` is used. Calibration:
  raw pixels with `GeneralSFMFactor2Cal3Bundler`; GTSAM 4.3's Cal3Bundler projects
  u = u0 + f * g(r) * x with g = 1 + k1 r^2 + k2 r^4 (normalised r, the OpenCV radial model for
  fx = fy), its manifold is (f, k1, k2) and (u0, v0) stay fixed at the given principal point.
  k2 is pinned by a tight prior; f gets a weak prior `focal_prior_sigma_rel * f0`.
- Pose priors on every camera with a tag (`prior_world_T_cams[i]`), sigmas `prior_rotation_sigma_deg`
  and `prior_position_sigma_m`, or the camera's own (`BundleProblem.prior_sigmas`: a tag from a
  model states its pose's uncertainty) (GTSAM's Pose3 tangent order: rotation, then translation). With
  `hand_eye`, the tag is world_T_tag and the prior becomes a custom factor on (x_i, m_0) with
  error Log(world_T_tag^-1 * x_i * m_0^-1), plus a weak prior on m_0 at its initial value.
- Gauge when there are fewer than two tags: camera `gauge_cameras[0]` is fixed by a tight prior
  at its initial pose (when it has no tag) and the scale by a tight range factor holding the
  initial distance between the two gauge cameras.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K as KEY_K
from gtsam.symbol_shorthand import L as KEY_L
from gtsam.symbol_shorthand import M as KEY_M
from gtsam.symbol_shorthand import X as KEY_X

from reconstruct.bundle_types import BundleConfig, BundleProblem
from reconstruct.errors import InputError
from rig.core.camera import Intrinsics
from rig.core.geometry import undistorted_pixels

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class BundleGraph:
    """A built graph and its initial values. measurements_px: (M, 2) observations in the
    model's pixel convention (undistorted to K, or raw when calibrating); calibration: the
    shared camera when calibrating (f0 = its mean focal), else None; num_tags: cameras with a
    pose prior; gauge: how the gauge was fixed."""

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    measurements_px: np.ndarray
    calibration: Intrinsics | None
    focal0_px: float | None
    num_tags: int
    gauge: str


def _pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(T[:3, :3]), T[:3, 3].copy())


def _pose_sigmas(rotation_deg: float, position_m: float) -> gtsam.noiseModel.Diagonal:
    return gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, np.radians(rotation_deg)), np.full(3, position_m)])


def _stacked(noises: Sequence[gtsam.noiseModel.Diagonal]) -> gtsam.noiseModel.Diagonal:
    """The diagonal noise model of the stacked errors that each have their own of `noises`."""
    return gtsam.noiseModel.Diagonal.Sigmas(np.concatenate([n.sigmas() for n in noises]))


def _pixel_noise(config: BundleConfig):
    base = gtsam.noiseModel.Isotropic.Sigma(2, config.pixel_sigma_px)
    if config.robust_loss == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(config.robust_threshold), base)
    if config.robust_loss == "cauchy":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(config.robust_threshold), base)
    return base


def _tag_errors(world_T_tag_invs: Sequence[gtsam.Pose3], this: gtsam.CustomFactor, values: gtsam.Values,
                H) -> np.ndarray:
    """Hand-eye tag factor of all tagged cameras at once (keys x_1 .. x_n, then m): the stacked
    (6n,) errors e_i = Log(world_T_tag_i^-1 * world_T_cam_i * tag_T_cam^-1).

    Right perturbations x_i -> x_i Exp(a), m -> m Exp(b) give E_i -> E_i Exp(Ad_m a) and
    E_i Exp(-Ad_m b). One factor rather than one per camera, because every call into a Python
    factor costs time that grows with the number of variables (bench/RESULTS.md); the errors are
    Gaussian, so the stacked factor is the same cost function.
    """
    keys = this.keys()
    mount = values.atPose3(keys[-1])
    mount_inv = mount.inverse()
    n = len(world_T_tag_invs)
    e = np.empty(6 * n)
    if H is not None:
        Ad = mount.AdjointMap()
        H_m = np.zeros((6 * n, 6), order="F")
    for i, tag_inv in enumerate(world_T_tag_invs):
        E = tag_inv.compose(values.atPose3(keys[i])).compose(mount_inv)
        if H is None:
            e[6 * i:6 * i + 6] = gtsam.Pose3.Logmap(E)
            continue
        H_log = np.zeros((6, 6), order="F")
        e[6 * i:6 * i + 6] = gtsam.Pose3.Logmap(E, H_log)
        J = H_log @ Ad
        H_i = np.zeros((6 * n, 6), order="F")
        H_i[6 * i:6 * i + 6] = J
        H[i] = H_i
        H_m[6 * i:6 * i + 6] = -J
    if H is not None:
        H[n] = H_m
    return e


def elimination_ordering(graph: gtsam.NonlinearFactorGraph, num_cameras: int, num_points: int,
                         config: BundleConfig) -> gtsam.Ordering:
    """GTSAM's elimination order for `config.ordering`. "schur": landmarks, cameras, then the
    shared calibration and mount: each landmark only touches its cameras, so eliminating them
    first leaves the reduced camera system (the Schur complement), faster per iteration than
    COLAMD (bench/RESULTS.md). "schur_colamd": the landmarks first, the rest in COLAMD's order
    (fill-reducing on the reduced camera system); "colamd" / "metis": GTSAM's orderings."""
    if config.ordering == "colamd":
        return gtsam.Ordering.ColamdNonlinearFactorGraph(graph)
    if config.ordering == "metis":
        return gtsam.Ordering.MetisNonlinearFactorGraph(graph)
    last = [KEY_X(i) for i in range(num_cameras)] + ([KEY_K(0)] if config.calibrate else []) + \
        ([KEY_M(0)] if config.hand_eye else [])
    if config.ordering == "schur_colamd":
        return gtsam.Ordering.ColamdConstrainedLastNonlinearFactorGraph(graph, last)
    ordering = gtsam.Ordering()
    for j in range(num_points):
        ordering.push_back(KEY_L(j))
    for key in last:
        ordering.push_back(key)
    return ordering


def pinhole_measurements(obs_px: np.ndarray, obs_cam: np.ndarray, intrinsics: Sequence[Intrinsics]) -> np.ndarray:
    """(M, 2) raw pixels -> pixels of each camera's ideal pinhole K (its distortion removed)."""
    out = np.array(obs_px, dtype=np.float64, copy=True)
    order = np.argsort(obs_cam, kind="stable")
    bounds = np.searchsorted(obs_cam[order], np.arange(len(intrinsics) + 1))
    for i, intr in enumerate(intrinsics):
        sel = order[bounds[i]:bounds[i + 1]]
        if sel.size:
            out[sel] = undistorted_pixels(obs_px[sel], intr.K, intr.dist)
    return out


def _common_calibration(intrinsics: Sequence[Intrinsics]) -> Intrinsics:
    """The one camera all cameras share (calibration in the graph estimates one (f, k1))."""
    ref = intrinsics[0]
    for i, intr in enumerate(intrinsics):
        if not (np.allclose(intr.K, ref.K) and np.allclose(intr.dist, ref.dist)):
            raise InputError(f"calibration in the graph needs one shared camera; camera {i} has K {intr.K.tolist()} "
                             f"dist {intr.dist.tolist()}, camera 0 has K {ref.K.tolist()} dist {ref.dist.tolist()}")
    if np.any(ref.dist[2:] != 0):
        logger.warning("calibration: tangential/k3 terms %s are ignored by the Cal3Bundler model", ref.dist[2:].tolist())
    return ref


def build_graph(problem: BundleProblem, config: BundleConfig, tags: Sequence[int]) -> BundleGraph:
    """The factor graph and initial values of `problem` (module docstring); `tags` are the
    cameras with a pose prior."""
    n = len(problem.intrinsics)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for i in range(n):
        values.insert(KEY_X(i), _pose3(problem.world_T_cams[i]))
    point_keys = [KEY_L(j) for j in range(problem.points_world.shape[0])]
    for key, point in zip(point_keys, problem.points_world):
        values.insert(key, point.copy())
    # per observation: its camera's key and its landmark's key (one Python int each, looked up once)
    camera_keys = [KEY_X(i) for i in range(n)]
    obs_cam = problem.obs_cam.tolist()
    obs_point_keys = [point_keys[j] for j in problem.obs_point.tolist()]

    # measurements in the model's pixel convention
    pixel_noise = _pixel_noise(config)
    shared, f0 = None, None
    if config.calibrate:
        shared = _common_calibration(problem.intrinsics)
        f0 = 0.5 * (shared.K[0, 0] + shared.K[1, 1])
        cal = gtsam.Cal3Bundler(f0, float(shared.dist[0]), float(shared.dist[1]), shared.K[0, 2], shared.K[1, 2])
        values.insert(KEY_K(0), cal)
        graph.add(gtsam.PriorFactorCal3Bundler(KEY_K(0), cal, gtsam.noiseModel.Diagonal.Sigmas(
            np.array([config.focal_prior_sigma_rel * f0, config.k1_prior_sigma, 1e-8]))))
        meas = problem.obs_px
        key_k = KEY_K(0)
        for uv, c, key_l in zip(meas, obs_cam, obs_point_keys):
            graph.add(gtsam.GeneralSFMFactor2Cal3Bundler(uv, pixel_noise, camera_keys[c], key_l, key_k))
    else:
        meas = pinhole_measurements(problem.obs_px, problem.obs_cam, problem.intrinsics)
        cals = []
        for intr in problem.intrinsics:
            Kc = intr.K
            cals.append(gtsam.Cal3_S2(Kc[0, 0], Kc[1, 1], Kc[0, 1], Kc[0, 2], Kc[1, 2]))
        for uv, c, key_l in zip(meas, obs_cam, obs_point_keys):
            graph.add(gtsam.GenericProjectionFactorCal3_S2(uv, pixel_noise, camera_keys[c], key_l, cals[c]))

    # priors, hand-eye, gauge
    sigmas = problem.prior_sigmas
    prior_noise = [_pose_sigmas(config.prior_rotation_sigma_deg, config.prior_position_sigma_m) if sigmas is None
                   else _pose_sigmas(sigmas[i, 1], sigmas[i, 0]) for i in tags]
    if config.hand_eye:
        mount0 = problem.initial_tag_T_cam if problem.initial_tag_T_cam is not None else np.eye(4)
        values.insert(KEY_M(0), _pose3(mount0))
        graph.add(gtsam.PriorFactorPose3(KEY_M(0), _pose3(mount0), _pose_sigmas(
            config.hand_eye_prior_rotation_sigma_deg, config.hand_eye_prior_position_sigma_m)))
        invs = [_pose3(problem.prior_world_T_cams[i]).inverse() for i in tags]
        graph.add(gtsam.CustomFactor(_stacked(prior_noise), [KEY_X(i) for i in tags] + [KEY_M(0)],
                                     partial(_tag_errors, invs)))
    else:
        for i, noise in zip(tags, prior_noise):
            graph.add(gtsam.PriorFactorPose3(KEY_X(i), _pose3(problem.prior_world_T_cams[i]), noise))
    gauge = "tags"
    if len(tags) < 2:
        g0, g1 = problem.gauge_cameras
        if g0 not in tags:
            graph.add(gtsam.PriorFactorPose3(KEY_X(g0), _pose3(problem.world_T_cams[g0]), _pose_sigmas(
                config.gauge_rotation_sigma_deg, config.gauge_position_sigma_m)))
        d0 = float(np.linalg.norm(problem.world_T_cams[g0][:3, 3] - problem.world_T_cams[g1][:3, 3]))
        if d0 <= 0:
            raise InputError(f"gauge cameras {g0} and {g1} share one centre; the scale gauge needs a baseline")
        graph.add(gtsam.RangeFactorPose3(KEY_X(g0), KEY_X(g1), d0, gtsam.noiseModel.Isotropic.Sigma(
            1, config.gauge_distance_sigma_rel * d0)))
        gauge = f"camera {g0} fixed, distance to camera {g1} = {d0:.6g}"
    return BundleGraph(graph, values, meas, shared, f0, len(tags), gauge)
