"""The data of a bundle adjustment: its settings, the problem (initial state and measurements),
and what it returns, as frozen dataclasses shared by the factor building and the optimisation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from reconstruct.errors import InputError
from rig.core.camera import Intrinsics

LINEAR_SOLVERS = ("sequential_cholesky", "multifrontal_cholesky", "sequential_qr", "multifrontal_qr")
ORDERINGS = ("schur", "schur_colamd", "colamd", "metis")


@dataclass(frozen=True, slots=True)
class BundleConfig:
    """Bundle adjustment settings.

    robust_threshold: M-estimator constant k in whitened units (multiples of pixel_sigma_px).
    prior_*: sigmas of the pose-tag priors (also used for the hand-eye tag factors).
    gauge_*: sigmas of the gauge factors used when fewer than two cameras carry tags.
    max_reprojection_error_px / min_measurements: the post-optimisation filter.
    inlier_gate_sigmas: when > 0, that filter's gate is also at most this many robust sigmas of
        the final errors (`robust_sigma_px`): observations in the tail that Gaussian pixel noise
        of the measured spread cannot explain (3 sigmas keep 98.9 % of such noise) are dropped.
        Used by the pose-prior back end's gated round (`PriorBackEndConfig.final_gate_sigmas`);
        0 = the fixed gate only.
    calibrate: estimate a shared (f, k1) in the graph. hand_eye: estimate a shared tag_T_cam.
    linear_solver: GTSAM's elimination for each Levenberg-Marquardt step: "sequential_cholesky"
        (a Bayes net) is faster than "multifrontal_cholesky" (a Bayes tree) for the same result
        (bench/RESULTS.md); the QR variants factor the Jacobian instead of the normal equations.
    ordering: GTSAM's elimination order (`bundle_factors.elimination_ordering`): "schur"
        (landmarks, then cameras in index order), "schur_colamd" (landmarks, then the cameras in
        COLAMD's order), or GTSAM's own "colamd" / "metis" over all variables.
    lambda_initial: Levenberg-Marquardt's first damping (GTSAM's default 1e-5). A problem that
        starts next to its optimum converges in fewer iterations from a smaller one, where the
        first steps are Gauss-Newton's (`PriorBackEndConfig.polish_lambda_initial`).
    """

    pixel_sigma_px: float = 1.0
    robust_loss: Literal["huber", "cauchy", "none"] = "huber"
    robust_threshold: float = 2.0
    prior_position_sigma_m: float = 0.005
    prior_rotation_sigma_deg: float = 0.5
    gauge_position_sigma_m: float = 1e-6
    gauge_rotation_sigma_deg: float = 1e-5
    gauge_distance_sigma_rel: float = 1e-6
    max_iterations: int = 100
    relative_error_tol: float = 1e-5
    absolute_error_tol: float = 1e-9
    max_reprojection_error_px: float = 3.0
    min_measurements: int = 2
    inlier_gate_sigmas: float = 0.0
    calibrate: bool = False
    focal_prior_sigma_rel: float = 0.2
    k1_prior_sigma: float = 0.2
    hand_eye: bool = False
    hand_eye_prior_position_sigma_m: float = 0.05
    hand_eye_prior_rotation_sigma_deg: float = 10.0
    linear_solver: Literal["sequential_cholesky", "multifrontal_cholesky", "sequential_qr",
                           "multifrontal_qr"] = "sequential_cholesky"
    ordering: Literal["schur", "schur_colamd", "colamd", "metis"] = "schur"
    lambda_initial: float = 1e-5

    def __post_init__(self) -> None:
        for name in ("pixel_sigma_px", "robust_threshold", "prior_position_sigma_m", "prior_rotation_sigma_deg",
                     "gauge_position_sigma_m", "gauge_rotation_sigma_deg", "gauge_distance_sigma_rel",
                     "max_reprojection_error_px", "focal_prior_sigma_rel", "k1_prior_sigma",
                     "hand_eye_prior_position_sigma_m", "hand_eye_prior_rotation_sigma_deg", "lambda_initial"):
            if not getattr(self, name) > 0:
                raise InputError(f"BundleConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.robust_loss not in ("huber", "cauchy", "none"):
            raise InputError(f"BundleConfig.robust_loss must be huber, cauchy or none, got {self.robust_loss!r}")
        if self.linear_solver not in LINEAR_SOLVERS:
            raise InputError(f"BundleConfig.linear_solver must be one of {', '.join(LINEAR_SOLVERS)}, "
                             f"got {self.linear_solver!r}")
        if self.ordering not in ORDERINGS:
            raise InputError(f"BundleConfig.ordering must be one of {', '.join(ORDERINGS)}, got {self.ordering!r}")
        if not self.inlier_gate_sigmas >= 0:
            raise InputError(f"BundleConfig.inlier_gate_sigmas must be >= 0, got {self.inlier_gate_sigmas}")
        if self.max_iterations < 1 or self.min_measurements < 1:
            raise InputError(f"BundleConfig: max_iterations ({self.max_iterations}) and min_measurements "
                             f"({self.min_measurements}) must be >= 1")


@dataclass(frozen=True, slots=True)
class BundleProblem:
    """Initial state and measurements of a bundle adjustment.

    intrinsics: N cameras' Intrinsics. world_T_cams: (N, 4, 4) float64 initial poses.
    prior_world_T_cams: N entries, (4, 4) tag or None (the tag is world_T_tag when hand-eye is on).
    points_world: (P, 3) float64 initial landmarks. obs_cam (M,) int64, obs_point (M,) int64,
    obs_px (M, 2) float64 raw (distorted, as detected) pixels.
    gauge_cameras: the two cameras used for the gauge when fewer than two carry tags.
    initial_tag_T_cam: (4, 4) start of the hand-eye mount (identity when None).
    camera_images, obs_feature: optional bookkeeping (N,) / (M,) int64 image index per camera and
    feature index per observation, used by `landmarks_after_bundle`.
    prior_sigmas: (N, 2) float64 per-camera tag sigmas (position m, rotation deg) replacing the
    config's, or None.
    """

    intrinsics: tuple[Intrinsics, ...]
    world_T_cams: np.ndarray
    prior_world_T_cams: tuple[np.ndarray | None, ...]
    points_world: np.ndarray
    obs_cam: np.ndarray
    obs_point: np.ndarray
    obs_px: np.ndarray
    gauge_cameras: tuple[int, int] = (0, 1)
    initial_tag_T_cam: np.ndarray | None = None
    camera_images: np.ndarray | None = None
    obs_feature: np.ndarray | None = None
    prior_sigmas: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.intrinsics)
        m = self.obs_cam.shape[0] if isinstance(self.obs_cam, np.ndarray) else -1
        for name, arr, shape, dtype in (("world_T_cams", self.world_T_cams, (n, 4, 4), np.float64),
                                        ("points_world", self.points_world, (None, 3), np.float64),
                                        ("obs_cam", self.obs_cam, (m,), np.int64),
                                        ("obs_point", self.obs_point, (m,), np.int64),
                                        ("obs_px", self.obs_px, (m, 2), np.float64)):
            if not isinstance(arr, np.ndarray) or arr.dtype != dtype or arr.ndim != len(shape) or any(
                    s is not None and s != a for s, a in zip(shape, arr.shape)):
                raise InputError(f"BundleProblem.{name} must be a {np.dtype(dtype)} array of shape {shape}, got "
                                 f"{getattr(arr, 'dtype', type(arr).__name__)} {getattr(arr, 'shape', '')}")
        if len(self.prior_world_T_cams) != n:
            raise InputError(f"BundleProblem: {len(self.prior_world_T_cams)} priors for {n} cameras")
        if self.prior_sigmas is not None and (not isinstance(self.prior_sigmas, np.ndarray)
                                              or self.prior_sigmas.shape != (n, 2) or not np.all(self.prior_sigmas > 0)):
            raise InputError(f"BundleProblem.prior_sigmas must be an (N={n}, 2) array of sigmas > 0, got "
                             f"{getattr(self.prior_sigmas, 'shape', type(self.prior_sigmas).__name__)}")
        if m and (self.obs_cam.min() < 0 or self.obs_cam.max() >= n):
            raise InputError(f"BundleProblem.obs_cam out of range [0, {n}): {self.obs_cam.min()}..{self.obs_cam.max()}")
        p = self.points_world.shape[0]
        if m and (self.obs_point.min() < 0 or self.obs_point.max() >= p):
            raise InputError(f"BundleProblem.obs_point out of range [0, {p}): {self.obs_point.min()}..{self.obs_point.max()}")
        g0, g1 = self.gauge_cameras
        if not (0 <= g0 < n and 0 <= g1 < n and g0 != g1) and n >= 2:
            raise InputError(f"BundleProblem.gauge_cameras {self.gauge_cameras} invalid for {n} cameras")


@dataclass(frozen=True, slots=True)
class BundleReport:
    """What the optimisation did. Errors are RMSE in pixels over observations (initial: all of
    them; final_rmse_px: the inliers kept by the post filter; final_rmse_all_px: all).
    robust_sigma_px: `robust_sigma_px` of the final errors; inlier_gate_px: the post filter's gate.
    iterations: Levenberg-Marquardt iterations; lap_times_s: wall seconds of "build" (graph and
    initial errors), "optimize" (the iterations) and "filter" (and "cover", "refine" of
    `reconstruct.covered_bundle`). points_refined_fixed_cameras: landmarks outside the graph,
    refined afterwards with its cameras held fixed (0 = every landmark was in the graph)."""

    num_cameras: int
    num_points: int
    num_observations: int
    num_priors: int
    gauge: str
    initial_rmse_px: float
    final_rmse_px: float
    final_rmse_all_px: float
    initial_graph_error: float
    final_graph_error: float
    iterations: int
    observations_removed: int
    points_removed: int
    inlier_gate_px: float
    robust_sigma_px: float
    focal_px: float | None
    k1: float | None
    hand_eye_translation_mm: float | None
    hand_eye_rotation_deg: float | None
    lap_times_s: dict[str, float] = field(default_factory=dict)
    points_refined_fixed_cameras: int = 0

    @property
    def seconds_per_iteration(self) -> float | None:
        """Wall seconds of the optimisation per Levenberg-Marquardt iteration (None before any)."""
        optimize_s = self.lap_times_s.get("optimize")
        return None if optimize_s is None or self.iterations < 1 else optimize_s / self.iterations


@dataclass(frozen=True, slots=True)
class BundleResult:
    """Optimised state. world_T_cams (N, 4, 4); points_world (P, 3) (all points, see point_kept);
    point_kept (P,) bool; observation_inlier (M,) bool; intrinsics (N,) (updated when
    calibrating: fx = fy = f, dist = (k1, k2, 0, 0, 0)); tag_T_cam (4, 4) or None."""

    world_T_cams: np.ndarray
    points_world: np.ndarray
    point_kept: np.ndarray
    observation_inlier: np.ndarray
    intrinsics: tuple[Intrinsics, ...]
    tag_T_cam: np.ndarray | None
    report: BundleReport
