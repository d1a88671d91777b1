"""Separating one plant from the rest of a reconstruction: the tray plane (RANSAC on the points
that are not green), then the points that are green (excess green, or an HSV hue band) AND above
the plane, cropped around the plant's known base, clustered (DBSCAN) and cleaned of isolated
outliers (distance to their k nearest neighbours).

The result is in the tray frame (`plane.tray_frame`): z is the height above the fitted tray.
Expected failures (too few points, no plane, no green points above it) are a `reason`, not an
exception.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from rig.analysis.cloud import Reconstruction
from rig.analysis.colour import excess_green, rgb_to_hsv
from rig.analysis.errors import AnalysisError
from rig.analysis.plane import Plane, PlaneConfig, fit_plane, robust_extent, tray_frame
from rig.core.geometry import transform_points

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SegmentConfig:
    """How plant points are told from the rest.

    colour: "exg" (ExG >= exg_min) or "hsv" (hue in hue_deg, saturation >= saturation_min,
        value >= value_min).
    min_height_m: plant points lie at least this far above the tray (metric clouds); for
        unitless clouds the plane's inlier threshold is used instead.
    crop_radius_m: horizontal radius around the plant's base kept (metric clouds with a known
        base); capped at half the distance to the nearest other plant of the bed.
    cluster_eps_m / cluster_eps_fraction: DBSCAN neighbourhood (metric / fraction of the green
        points' extent for unitless clouds); clusters under min_cluster_points are dropped.
    outlier_neighbours / outlier_mads: a point whose mean distance to its k nearest neighbours
        is more than `outlier_mads` scaled MADs above the median is an outlier.
    min_plant_points: fewer plant points than this is "no plant found".
    """

    colour: Literal["exg", "hsv"] = "exg"
    exg_min: float = 0.10
    hue_deg: tuple[float, float] = (60.0, 170.0)
    saturation_min: float = 0.15
    value_min: float = 0.08
    min_height_m: float = 0.003
    crop_radius_m: float = 0.30
    cluster_eps_m: float = 0.015
    cluster_eps_fraction: float = 0.05
    min_cluster_points: int = 10
    outlier_neighbours: int = 8
    outlier_mads: float = 3.0
    min_plant_points: int = 20
    plane: PlaneConfig = field(default_factory=PlaneConfig)


@dataclass(frozen=True, slots=True)
class Segmentation:
    """One plant of one reconstruction.

    plane: the tray plane (None when it could not be fitted). tray_T_world: (4, 4) float64 (see
    `tray_frame`; identity when there is no plane). plant_index: (M,) int64 indices into the
    cloud of the plant's points; plant_points: (M, 3) float64 in the tray frame. counts: points
    left after each step. reason: why no plant was found (None when one was).
    """

    plane: Plane | None
    tray_T_world: np.ndarray
    plant_index: np.ndarray
    plant_points: np.ndarray
    counts: dict[str, int]
    reason: str | None = None

    @property
    def found(self) -> bool:
        return self.reason is None


def green_mask(colors_rgb: np.ndarray, config: SegmentConfig) -> np.ndarray:
    """(N,) bool: the colours `config` calls plant."""
    if config.colour == "exg":
        return excess_green(colors_rgb) >= config.exg_min
    hsv = rgb_to_hsv(colors_rgb)
    lo, hi = config.hue_deg
    return (hsv[:, 0] >= lo) & (hsv[:, 0] <= hi) & (hsv[:, 1] >= config.saturation_min) & (hsv[:, 2] >= config.value_min)


def _crop_radius(recon: Reconstruction, config: SegmentConfig) -> float:
    radius = config.crop_radius_m
    if recon.plant_xyz_m is None:
        return radius
    base = np.array(recon.plant_xyz_m[:2])
    for site in recon.bed:
        if site.id != recon.plant_id:
            d = float(np.linalg.norm(np.array(site.xyz_m[:2]) - base))
            if d > 0:
                radius = min(radius, 0.5 * d)
    return radius


def remove_outliers(points: np.ndarray, k: int, mads: float) -> np.ndarray:
    """(N,) bool inliers: mean distance to the k nearest neighbours within `mads` scaled MADs of
    the median (all kept for fewer than k + 2 points)."""
    n = points.shape[0]
    if n < k + 2:
        return np.ones(n, bool)
    d, _ = cKDTree(points).query(points, k + 1)
    mean_d = d[:, 1:].mean(axis=1)
    med = np.median(mean_d)
    mad = 1.4826 * np.median(np.abs(mean_d - med))
    return mean_d <= med + mads * max(mad, 1e-12)


def _empty(reason: str, counts: dict, plane: Plane | None = None, T: np.ndarray | None = None) -> Segmentation:
    return Segmentation(plane, np.eye(4) if T is None else T, np.zeros(0, np.int64), np.zeros((0, 3)), counts, reason)


def segment_plant(recon: Reconstruction, config: SegmentConfig = SegmentConfig()) -> Segmentation:
    """The plant of `recon` (its stack's plant, or the largest green cluster of a photo folder)."""
    cloud = recon.cloud
    metric = recon.scale == "metric"
    counts = {"cloud": cloud.size}
    if cloud.size < config.min_plant_points:
        return _empty(f"the cloud has {cloud.size} points, too few to find a tray and a plant "
                      f"(need at least {config.min_plant_points})", counts)
    pts = cloud.points
    candidates = np.arange(cloud.size)
    base = np.array(recon.plant_xyz_m, np.float64) if (metric and recon.plant_xyz_m is not None) else None
    if base is not None:  # only the plant's own tray
        radius = _crop_radius(recon, config)
        candidates = np.flatnonzero(np.linalg.norm(pts[:, :2] - base[:2], axis=1) <= radius)
        counts["cropped"] = int(candidates.size)
        if candidates.size < config.min_plant_points:  # a cloud in another unit or frame, or a wrong base
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            return _empty(f"{candidates.size} of the {cloud.size} points lie within {radius:.3g} m of the plant's base "
                          f"({base[0]:.3g}, {base[1]:.3g}) m, the cloud spans x {lo[0]:.4g}..{hi[0]:.4g}, "
                          f"y {lo[1]:.4g}..{hi[1]:.4g}: is it in metres, in the robot's world frame?", counts)
    green = green_mask(cloud.colors_rgb[candidates], config)
    counts["green"] = int(green.sum())
    ground = candidates[~green] if (~green).sum() >= 50 else candidates
    toward = recon.camera_centres.mean(axis=0) if recon.camera_centres.shape[0] else None
    try:
        plane = fit_plane(pts[ground], toward, metric, config.plane)
    except AnalysisError as exc:
        return _empty(f"no tray plane: {exc}", counts)
    counts["tray_inliers"] = int(plane.inliers.sum())
    heights = plane.heights(pts[candidates])
    min_height = max(config.min_height_m, plane.threshold) if metric else plane.threshold
    plant = candidates[green & (heights >= min_height)]
    counts["green_above_tray"] = int(plant.size)
    if plant.size < config.min_plant_points:
        T = tray_frame(plane, base if base is not None else pts[ground].mean(axis=0), metric)
        return _empty(f"no plant: {plant.size} green points above the tray (need {config.min_plant_points})",
                      counts, plane, T)
    candidates = pts[plant]
    eps = config.cluster_eps_m if metric else config.cluster_eps_fraction * robust_extent(candidates)
    labels = DBSCAN(eps=max(eps, 1e-12), min_samples=4).fit_predict(candidates)
    sizes = np.bincount(labels[labels >= 0]) if np.any(labels >= 0) else np.zeros(0, np.int64)
    keep_labels = np.flatnonzero(sizes >= config.min_cluster_points)
    if base is None and keep_labels.size:  # a photo folder: the largest cluster and those around it
        main = int(np.argmax(sizes))
        centre = candidates[labels == main].mean(axis=0)
        spread = np.percentile(np.linalg.norm(candidates[labels == main] - centre, axis=1), 95)
        near = [lab for lab in keep_labels
                if np.linalg.norm(candidates[labels == lab].mean(axis=0) - centre) <= 1.5 * spread]
        keep_labels = np.array(near, np.int64)
    plant = plant[np.isin(labels, keep_labels)]
    counts["clustered"] = int(plant.size)
    plant = plant[remove_outliers(pts[plant], config.outlier_neighbours, config.outlier_mads)]
    counts["plant"] = int(plant.size)
    origin = base if base is not None else pts[plant].mean(axis=0) if plant.size else pts[ground].mean(axis=0)
    T = tray_frame(plane, origin, metric)
    if plant.size < config.min_plant_points:
        return _empty(f"no plant: {plant.size} points left after clustering and outlier removal "
                      f"(need {config.min_plant_points})", counts, plane, T)
    local = transform_points(T, pts[plant])
    return Segmentation(plane, T, plant.astype(np.int64), local, counts)
