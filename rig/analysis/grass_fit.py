"""A grass profile's RGB range fitted from labelled photos (`rig analyze grass-profile`): photos of
grass known to be properly cut (and, to check the range, of long grass), sampled where a
reconstruction takes its point colours, at the SIFT keypoints of the engine's own detector.

The reference stays the profile's colour (RAL 6010 in the paper); the fit gives the range: per
chromaticity axis (r, g), the `coverage` quantile of the cut sample's distance from the
reference, so that share of properly cut grass passes the filter. The long sample is only
measured: the share of it the range takes in says whether the two are separable at all.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from reconstruct.config import ImagesConfig
from reconstruct.features import detect_sift
from reconstruct.inputs import downscale_factor
from rig.analysis.colour import chromaticity
from rig.analysis.errors import AnalysisError
from rig.analysis.grass import rgb_cut_mask
from rig.analysis.settings import RgbFilter

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class RgbFit:
    """The fitted filter and what it was fitted on. cut_median_rgb: the cut sample's median
    colour; long_inside: share of the long sample inside the range (None without one)."""

    rgb: RgbFilter
    coverage: float
    num_cut: int
    num_long: int
    cut_median_rgb: tuple[int, int, int]
    cut_inside: float
    long_inside: float | None

    def yaml(self, name: str) -> str:
        """The profile's `rgb` block, ready for a profiles file."""
        r = self.rgb
        long = "no long sample" if self.long_inside is None else f"{100 * self.long_inside:.1f} % of {self.num_long} long"
        return (f"  {name}:\n    rgb:\n      # fitted: `rig analyze grass-profile`, coverage {self.coverage}, {self.num_cut} cut "
                f"keypoints (median RGB {list(self.cut_median_rgb)}), inside: {100 * self.cut_inside:.1f} % of cut, {long}\n"
                f"      reference: {list(r.reference)}\n      space: chromaticity\n"
                f"      chromaticity_tolerance: [{r.chromaticity_tolerance[0]:.4f}, {r.chromaticity_tolerance[1]:.4f}]\n")


def keypoint_colours(paths: Sequence[str | Path], images: ImagesConfig = ImagesConfig()) -> np.ndarray:
    """(N, 3) uint8 RGB colours at the SIFT keypoints of the photos `paths`, decoded and
    downscaled as the reconstruction does (`images.max_image_px`, `images.sift`)."""
    colours = []
    for path in paths:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        if image is None:
            raise AnalysisError(f"{path}: not a readable image")
        scale = downscale_factor(image.shape[1], image.shape[0], images.max_image_px)
        if scale != 1.0:
            size = (int(round(image.shape[1] * scale)), int(round(image.shape[0] * scale)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        colours.append(detect_sift(image, images.sift).colors_rgb)
        logger.info("%s: %d keypoints", path, colours[-1].shape[0])
    return np.vstack(colours) if colours else np.zeros((0, 3), np.uint8)


def fit_rgb_filter(cut_rgb: np.ndarray, reference: tuple[int, int, int], coverage: float = 0.99,
                   long_rgb: np.ndarray | None = None) -> RgbFit:
    """The chromaticity range around `reference` holding `coverage` of the (N, 3) uint8 cut
    sample on each axis; the (M, 3) long sample, when given, is measured against it."""
    if not 0.5 <= coverage < 1.0:
        raise AnalysisError(f"coverage must be in [0.5, 1), got {coverage}")
    if cut_rgb.shape[0] < 20:
        raise AnalysisError(f"the cut sample has {cut_rgb.shape[0]} keypoints; at least 20 are needed for a range")
    ref = chromaticity(reference)[0, :2]
    distance = np.abs(chromaticity(cut_rgb)[:, :2] - ref)
    tolerance = tuple(float(np.clip(v, 1e-4, 0.999)) for v in np.quantile(distance, coverage, axis=0))
    rgb = RgbFilter(tuple(int(v) for v in reference), "chromaticity", tolerance)
    has_long = long_rgb is not None and long_rgb.shape[0] > 0
    return RgbFit(rgb, coverage, int(cut_rgb.shape[0]), int(long_rgb.shape[0]) if has_long else 0,
                  tuple(int(v) for v in np.median(cut_rgb, axis=0)), float(rgb_cut_mask(cut_rgb, rgb).mean()),
                  float(rgb_cut_mask(long_rgb, rgb).mean()) if has_long else None)
