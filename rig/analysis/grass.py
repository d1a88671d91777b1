"""The share of properly cut grass in a reconstruction (the survey paper's analysis): every point
whose colour matches the species' cut-grass profile counts as properly cut.

Two filters: the paper's RGB filter, a range around a reference colour (RAL 6010 = (72, 111, 56)),
compared in chromaticity by default so brightness does not change the verdict (or as the paper's
literal per-channel box), and the HSV variant its conclusion asks for (hue and saturation bands,
a wide value band). The points are put into the ground plane's frame (the dominant plane, RANSAC,
normal towards the cameras) and the headline percentage is per ground area: the share of the
grass-covered ground whose nearest point is cut (`rig.analysis.ground_cells`), since smooth mown
grass yields far fewer feature points than long grass. Beside it, as the paper counted: the share
of the vegetation points (excess green >= the profile's threshold: soil, paths and structures
left out) and of all points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from plyfile import PlyData, PlyElement

from rig.analysis.cloud import Cloud, Reconstruction
from rig.analysis.colour import chromaticity, excess_green, rgb_to_hsv
from rig.analysis.errors import AnalysisError
from rig.analysis.ground_cells import CellsConfig, GroundCells, ground_cells
from rig.analysis.plane import PlaneConfig, fit_plane, tray_frame
from rig.analysis.settings import GrassProfile, HsvFilter, RgbFilter
from rig.core.atomic import atomic_write_with
from rig.core.geometry import transform_points

Method = Literal["rgb", "hsv"]
HIGHLIGHT_RGB = (255, 0, 0)  # the paper paints the properly cut points red
MIN_POINTS = 10  # fewer give no ground plane, and a share of a handful of points is no survey's


def rgb_cut_mask(colors_rgb: np.ndarray, f: RgbFilter) -> np.ndarray:
    """(N,) bool: r and g chromaticity (space "chromaticity") or every channel (space "rgb")
    within the tolerance of the reference."""
    if f.space == "rgb":
        diff = np.abs(colors_rgb.astype(np.int16) - np.asarray(f.reference, np.int16))
        return np.all(diff <= np.asarray(f.tolerance, np.int16), axis=1)
    diff = np.abs(chromaticity(colors_rgb)[:, :2] - chromaticity(f.reference)[0, :2])
    return np.all(diff <= np.asarray(f.chromaticity_tolerance), axis=1)


def hsv_cut_mask(colors_rgb: np.ndarray, f: HsvFilter) -> np.ndarray:
    """(N,) bool: hue, saturation and value inside their bands."""
    hsv = rgb_to_hsv(colors_rgb)
    inside = np.ones(colors_rgb.shape[0], bool)
    for k, (lo, hi) in enumerate((f.hue_deg, f.saturation, f.value)):
        inside &= (hsv[:, k] >= lo) & (hsv[:, k] <= hi)
    return inside


def cut_mask(colors_rgb: np.ndarray, profile: GrassProfile, method: Method) -> np.ndarray:
    if method == "rgb":
        return rgb_cut_mask(colors_rgb, profile.rgb)
    if method == "hsv":
        return hsv_cut_mask(colors_rgb, profile.hsv)
    raise AnalysisError(f"unknown grass method {method!r} (rgb or hsv)")


@dataclass(frozen=True, slots=True)
class GrassResult:
    """Grass analysis of one cloud.

    cut: (N,) bool properly cut points; vegetation: (N,) bool grass points. ground_points: (N, 3)
    float64 points in the ground-plane frame (z up from the plane) and cells their grid, None
    when no plane could be fitted. percent_cut: of the grass-covered ground area (the cells; of
    the vegetation points when there is no plane); percent_cut_of_points: of the vegetation
    points; percent_cut_of_all: of all points (the paper's figure); None without grass.
    reason: why there is no percentage.
    """

    method: Method
    profile_name: str
    num_points: int
    num_vegetation: int
    num_cut: int
    percent_cut: float | None
    percent_cut_of_points: float | None
    percent_cut_of_all: float | None
    cut: np.ndarray
    vegetation: np.ndarray
    ground_points: np.ndarray | None
    cells: GroundCells | None
    length_unit: str
    reason: str | None = None

    @property
    def basis(self) -> str:
        """What percent_cut is a share of."""
        return "ground area" if self.cells is not None and self.cells.num_grass else "grass points"

    def to_json(self) -> dict:
        cells = None if self.cells is None else {
            "cell_size": self.cells.cell_size, "reach": self.cells.reach, "grass_cells": self.cells.num_grass,
            "grass_area": self.cells.grass_area, "points_left_out": self.cells.points_left_out}
        return {"method": self.method, "profile": self.profile_name, "num_points": self.num_points,
                "num_vegetation": self.num_vegetation, "num_cut": self.num_cut, "percent_cut": self.percent_cut,
                "percent_basis": self.basis, "percent_cut_of_points": self.percent_cut_of_points,
                "percent_cut_of_all": self.percent_cut_of_all, "ground_cells": cells,
                "length_unit": self.length_unit, "reason": self.reason}


def ground_frame(recon: Reconstruction, plane_config: PlaneConfig = PlaneConfig(max_tilt_deg=None)
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """(the (N, 3) cloud in the dominant plane's frame (z along its normal, towards the cameras),
    its (4, 4) ground_T_world), or None when the cloud is too small or degenerate for a plane."""
    pts = recon.cloud.points
    if pts.shape[0] < MIN_POINTS:
        return None
    toward = recon.camera_centres.mean(axis=0) if recon.camera_centres.shape[0] else None
    try:
        plane = fit_plane(pts, toward, recon.scale == "metric", plane_config)
    except AnalysisError:
        return None
    T = tray_frame(plane, pts[plane.inliers].mean(axis=0), recon.scale == "metric")
    return transform_points(T, pts), T


def analyze_grass(recon: Reconstruction, profile_name: str, profile: GrassProfile, method: Method = "rgb",
                  cells_config: CellsConfig = CellsConfig()) -> GrassResult:
    """Properly cut share of `recon`'s grass, per ground area and per point, under `profile`
    with `method`."""
    colors = recon.cloud.colors_rgb
    n = recon.cloud.size
    cut = cut_mask(colors, profile, method) if n else np.zeros(0, bool)
    veg = (excess_green(colors) >= profile.vegetation_exg_min) | cut if n else np.zeros(0, bool)
    reason = None
    if n == 0:
        reason = "the cloud is empty" + (f" ({recon.problems[0]})" if recon.problems else "")
    elif n < MIN_POINTS:
        reason = f"the cloud has {n} points, too few for a share of properly cut grass (need {MIN_POINTS})"
    elif not veg.any():
        reason = f"no vegetation among {n} points (no point has excess green >= {profile.vegetation_exg_min})"
    nv, nc = int(veg.sum()), int(cut.sum())
    enough = n >= MIN_POINTS
    of_points = 100.0 * nc / nv if nv and enough else None
    frame = ground_frame(recon)
    ground, cells = None, None
    if frame is not None:
        ground = frame[0]
        cells = ground_cells(ground, veg, cut, frame[1], cells_config)
    percent = cells.percent_cut if cells is not None and cells.num_grass else of_points
    return GrassResult(method, profile_name, n, nv, nc, percent, of_points, 100.0 * nc / n if enough else None,
                       cut, veg, ground, cells, recon.unit, reason)


def write_highlight_ply(path, cloud: Cloud, highlight: np.ndarray, rgb=HIGHLIGHT_RGB) -> None:
    """Binary PLY of `cloud` with the `highlight`ed points painted `rgb` (the others keep their
    colour), written atomically."""
    vertex = np.empty(cloud.size, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                         ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    colors = cloud.colors_rgb.copy()
    colors[highlight] = rgb
    for k, name in enumerate("xyz"):
        vertex[name] = cloud.points[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        vertex[name] = colors[:, k]
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<")
    atomic_write_with(path, ply.write)
