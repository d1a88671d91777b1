"""Frozen data passed between reconstruction stages.

Conventions (all stages):
- Pixel coordinates: x right, y down, pixel centres at integer coordinates (OpenCV's
  convention: the top-left pixel's centre is (0, 0)).
- Camera frame: OpenCV (x right, y down, z forward along the optical axis).
- `world_T_cam` is a 4x4 float64 rigid transform mapping camera coordinates to world coordinates
  (its translation is the camera centre in the world frame). `cam_T_world` is its inverse.
- `i2_T_i1` maps points from camera i1's frame into camera i2's frame.
- World units: metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from reconstruct.errors import InputError
from rig.core.arrays import check_array
from rig.core.camera import Intrinsics


@dataclass(frozen=True, slots=True)
class ViewInput:
    """One image handed to the engine.

    path: image file. prior_world_T_cam: (4, 4) float64 pose tag, or None when unknown.
    prior_sigmas: the tag's own (position m, rotation deg) per-axis sigmas, or None when the
    dataset's apply (a stack whose tags come from a model with a per-pose uncertainty).
    """

    name: str
    path: str
    intrinsics: Intrinsics | None
    prior_world_T_cam: np.ndarray | None = None
    prior_sigmas: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.prior_world_T_cam is not None:
            check_array("prior_world_T_cam", self.prior_world_T_cam, (4, 4), np.float64)
        if self.prior_sigmas is not None and not (len(self.prior_sigmas) == 2 and all(
                np.isfinite(v) and v > 0 for v in self.prior_sigmas)):
            raise InputError(f"view {self.name}: prior_sigmas must be two numbers > 0 (position m, rotation deg), "
                             f"got {self.prior_sigmas!r}")


@dataclass(frozen=True, slots=True)
class Features:
    """Features of one image.

    points_px: (N, 2) float64 keypoint positions (pixels, in the image as loaded after any
        downscaling). descriptors: (N, D) float32 (SIFT: D = 128). colors_rgb: (N, 3) uint8.
    An empty set keeps its trailing dimensions, e.g. points_px (0, 2).
    """

    points_px: np.ndarray
    descriptors: np.ndarray
    colors_rgb: np.ndarray

    def __post_init__(self) -> None:
        check_array("points_px", self.points_px, (None, 2), np.float64)
        n = self.points_px.shape[0]
        check_array("descriptors", self.descriptors, (n, None), np.float32)
        check_array("colors_rgb", self.colors_rgb, (n, 3), np.uint8)

    def __len__(self) -> int:
        return int(self.points_px.shape[0])


@dataclass(frozen=True, slots=True)
class PairMatches:
    """Putative matches between images i1 < i2.

    hypothesis: (M, 2) int64 feature indices (i1, i2) that pass the ratio test.
    validation: (K, 2) int64 nearest-neighbour matches that fail it (the first paper's test set).
    """

    i1: int
    i2: int
    hypothesis: np.ndarray
    validation: np.ndarray

    def __post_init__(self) -> None:
        check_array("hypothesis", self.hypothesis, (None, 2), np.int64)
        check_array("validation", self.validation, (None, 2), np.int64)


@dataclass(frozen=True, slots=True)
class TwoViewReport:
    """What a two-view estimation did. `reason` is None on success, else why it failed."""

    num_hypothesis: int
    num_validation: int
    num_inliers_hypothesis: int
    num_inliers_validation: int
    iterations: int
    reason: str | None = None


@dataclass(frozen=True, slots=True)
class TwoViewResult:
    """Verified relative pose of a pair.

    i2_R_i1: (3, 3) float64, i2_t_i1: (3,) float64 unit-norm translation (up to scale), or None
    when estimation failed. inliers: (L, 2) int64 feature indices (i1, i2) of verified matches,
    drawn from both the hypothesis and the validation sets.
    """

    i1: int
    i2: int
    i2_R_i1: np.ndarray | None
    i2_t_i1: np.ndarray | None
    inliers: np.ndarray
    report: TwoViewReport

    def __post_init__(self) -> None:
        check_array("inliers", self.inliers, (None, 2), np.int64)
        if self.i2_R_i1 is not None:
            check_array("i2_R_i1", self.i2_R_i1, (3, 3), np.float64)
            check_array("i2_t_i1", self.i2_t_i1, (3,), np.float64)

    def valid(self) -> bool:
        return self.report.reason is None and self.i2_R_i1 is not None


@dataclass(frozen=True, slots=True)
class Track:
    """One landmark's observations: (image index, feature index) pairs, at most one per image.

    observations: (T, 2) int64.
    """

    observations: np.ndarray

    def __post_init__(self) -> None:
        obs = self.observations  # the common case first: engines build ~300 000 tracks a run
        if not (type(obs) is np.ndarray and obs.dtype == np.int64 and obs.ndim == 2 and obs.shape[1] == 2):
            check_array("observations", obs, (None, 2), np.int64)


def stack_observations(tracks: Sequence[Track]) -> tuple[np.ndarray, np.ndarray]:
    """All tracks' observations in one array: ((M, 2) int64 (image, feature) rows, track by
    track, and (M,) int64 the index of the track each row belongs to)."""
    if not tracks:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    observations = np.concatenate([t.observations for t in tracks])
    return observations, np.repeat(np.arange(len(tracks), dtype=np.int64), [len(t.observations) for t in tracks])


def tracks_from_rows(rows: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[Track, ...]:
    """Tracks that are row slices rows[starts[k]:ends[k]] of one (M, 2) (image, feature) array,
    the inverse of `stack_observations`: a separate small array per track costs more than its
    data. `rows` is converted to int64 only if it is not already."""
    rows = np.asarray(rows, dtype=np.int64)
    return tuple(Track(rows[s:e]) for s, e in zip(np.asarray(starts).tolist(), np.asarray(ends).tolist()))


@dataclass(frozen=True, slots=True)
class Landmarks:
    """Triangulated points.

    points_world: (P, 3) float64 metres. colors_rgb: (P, 3) uint8. tracks: P tracks, aligned.
    """

    points_world: np.ndarray
    colors_rgb: np.ndarray
    tracks: tuple[Track, ...]

    def __post_init__(self) -> None:
        check_array("points_world", self.points_world, (None, 3), np.float64)
        check_array("colors_rgb", self.colors_rgb, (self.points_world.shape[0], 3), np.uint8)
        if len(self.tracks) != self.points_world.shape[0]:
            raise ValueError(f"{len(self.tracks)} tracks for {self.points_world.shape[0]} points")
