"""A bundle round over every landmark whose factor graph is bounded by the image count: the
cameras (and calibration, mount) are optimised by `bundle_adjust` on a well-spread subset of the
observations (`reconstruct.landmark_cover`), then every landmark is refined alone with those
cameras held fixed (`reconstruct.point_refine`) on all its observations, and the bundle's filter
(`observation_filter`) judges every observation.

GTSAM's memory grows with the observations in its graph (its linearised system and Bayes net
are about as large again), while a landmark's refinement with fixed cameras needs a few numbers
per observation: so the memory of a round is bounded by cameras * `per_camera` rather than by
the tracks. The cameras see fewer observations than in a whole-track round; the cover keeps
them spread over every image and links every co-visible camera pair, so the poses stay close
to the whole-track optimum (tests/reconstruct/test_covered_bundle.py).
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from reconstruct.bundle import (BundleConfig, BundleProblem, BundleResult, IterationCallback, rmse_px, bundle_adjust,
                                observation_filter, reprojection_errors)
from reconstruct.bundle_factors import pinhole_measurements
from reconstruct.landmark_cover import cover_observations
from reconstruct.point_refine import refine_points

logger = logging.getLogger(__name__)


def _point_errors(err: np.ndarray, obs_point: np.ndarray, num_points: int) -> np.ndarray:
    """(P,) mean finite error of each point's observations (inf when none is finite)."""
    fin = np.isfinite(err)
    total = np.bincount(obs_point[fin], err[fin], minlength=num_points)
    count = np.bincount(obs_point[fin], minlength=num_points)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.inf)


def subproblem(problem: BundleProblem, keep: np.ndarray) -> tuple[BundleProblem, np.ndarray]:
    """The problem over the (M,) `keep` observations of the landmarks keeping at least two of
    them, and (P',) those landmarks' indices in `problem`."""
    P = problem.points_world.shape[0]
    two = np.bincount(problem.obs_point[keep], minlength=P) >= 2
    keep = keep & two[problem.obs_point]
    points = np.flatnonzero(two)
    remap = np.full(P, -1, np.int64)
    remap[points] = np.arange(points.size)
    sub = replace(problem, points_world=problem.points_world[points], obs_cam=problem.obs_cam[keep],
                  obs_point=remap[problem.obs_point[keep]], obs_px=problem.obs_px[keep],
                  obs_feature=None if problem.obs_feature is None else problem.obs_feature[keep])
    return sub, points


def covered_bundle_adjust(problem: BundleProblem, config: BundleConfig, per_camera: int, min_per_camera: int,
                          on_iteration: IterationCallback | None = None) -> BundleResult:
    """The round of the module docstring on `problem`; a `BundleResult` over all its landmarks
    and observations (its report's points and observations are the graph's, its errors and
    removals all observations', `points_refined_fixed_cameras` the landmarks outside the graph).
    Huber and Cauchy losses are both refined with Huber's weights at `robust_threshold`."""
    t0 = time.perf_counter()
    P = problem.points_world.shape[0]
    K0 = np.array([it.K for it in problem.intrinsics]).reshape(-1, 3, 3)
    meas0 = pinhole_measurements(problem.obs_px, problem.obs_cam, problem.intrinsics)
    err0 = reprojection_errors(problem.world_T_cams, problem.points_world, problem.obs_cam, problem.obs_point,
                               meas0, K0, None)
    size = np.array([[it.width_px, it.height_px] for it in problem.intrinsics], dtype=np.float64).reshape(-1, 2)
    keep = cover_observations(problem.obs_cam, problem.obs_point, problem.obs_px, size, P,
                              _point_errors(err0, problem.obs_point, P), per_camera, min_per_camera)
    initial_rmse = rmse_px(err0)
    del meas0, err0  # freed before the graph is built
    sub, sub_points = subproblem(problem, keep)
    del keep
    t_cover = time.perf_counter()
    res = bundle_adjust(sub, config, on_iteration)
    t_bundle = time.perf_counter()

    K = np.array([it.K for it in res.intrinsics]).reshape(-1, 3, 3)
    meas = pinhole_measurements(problem.obs_px, problem.obs_cam, res.intrinsics)
    points = problem.points_world.copy()
    points[sub_points] = res.points_world
    huber_px = config.robust_threshold * config.pixel_sigma_px if config.robust_loss != "none" else np.inf
    points, iterations = refine_points(points, problem.obs_cam, problem.obs_point, meas, res.world_T_cams, K, huber_px)
    if config.calibrate:  # the bundle's own error model: raw pixels through the radial terms
        meas = problem.obs_px
    radial = res.intrinsics[0].dist[:2] if config.calibrate and res.intrinsics else None
    err = reprojection_errors(res.world_T_cams, points, problem.obs_cam, problem.obs_point, meas, K, radial)
    inlier, point_kept, gate, sigma = observation_filter(err, problem.obs_point, P, config)
    t_end = time.perf_counter()
    laps = {**res.report.lap_times_s, "cover": t_cover - t0, "refine": t_end - t_bundle}
    report = replace(res.report, initial_rmse_px=initial_rmse, final_rmse_px=rmse_px(err[inlier]),
                     final_rmse_all_px=rmse_px(err), observations_removed=int((~inlier).sum()),
                     points_removed=int((~point_kept).sum()), inlier_gate_px=gate, robust_sigma_px=sigma,
                     points_refined_fixed_cameras=P - int(sub_points.size), lap_times_s=laps)
    logger.info("covered bundle: %d of %d observations and %d of %d points in the graph, the other %d points "
                "refined with fixed cameras (%d iterations, %.2f s); rmse %.3f px over all, removed %d obs, %d points",
                sub.obs_cam.size, problem.obs_cam.size, sub_points.size, P, P - sub_points.size, iterations,
                t_end - t_bundle, report.final_rmse_px, report.observations_removed, report.points_removed)
    return BundleResult(res.world_T_cams, points, point_kept, inlier, res.intrinsics, res.tag_T_cam, report)
