"""Per-plant size and colour metrics of one scan, each with its unit and the number of points it
rests on (pure: tray-frame points in, numbers out).

Points are in the tray frame (`plane.tray_frame`): z is the height above the tray. On the
simulated lettuce a few per cent of the reconstructed points are mismatches (repeated leaf
texture, leaf outlines against a changing background) up to a centimetre off the leaves; the
segmentation drops those standing apart (`segment`), and of those left floating above the plant
the top rule drops the highest: the top is the highest *supported* point, one with at least
`min_support` other points within `support` (a radius outlier test), and the geometric metrics use
the points up to that top (sparse points at the leaf rims are kept: a support test on every point
would cut the rims and the hull with them).

The outermost points lie inside the plant's true outline (a point is the centre of an image
feature), so the extents are those of the points grown by the cloud's point spacing (`extent`;
`surface_radius_spacings` 0 measures the bare points):

- height: the top plus that radius.
- projected_area: the top-down footprint, the cells of a `voxel` grid holding a point, closed by
  one cell (morphological closing) to bridge the gaps between sparse points.
- hull_volume: the convex hull of the grown points together with their footprint on the tray (the
  canopy's space down to the tray: a rosette's leaves do not close it from below).
- voxel_volume: per occupied grid cell, a column of voxels from the tray up to the cell's highest
  point (the volume under the canopy's top surface).
- canopy_diameter: the largest horizontal distance between two points, plus the radius at each end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import QhullError, cKDTree

from rig.analysis.colour import colour_statistics
from rig.analysis.extent import grown_hull_volume, largest_width, point_spacing
from rig.analysis.plane import robust_extent


@dataclass(frozen=True, slots=True)
class Metric:
    """One number with its unit and the count of points behind it; value None when it could not
    be computed (`note` says why)."""

    value: float | None
    unit: str
    num_points: int
    note: str = ""

    def to_json(self) -> dict:
        return {"value": self.value, "unit": self.unit, "num_points": self.num_points, "note": self.note}


@dataclass(frozen=True, slots=True)
class MetricsConfig:
    """voxel_m: grid cell / voxel edge, and the support radius of the top, for metric clouds;
    voxel_fraction: the same for unitless clouds, as a fraction of the plant's robust extent;
    min_support: neighbours within that radius that make a point a supported top;
    surface_radius_spacings: the radius of surface each point stands for, in point spacings."""

    voxel_m: float = 0.005
    voxel_fraction: float = 0.02
    min_support: int = 3
    surface_radius_spacings: float = 1.0


@dataclass(frozen=True, slots=True)
class PlantMetrics:
    """Metrics of one plant in one scan; lengths in `length_unit` ("m" or "unitless")."""

    height: Metric
    projected_area: Metric
    hull_volume: Metric
    voxel_volume: Metric
    canopy_diameter: Metric
    colour: dict = field(default_factory=dict)
    num_points: int = 0
    num_geometry_points: int = 0
    length_unit: str = "m"

    def to_json(self) -> dict:
        return {"height": self.height.to_json(), "projected_area": self.projected_area.to_json(),
                "hull_volume": self.hull_volume.to_json(), "voxel_volume": self.voxel_volume.to_json(),
                "canopy_diameter": self.canopy_diameter.to_json(), "colour": self.colour,
                "num_points": self.num_points, "num_geometry_points": self.num_geometry_points,
                "length_unit": self.length_unit}

    NAMES = ("height", "projected_area", "hull_volume", "voxel_volume", "canopy_diameter")


MAX_GRID = 4096


def _units(length_unit: str) -> tuple[str, str, str]:
    if length_unit == "m":
        return "m", "m^2", "m^3"
    return "unitless", "unitless^2", "unitless^3"


def _grid(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) uint8 occupancy of the points' xy cells (one empty cell of margin) and (H, W) float64
    highest z per cell (-inf where empty)."""
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    ij -= ij.min(axis=0) - 2
    shape = tuple(ij.max(axis=0) + 3)
    occupied = np.zeros(shape, np.uint8)
    occupied[ij[:, 0], ij[:, 1]] = 1
    top = np.full(shape, -np.inf)
    np.maximum.at(top, (ij[:, 0], ij[:, 1]), points[:, 2])
    return occupied, top


def geometry_points(points: np.ndarray, radius: float, min_support: int) -> tuple[np.ndarray, str]:
    """The points up to the highest supported point (see the module doc) and a note saying so;
    all points when none is supported."""
    if points.shape[0] == 0:
        return points, "no points"
    counts = np.array([len(n) for n in cKDTree(points).query_ball_point(points, radius)]) - 1
    supported = counts >= min_support
    if not supported.any():
        return points, f"no point has {min_support} neighbours within {radius:.4g}: all points used"
    top = points[supported, 2].max()
    keep = points[:, 2] <= top
    return points[keep], f"{int((~keep).sum())} unsupported points above the top left out"


def plant_metrics(points: np.ndarray, colors_rgb: np.ndarray, length_unit: str,
                  config: MetricsConfig = MetricsConfig()) -> PlantMetrics:
    """Metrics of (M, 3) tray-frame plant points with (M, 3) uint8 colours (see the module doc)."""
    lin, area_u, vol_u = _units(length_unit)
    cell = config.voxel_m if length_unit == "m" else config.voxel_fraction * max(robust_extent(points), 1e-12)
    if points.shape[0]:  # at most MAX_GRID cells across (a few far points beside a heap of duplicates)
        cell = max(cell, float(np.ptp(points[:, :2], axis=0).max()) / MAX_GRID)
    geo, note = geometry_points(points, cell, config.min_support)
    n = int(geo.shape[0])
    if n == 0:
        none = "no plant points"
        return PlantMetrics(Metric(None, lin, 0, none), Metric(None, area_u, 0, none), Metric(None, vol_u, 0, none),
                            Metric(None, vol_u, 0, none), Metric(None, lin, 0, none), colour_statistics(colors_rgb),
                            int(points.shape[0]), 0, length_unit)
    grow = config.surface_radius_spacings * point_spacing(geo)
    grown = f"{note}; points grown by {grow:.4g} {lin}"
    height = Metric(float(geo[:, 2].max()) + grow, lin, n, grown)
    occupied, top = _grid(geo, cell)
    closed = cv2.morphologyEx(occupied, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    area = Metric(float(closed.sum()) * cell * cell, area_u, n, f"{note}; {cell:.4g} {lin} cells, closed by one cell")
    columns = top[np.isfinite(top)]
    voxel = Metric(float(np.ceil(np.maximum(columns, 0.0) / cell).sum()) * cell ** 3, vol_u, n,
                   f"{note}; {cell:.4g} {lin} voxels from the tray to each column's top")
    footprint = geo.copy()
    footprint[:, 2] = 0.0
    try:
        hull = Metric(grown_hull_volume([geo, footprint], grow, floor_z=0.0), vol_u, n, f"{grown}; hull with the footprint on the tray")
    except (QhullError, ValueError) as exc:
        hull = Metric(None, vol_u, n, f"no convex hull: {str(exc).strip().splitlines()[0]}")
    try:
        diameter = Metric(largest_width(geo[:, :2]) + 2.0 * grow, lin, n, grown)
    except (QhullError, ValueError) as exc:
        diameter = Metric(None, lin, n, f"no footprint hull: {str(exc).strip().splitlines()[0]}")
    return PlantMetrics(height, area, hull, voxel, diameter, colour_statistics(colors_rgb), int(points.shape[0]), n,
                        length_unit)
