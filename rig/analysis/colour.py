"""Colour indices of point colours (pure): chromaticity, excess green, HSV, and their summary
statistics.

Chromaticity (r, g, b) = (R, G, B) / (R + G + B) is the colour with its brightness divided out: a
surface seen in sun or shade keeps its chromaticity while its RGB values scale. Excess green
ExG = 2g - r - b on it is the classic vegetation index: about 0.5 for leaves, about 0 for soil
and grey. HSV comes from OpenCV's float conversion: hue in degrees [0, 360), saturation and value
in [0, 1].
"""

from __future__ import annotations

import cv2
import numpy as np

from rig.core.arrays import check_array


def chromaticity(colors_rgb) -> np.ndarray:
    """(N, 3) float64 (r, g, b) = (R, G, B) / (R + G + B) of (N, 3) RGB colours (a third each for
    black, which has no chromaticity)."""
    c = np.asarray(colors_rgb, np.float64).reshape(-1, 3)
    total = c.sum(axis=1, keepdims=True)
    return np.divide(c, total, out=np.full_like(c, 1.0 / 3.0), where=total > 0)


def excess_green(colors_rgb: np.ndarray) -> np.ndarray:
    """(N,) float64 ExG of (N, 3) uint8 RGB colours (0 for black)."""
    check_array("colors_rgb", colors_rgb, (None, 3))
    r, g, b = chromaticity(colors_rgb).T
    return 2.0 * g - r - b


def rgb_to_hsv(colors_rgb: np.ndarray) -> np.ndarray:
    """(N, 3) float64 (hue deg [0, 360), saturation [0, 1], value [0, 1]) of (N, 3) uint8 RGB."""
    check_array("colors_rgb", colors_rgb, (None, 3))
    if colors_rgb.shape[0] == 0:
        return np.zeros((0, 3))
    rgb = (colors_rgb.astype(np.float32) / 255.0).reshape(-1, 1, 3)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(np.float64)
    hsv[:, 0] = np.mod(hsv[:, 0], 360.0)
    return hsv


def colour_statistics(colors_rgb: np.ndarray) -> dict:
    """Mean and standard deviation of R, G, B (0-255), the circular mean hue (deg), mean
    saturation and value (0-1) and mean ExG; NaN for no colours."""
    n = int(colors_rgb.shape[0])
    if n == 0:
        nan = float("nan")
        return {"mean_rgb": [nan] * 3, "std_rgb": [nan] * 3, "mean_hue_deg": nan, "mean_saturation": nan,
                "mean_value": nan, "mean_exg": nan}
    c = colors_rgb.astype(np.float64)
    hsv = rgb_to_hsv(colors_rgb)
    h = np.radians(hsv[:, 0])
    weights = hsv[:, 1]  # grey points have no meaningful hue
    if weights.sum() > 0:
        mean_hue = float(np.degrees(np.arctan2((weights * np.sin(h)).sum(), (weights * np.cos(h)).sum())) % 360.0)
    else:
        mean_hue = float("nan")
    return {"mean_rgb": c.mean(axis=0).tolist(), "std_rgb": c.std(axis=0).tolist(), "mean_hue_deg": mean_hue,
            "mean_saturation": float(hsv[:, 1].mean()), "mean_value": float(hsv[:, 2].mean()),
            "mean_exg": float(excess_green(colors_rgb).mean())}
