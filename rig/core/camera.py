"""The camera model (pure): `Intrinsics`, and projection / undistortion with OpenCV's distortion
model (the rigid transforms and look-at poses are `rig.core.geometry`'s).

Frames: world metres, z up; camera OpenCV (x right, y down, z forward). Pixel centres are at
integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rig.core.arrays import check_array
from rig.core.geometry import as_points, as_transform, transform_points

#: COLMAP's pixel coordinates minus OpenCV's: COLMAP puts the top-left pixel's corner at (0, 0)
#: and its centre at (0.5, 0.5), OpenCV (and rig) that centre at (0, 0).
COLMAP_PIXEL_OFFSET = 0.5


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole camera with OpenCV distortion.

    K: (3, 3) float64 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    dist: (5,) float64 OpenCV distortion (k1, k2, p1, p2, k3); zeros when undistorted.
    width_px, height_px: image size the matrix refers to.
    """

    K: np.ndarray
    dist: np.ndarray
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        check_array("K", self.K, (3, 3), np.float64)
        check_array("dist", self.dist, (5,), np.float64)
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"image size must be positive, got {self.width_px}x{self.height_px}")

    def scaled(self, scale: float) -> "Intrinsics":
        """Intrinsics for the image resized by `scale` (pixel-centre convention kept)."""
        K = self.K.copy()
        K[0, 0] *= scale
        K[1, 1] *= scale
        K[0, 2] = (K[0, 2] + 0.5) * scale - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * scale - 0.5
        return Intrinsics(K, self.dist.copy(), int(round(self.width_px * scale)), int(round(self.height_px * scale)))


#: Termination criteria used for iterative undistortion (converges far below 1e-3 px).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def project_points(intrinsics: Intrinsics, cam_T_world: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """Project (N, 3) world points to (N, 2) float64 distorted pixel coordinates.

    Points at or behind the camera plane (z_cam <= 0) give NaN rows.
    """
    points_cam = transform_points(as_transform("cam_T_world", cam_T_world), as_points("points_world", points_world, 3))
    out = np.full((points_cam.shape[0], 2), np.nan)
    front = points_cam[:, 2] > 0
    if np.any(front):
        px, _ = cv2.projectPoints(points_cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  intrinsics.K, intrinsics.dist)
        out[front] = px.reshape(-1, 2)
    return out


def undistort_pixels(intrinsics: Intrinsics, points_px: np.ndarray, new_K: np.ndarray | None = None) -> np.ndarray:
    """Distorted (N, 2) pixels -> (N, 2) float64 undistorted pixels under camera matrix `new_K`
    (default: the intrinsics' own K). Iterates to convergence (see `UNDISTORT_CRITERIA`)."""
    points_px = as_points("points_px", points_px, 2)
    if points_px.shape[0] == 0:
        return np.zeros((0, 2))
    P = intrinsics.K if new_K is None else np.asarray(new_K, dtype=np.float64)
    out = cv2.undistortPoints(points_px.reshape(-1, 1, 2), intrinsics.K, intrinsics.dist, None, P,
                              criteria=UNDISTORT_CRITERIA)
    return out.reshape(-1, 2).astype(np.float64)


def has_distortion(intrinsics: Intrinsics) -> bool:
    """True when any distortion coefficient is non-zero."""
    return bool(np.any(intrinsics.dist != 0.0))
