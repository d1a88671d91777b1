"""Bundle adjustment: Levenberg-Marquardt over the factor graph of `reconstruct.bundle_factors`,
then a filter of the observations by reprojection error, so that the caller gets refined poses
and landmarks without the observations the optimum cannot explain.

The filter's gate is fixed (`max_reprojection_error_px`), optionally tightened to a multiple of
the residuals' robust sigma (`robust_sigma_px`); landmarks left with fewer than
`min_measurements` inlier observations are dropped. `problem_from_landmarks` and
`landmarks_after_bundle` convert between the pipeline's `Landmarks` and a `BundleProblem`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K as KEY_K
from gtsam.symbol_shorthand import L as KEY_L
from gtsam.symbol_shorthand import M as KEY_M
from gtsam.symbol_shorthand import X as KEY_X

from reconstruct.bundle_factors import build_graph, elimination_ordering
from reconstruct.bundle_types import BundleConfig, BundleProblem, BundleReport, BundleResult
from reconstruct.errors import InputError
from reconstruct.projection import project_observations
from reconstruct.types import Features, Landmarks, stack_observations, tracks_from_rows
from rig.core.camera import Intrinsics
from rig.core.geometry import invert_transform, rotation_angle_deg

logger = logging.getLogger(__name__)

__all__ = ["BundleConfig", "BundleProblem", "BundleReport", "BundleResult", "IterationCallback", "bundle_adjust",
           "landmarks_after_bundle", "observation_filter", "problem_from_landmarks", "reprojection_errors",
           "rmse_px", "robust_sigma_px"]

ERROR_CHUNK = 1 << 16  # observations per chunk of `reprojection_errors`
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))  # median of |n| for n ~ N(0, I_2)

#: `(iteration, graph error after it, seconds since the optimisation started)`, after every
#: Levenberg-Marquardt iteration.
IterationCallback = Callable[[int, float, float], None]


def reprojection_errors(poses: np.ndarray, points: np.ndarray, obs_cam, obs_point, obs_meas,
                        K_per_cam: np.ndarray, radial: np.ndarray | None) -> np.ndarray:
    """(M,) pixel errors; inf for points behind the camera. K_per_cam: (N, 3, 3); radial (2,).
    Computed in chunks of `ERROR_CHUNK` observations, so that its gathered per-observation
    rotations stay small beside the problem."""
    cam_T_world = np.array([invert_transform(T) for T in poses]).reshape(-1, 4, 4)
    out = np.empty(len(obs_cam))
    for s in range(0, len(obs_cam), ERROR_CHUNK):
        c = obs_cam[s:s + ERROR_CHUNK]
        with np.errstate(divide="ignore", invalid="ignore"):
            px, _, _, front = project_observations(cam_T_world[c, :3, :3], cam_T_world[c, :3, 3], K_per_cam[c],
                                                   points[obs_point[s:s + ERROR_CHUNK]], 0.0, radial)
            err = np.linalg.norm(px - obs_meas[s:s + ERROR_CHUNK], axis=1)
        out[s:s + ERROR_CHUNK] = np.where(front & np.isfinite(err), err, np.inf)
    return out


def robust_sigma_px(errors_px: np.ndarray) -> float:
    """Per-axis sigma of isotropic Gaussian pixel noise from (M,) reprojection error norms (inf
    = behind the camera, ignored): their median / sqrt(2 ln 2), the median of the Rayleigh
    distribution such noise gives, so a heavy tail of bad observations does not inflate it.
    inf when no error is finite."""
    fin = errors_px[np.isfinite(errors_px)]
    return float(np.median(fin)) / RAYLEIGH_MEDIAN if fin.size else float("inf")


def observation_filter(errors_px: np.ndarray, obs_point: np.ndarray, num_points: int,
                       config: BundleConfig) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The post-optimisation filter (module docstring) of (M,) reprojection errors of the
    observations of `obs_point` (M,): (M,) inlier mask, (P,) kept points, the gate (px) and
    the errors' robust sigma (px)."""
    gate = config.max_reprojection_error_px
    sigma = robust_sigma_px(errors_px)
    if config.inlier_gate_sigmas > 0:
        gate = min(gate, config.inlier_gate_sigmas * sigma)
    inlier = errors_px <= gate
    point_kept = np.bincount(obs_point[inlier], minlength=num_points) >= config.min_measurements
    inlier &= point_kept[obs_point]
    return inlier, point_kept, float(gate), sigma


def rmse_px(err: np.ndarray) -> float:
    """Root mean square of the finite (M,) errors (NaN when none is)."""
    fin = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(fin**2))) if fin.size else float("nan")


