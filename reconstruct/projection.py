"""Pinhole projection of observed landmarks through the cameras of their observations, batched in
numpy: the one projection that the bundle's reprojection errors (`reconstruct.bundle`) and the
fixed-camera landmark refinement (`reconstruct.point_refine`) both measure pixels with, so that
the refinement minimises the very error the bundle's filter then gates.
"""

from __future__ import annotations

import numpy as np


def project_observations(R_c: np.ndarray, t_c: np.ndarray, K_c: np.ndarray, points_c: np.ndarray,
                         min_depth: float, radial: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixels of M observed points: `points_c` (M, 3) world points, each in the camera of its
    observation given by the rotation R_c (M, 3, 3) and translation t_c (M, 3) of cam_T_world and
    the pinhole K_c (M, 3, 3), with the optional radial terms (2,) (k1, k2) on the normalised
    coordinates. Returns (px (M, 2), xy (M, 2) normalised coordinates before the radial terms,
    z (M,) camera-frame depths, front (M,) bool: depth > min_depth). A point not in front gets
    the depth 1 instead of its own, so that nothing divides by zero; its px and xy are then
    meaningless, for the caller to mask with `front`."""
    pc = np.einsum("mij,mj->mi", R_c, points_c) + t_c
    z = pc[:, 2]
    front = z > min_depth
    zs = np.where(front, z, 1.0)
    xy = pc[:, :2] / zs[:, None]
    xy_d = xy
    if radial is not None:
        r2 = (xy**2).sum(axis=1, keepdims=True)
        xy_d = xy * (1.0 + radial[0] * r2 + radial[1] * r2**2)
    px = np.einsum("mij,mj->mi", K_c[:, :2, :2], xy_d) + K_c[:, :2, 2]
    return px, xy, zs, front
