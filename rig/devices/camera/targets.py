"""Calibration targets people print, as OpenCV detects them: a chessboard (inner corners),
a symmetric or an asymmetric circle grid, or a ChArUco board (cv2.aruco).

`detect_target` returns a view's matched (object point, image point) pairs, so every target
reaches the same solve. Sizes follow OpenCV's conventions: a chessboard and a circle grid are
`cols x rows` inner corners / circles (an asymmetric grid's `cols` counts the circles of one
row, its points at ((2 j + i mod 2) s, i s) for row i and column j, s = `spacing_mm`); a
ChArUco board is `cols x rows` squares of `spacing_mm` with markers of `marker_mm`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

PATTERNS = ("chessboard", "acircles", "circles", "charuco")
MIN_SPACING_MM = 0.1  # a square or circle spacing below this is no printed target
MAX_SPACING_MM = 10_000.0  # nor is one of ten metres


@dataclass(frozen=True, slots=True)
class TargetSpec:
    """Which target and its geometry (millimetres); `dictionary` names a cv2.aruco predefined
    dictionary (charuco only)."""

    pattern: str
    cols: int
    rows: int
    spacing_mm: float
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise ValueError(f"pattern must be one of {', '.join(PATTERNS)}, got {self.pattern!r}")
        if self.cols < 2 or self.rows < 2 or not self.spacing_mm > 0:
            raise ValueError(f"a {self.pattern} needs cols, rows >= 2 and a spacing > 0, got "
                             f"{self.cols}x{self.rows}, {self.spacing_mm} mm")
        if not MIN_SPACING_MM <= self.spacing_mm <= MAX_SPACING_MM:  # OpenCV's solvers fail outside any real board
            raise ValueError(f"a board square (or circle spacing) of {self.spacing_mm:g} mm is not a printed target's: "
                             f"give {MIN_SPACING_MM:g} to {MAX_SPACING_MM:g} mm")
        if self.pattern == "charuco" and not (self.marker_mm and 0 < self.marker_mm < self.spacing_mm):
            raise ValueError(f"a charuco board's marker size must be in (0, {self.spacing_mm}) mm, got {self.marker_mm}")
        if self.pattern == "charuco":
            known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and isinstance(getattr(cv2.aruco, n), int))
            if self.dictionary not in known:
                raise ValueError(f"unknown ChArUco dictionary {self.dictionary!r} (cv2.aruco's: {', '.join(known)})")
            size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
            needed = self.cols * self.rows // 2
            if needed > size:
                raise ValueError(f"a {self.cols}x{self.rows} charuco board has {needed} markers; {self.dictionary} "
                                 f"has only {size}: choose a larger dictionary")

    def grid_points_m(self) -> np.ndarray:
        """(cols * rows, 3) float32 board points in metres (z = 0), in OpenCV's detection order."""
        s = self.spacing_mm / 1000.0
        i, j = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        x = (2 * j + i % 2) * s if self.pattern == "acircles" else j * s
        return np.stack([x.ravel(), (i * s).ravel(), np.zeros(i.size)], axis=1).astype(np.float32)

    def charuco_board(self):
        """The cv2.aruco.CharucoBoard of this spec (metres)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.spacing_mm / 1000.0, self.marker_mm / 1000.0, dictionary)


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def detect_target(image: np.ndarray, spec: TargetSpec, chessboard=None) -> tuple[np.ndarray, np.ndarray] | None:
    """(object points (N, 3) float32 m, image points (N, 2) float64 px) of the target in a uint8
    image, or None when it is not found (a ChArUco view needs 6 corners). `chessboard` is the
    chessboard corner finder (image, cols, rows) -> (N, 2) | None."""
    gray = _gray(image)
    if spec.pattern == "chessboard":
        corners = chessboard(gray, spec.cols, spec.rows)
        return None if corners is None else (spec.grid_points_m(), corners)
    if spec.pattern in ("circles", "acircles"):
        flags = cv2.CALIB_CB_ASYMMETRIC_GRID if spec.pattern == "acircles" else cv2.CALIB_CB_SYMMETRIC_GRID
        found, centres = cv2.findCirclesGrid(gray, (spec.cols, spec.rows), flags=flags)
        if not found:  # dark circles on white are the default; try the inverted print too
            found, centres = cv2.findCirclesGrid(255 - gray, (spec.cols, spec.rows), flags=flags)
        return (spec.grid_points_m(), centres.reshape(-1, 2).astype(np.float64)) if found else None
    board = spec.charuco_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if ids is None or len(ids) < 6:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float64)