def bundle_adjust(problem: BundleProblem, config: BundleConfig = BundleConfig(),
                  on_iteration: IterationCallback | None = None) -> BundleResult:
    """Optimise poses and landmarks (and optionally (f, k1) and the hand-eye mount); see module doc.
    `on_iteration` hears of every iteration as it ends (GTSAM's iteration hook)."""
    t0 = time.perf_counter()
    n = len(problem.intrinsics)
    num_points = problem.points_world.shape[0]
    tags = [i for i, T in enumerate(problem.prior_world_T_cams) if T is not None]
    if n < 2 and not tags:
        raise InputError(f"bundle adjustment needs at least 2 cameras or a pose tag, got {n} cameras")
    if config.hand_eye and len(tags) < 2:
        raise InputError(f"hand-eye estimation needs pose tags on at least 2 cameras, got {len(tags)}")

    built = build_graph(problem, config, tags)
    graph, values, meas, shared, f0 = built.graph, built.values, built.measurements_px, built.calibration, built.focal0_px

    K_per_cam = np.array([intr.K for intr in problem.intrinsics]) if n else np.zeros((0, 3, 3))
    radial0 = None
    if config.calibrate:
        K_per_cam = np.repeat(np.array([[f0, 0, shared.K[0, 2]], [0, f0, shared.K[1, 2]], [0, 0, 1.0]])[None], n, 0)
        radial0 = shared.dist[:2].copy()
    args = (problem.obs_cam, problem.obs_point, meas)
    err0 = reprojection_errors(problem.world_T_cams, problem.points_world, *args, K_per_cam, radial0)
    t_build = time.perf_counter()

    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.max_iterations)
    params.setRelativeErrorTol(config.relative_error_tol)
    params.setAbsoluteErrorTol(config.absolute_error_tol)
    params.setDiagonalDamping(True)  # damping scaled to the Hessian (pixel Jacobians are ~1e3/m)
    # Nielsen's lambda update (as Ceres): with the fixed factor of 10 lambda swings down after
    # every accepted step and the next one is rejected, two linear solves per iteration
    params.setUseFixedLambdaFactor(False)
    params.setlambdaUpperBound(1e12)
    params.setlambdaInitial(config.lambda_initial)
    params.setLinearSolverType(config.linear_solver.upper())
    params.setOrdering(elimination_ordering(graph, n, num_points, config))
    t_start = time.perf_counter()
    # Python runs after every iteration even when nobody watches, so a Ctrl-C (KeyboardInterrupt)
    # ends the optimisation there instead of after the last iteration.
    params.iterationHook = (lambda k, _before, after: None) if on_iteration is None else \
        (lambda k, _before, after: on_iteration(int(k), float(after), time.perf_counter() - t_start))
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    initial_graph_error = float(graph.error(values))
    result = optimizer.optimize()
    t_opt = time.perf_counter()

    poses = np.array([result.atPose3(KEY_X(i)).matrix() for i in range(n)])
    points = np.array([result.atPoint3(KEY_L(j)) for j in range(num_points)]).reshape(num_points, 3)
    intrinsics_out = tuple(problem.intrinsics)
    focal = k1 = None
    radial = None
    if config.calibrate:
        cal = result.atCal3Bundler(KEY_K(0))
        focal, k1 = float(cal.fx()), float(cal.k1())
        radial = np.array([k1, float(cal.k2())])
        Kn = np.array([[focal, 0, shared.K[0, 2]], [0, focal, shared.K[1, 2]], [0, 0, 1.0]])
        K_per_cam = np.repeat(Kn[None], n, 0)
        intrinsics_out = tuple(Intrinsics(Kn.copy(), np.array([k1, radial[1], 0, 0, 0]), it.width_px, it.height_px)
                               for it in problem.intrinsics)
    tag_T_cam = he_t = he_r = None
    if config.hand_eye:
        tag_T_cam = result.atPose3(KEY_M(0)).matrix()
        he_t = float(np.linalg.norm(tag_T_cam[:3, 3]) * 1000.0)
        he_r = rotation_angle_deg(np.eye(3), tag_T_cam[:3, :3])

    err = reprojection_errors(poses, points, *args, K_per_cam, radial)
    inlier, point_kept, gate, sigma = observation_filter(err, problem.obs_point, num_points, config)
    t_end = time.perf_counter()
    report = BundleReport(
        num_cameras=n, num_points=num_points, num_observations=int(err.size), num_priors=len(tags), gauge=built.gauge,
        initial_rmse_px=rmse_px(err0), final_rmse_px=rmse_px(err[inlier]), final_rmse_all_px=rmse_px(err),
        initial_graph_error=initial_graph_error, final_graph_error=float(graph.error(result)),
        iterations=int(optimizer.iterations()), observations_removed=int((~inlier).sum()),
        points_removed=int((~point_kept).sum()), inlier_gate_px=float(gate), robust_sigma_px=sigma,
        focal_px=focal, k1=k1,
        hand_eye_translation_mm=he_t, hand_eye_rotation_deg=he_r,
        lap_times_s={"build": t_build - t0, "optimize": t_opt - t_build, "filter": t_end - t_opt})
    logger.info("bundle: %d cameras, %d points, %d obs; rmse %.3f -> %.3f px in %d iterations (%.2f s, %.3f s per "
                "iteration); removed %d obs, %d points", n, num_points, err.size, report.initial_rmse_px,
                report.final_rmse_px, report.iterations, t_opt - t_build, report.seconds_per_iteration or 0.0,
                report.observations_removed, report.points_removed)
    return BundleResult(poses, points, point_kept, inlier, intrinsics_out, tag_T_cam, report)

