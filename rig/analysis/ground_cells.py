"""The grass verdicts of the points spread over the ground (pure): the share of properly cut
grass per ground area, not per point.

Feature points are not spread evenly: rough, long grass yields many more of them per square
metre than smooth, mown grass, so a share of points over-weights the long grass. Here the ground
plane is divided into small square cells and each cell within `reach` of a point takes the
verdict (cut, long, not grass) whose nearest point is nearest in units of that verdict's own
typical spacing (the median nearest-neighbour distance among its points): a weighted Voronoi
diagram. Plain nearest-point cells would move every border between a dense and a sparse verdict
into the sparse side, by about half the difference of their spacings; measured in each
verdict's own spacing the border stays in the middle. The percentage is the share of grass
cells that are cut. Cell size and reach scale with the points' median spacing, so the same
settings serve a metric survey and a photo folder of arbitrary scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from rig.core.arrays import check_array
from rig.core.geometry import invert_transform, transform_points

NOT_COVERED, NOT_GRASS, LONG, CUT = -1, 0, 1, 2


@dataclass(frozen=True, slots=True)
class CellsConfig:
    """cell_spacings: the cell side in median nearest-neighbour spacings of the points.
    reach_spacings: a cell farther than this many spacings from every point is not covered (the
    reconstruction has no evidence there). min_neighbours: a point with fewer other points within
    reach is left out (a stray triangulation far off the lawn would otherwise claim a reach-sized
    disc of ground and stretch the map); so is a point outside the 0.5-99.5 percentile box of
    the points grown by half its size and the reach. max_cells: the cell side grows so the grid stays within
    this many cells."""

    cell_spacings: float = 1.0
    reach_spacings: float = 10.0
    min_neighbours: int = 1
    max_cells: int = 4_000_000

    def __post_init__(self) -> None:
        if not (self.cell_spacings > 0 and self.reach_spacings > 0 and self.max_cells >= 1 and self.min_neighbours >= 0):
            raise ValueError(f"CellsConfig needs positive values, got {self}")


@dataclass(frozen=True, slots=True)
class GroundCells:
    """A grid on the ground plane. state: (nx, ny) int8, NOT_COVERED / NOT_GRASS / LONG / CUT per
    cell, cell (i, j) spanning origin_xy + [i, i + 1) * cell_size by [j, j + 1) * cell_size in
    the ground frame (x, y in the plane, z up from it). ground_T_world: (4, 4) world -> ground
    frame. cell_size and reach in the reconstruction's length unit. points_left_out: stray
    points without min_neighbours within reach."""

    origin_xy: np.ndarray
    cell_size: float
    reach: float
    state: np.ndarray
    ground_T_world: np.ndarray
    points_left_out: int = 0

    @property
    def num_grass(self) -> int:
        return int((self.state >= LONG).sum())

    @property
    def percent_cut(self) -> float | None:
        """Share of the grass cells that are cut, in percent (None without grass)."""
        n = self.num_grass
        return 100.0 * float((self.state == CUT).sum()) / n if n else None

    @property
    def grass_area(self) -> float:
        """Ground area of the grass cells (square length units)."""
        return self.num_grass * self.cell_size ** 2

    def centres_world(self, mask: np.ndarray) -> np.ndarray:
        """(M, 3) world positions of the centres of the cells where the (nx, ny) `mask` is True
        (on the ground plane, z = 0 in the ground frame)."""
        ij = np.argwhere(mask)
        xy = self.origin_xy + (ij + 0.5) * self.cell_size
        ground = np.column_stack([xy, np.zeros(len(ij))])
        return transform_points(invert_transform(self.ground_T_world), ground)


def ground_cells(ground_points: np.ndarray, vegetation: np.ndarray, cut: np.ndarray, ground_T_world: np.ndarray,
                 config: CellsConfig = CellsConfig()) -> GroundCells | None:
    """The cell grid of (N, 3) ground-frame points with their (N,) bool `vegetation` and `cut`
    verdicts; None for fewer than two distinct points."""
    check_array("ground_points", ground_points, (None, 3))
    xy = np.ascontiguousarray(ground_points[:, :2], np.float64)
    if xy.shape[0] < 2:
        return None
    tree = cKDTree(xy)
    spacing_d = tree.query(xy, k=2)[0][:, 1]
    spacing = float(np.median(spacing_d[spacing_d > 0])) if np.any(spacing_d > 0) else 0.0
    if spacing == 0.0:
        return None
    reach = config.reach_spacings * spacing
    keep = np.ones(xy.shape[0], bool)
    if config.min_neighbours:
        kth = tree.query(xy, k=min(config.min_neighbours + 1, xy.shape[0]))[0][:, -1]
        keep = kth <= reach
    # a few strays far off the lawn (points triangulated near infinity, each with a neighbour)
    # would stretch the grid until its cells outgrow the reach and no cell is covered
    lo, hi = np.percentile(xy, [0.5, 99.5], axis=0)
    margin = 0.5 * (hi - lo) + reach
    keep &= np.all((xy >= lo - margin) & (xy <= hi + margin), axis=1)
    if keep.sum() < 2:
        return None
    left_out = int((~keep).sum())
    if left_out:
        xy, vegetation, cut = xy[keep], vegetation[keep], cut[keep]
        tree = cKDTree(xy)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    cell = config.cell_spacings * spacing
    extent = hi - lo + 2 * reach
    cell = max(cell, float(np.sqrt(extent[0] * extent[1] / config.max_cells)))
    shape = tuple(int(v) for v in np.ceil(extent / cell).astype(np.int64))
    origin = lo - reach
    gx = origin[0] + (np.arange(shape[0]) + 0.5) * cell
    gy = origin[1] + (np.arange(shape[1]) + 0.5) * cell
    centres = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    covered = np.isfinite(tree.query(centres, distance_upper_bound=reach)[0])
    verdict = np.where(cut, CUT, np.where(vegetation, LONG, NOT_GRASS)).astype(np.int8)
    inside = centres[covered]
    best = np.full(inside.shape[0], np.inf)
    choice = np.full(inside.shape[0], NOT_GRASS, np.int8)
    for v in (NOT_GRASS, LONG, CUT):
        own = xy[verdict == v]
        if own.shape[0] == 0:
            continue
        own_tree = cKDTree(own)
        own_d = own_tree.query(own, k=2)[0][:, 1] if own.shape[0] > 1 else np.zeros(1)
        own_spacing = float(np.median(own_d[own_d > 0])) if np.any(own_d > 0) else spacing
        relative = own_tree.query(inside)[0] / own_spacing
        closer = relative < best
        best[closer], choice[closer] = relative[closer], v
    state = np.full(centres.shape[0], NOT_COVERED, np.int8)
    state[covered] = choice
    return GroundCells(origin, cell, reach, state.reshape(shape), np.asarray(ground_T_world, np.float64), left_out)