def problem_from_landmarks(
    landmarks: Landmarks,
    features: Sequence[Features],
    intrinsics: Sequence[Intrinsics],
    world_T_cams: Sequence[np.ndarray | None],
    prior_world_T_cams: Sequence[np.ndarray | None] | None = None,
    gauge_images: tuple[int, int] | None = None,
    prior_sigmas: np.ndarray | None = None,
) -> BundleProblem:
    """BundleProblem over the posed images (world_T_cams[i] not None), observations from the
    landmarks' tracks (observations in unposed images are skipped). `gauge_images` are image
    indices (default: the first two posed images); `prior_sigmas` (images, 2) per-image tag
    sigmas (position m, rotation deg). Bookkeeping fields are filled."""
    images = [i for i, T in enumerate(world_T_cams) if T is not None]
    cam_of_image = np.full(len(world_T_cams), -1, dtype=np.int64)
    cam_of_image[images] = np.arange(len(images))
    priors = prior_world_T_cams if prior_world_T_cams is not None else [None] * len(world_T_cams)
    obs, point_of_obs = stack_observations(landmarks.tracks)
    keep = cam_of_image[obs[:, 0]] >= 0
    obs_cam, obs_feat, obs_point = cam_of_image[obs[keep, 0]], obs[keep, 1], point_of_obs[keep]
    img = np.asarray(images, dtype=np.int64)
    # every posed image's keypoints in one array, so the observations' pixels are one gather
    start = np.zeros(len(img) + 1, np.int64)
    start[1:] = np.cumsum([features[i].points_px.shape[0] for i in img])
    all_px = np.concatenate([features[i].points_px for i in img]).reshape(-1, 2) if len(img) else np.zeros((0, 2))
    bad = (obs_feat < 0) | (obs_feat >= np.diff(start)[obs_cam])
    if bad.any():
        m = int(np.flatnonzero(bad)[0])
        raise InputError(f"landmark {int(obs_point[m])} observes feature {int(obs_feat[m])} of image "
                         f"{int(img[obs_cam[m]])}, which has {int(np.diff(start)[obs_cam[m]])} features")
    obs_px = all_px[start[obs_cam] + obs_feat]
    gauge = (0, 1) if gauge_images is None else (int(cam_of_image[gauge_images[0]]), int(cam_of_image[gauge_images[1]]))
    if min(gauge) < 0:
        raise InputError(f"gauge images {gauge_images} are not both posed")
    return BundleProblem(
        intrinsics=tuple(intrinsics[i] for i in images),
        world_T_cams=np.array([world_T_cams[i] for i in images], dtype=np.float64).reshape(-1, 4, 4),
        prior_world_T_cams=tuple(priors[i] for i in images),
        points_world=landmarks.points_world.copy(), obs_cam=obs_cam, obs_point=obs_point,
        obs_px=obs_px.astype(np.float64), gauge_cameras=gauge, camera_images=img, obs_feature=obs_feat,
        prior_sigmas=None if prior_sigmas is None else np.asarray(prior_sigmas, dtype=np.float64)[img])


def landmarks_after_bundle(landmarks: Landmarks, problem: BundleProblem, result: BundleResult) -> Landmarks:
    """Landmarks with optimised positions, only kept points, tracks holding only inlier
    observations (plus any observations in images that were not part of the problem are dropped).
    Needs a problem built by `problem_from_landmarks` (bookkeeping fields set)."""
    return bundled_landmarks(landmarks.colors_rgb, problem, result)


def bundled_landmarks(colors_rgb: np.ndarray, problem: BundleProblem, result: BundleResult) -> Landmarks:
    """`landmarks_after_bundle` from the landmarks' (P, 3) uint8 colours alone: the problem's
    bookkeeping carries the observations, so a caller can free the landmarks' tracks before the
    adjustment."""
    if problem.camera_images is None or problem.obs_feature is None:
        raise InputError("landmarks_after_bundle needs a problem with camera_images and obs_feature (use problem_from_landmarks)")
    keep = np.flatnonzero(result.point_kept)
    sel = result.observation_inlier
    img = problem.camera_images[problem.obs_cam[sel]]
    feat = problem.obs_feature[sel]
    pt = problem.obs_point[sel]
    order = np.lexsort((img, pt))
    img, feat, pt = img[order], feat[order], pt[order]
    bounds = np.searchsorted(pt, np.r_[keep, keep + 1] if keep.size else np.zeros(0, np.int64))
    starts, ends = bounds[: keep.size], bounds[keep.size:]
    tracks = tracks_from_rows(np.column_stack([img, feat]), starts, ends)
    return Landmarks(np.ascontiguousarray(result.points_world[keep]), colors_rgb[keep].copy(), tracks)
