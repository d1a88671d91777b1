"""Rotation builders for the rig's kinematic models (pure maths).

Generic rigid-transform helpers (`make_transform`, `invert_transform`, `rotation_angle_deg`) live
in reconstruct.geometry and are re-exported here for the hardware layer.
"""

from __future__ import annotations

import numpy as np

from reconstruct.geometry import invert_transform, make_transform, rotation_angle_deg

__all__ = ["TOOL_R_CAM", "invert_transform", "make_transform", "rot_axis_angle", "rot_rpy_deg", "rotation_angle_deg"]


def rot_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation of `angle_rad` about unit `axis` (Rodrigues)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    C = 1.0 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def rot_rpy_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """(3, 3) rotation R = Rz(yaw) Ry(pitch) Rx(roll), angles in degrees."""
    r, p, y = np.deg2rad([roll_deg, pitch_deg, yaw_deg])
    return rot_axis_angle(np.array([0.0, 0, 1]), y) @ rot_axis_angle(np.array([0.0, 1, 0]), p) @ rot_axis_angle(
        np.array([1.0, 0, 0]), r
    )


# Camera frame (OpenCV: x right, y down, z forward) expressed in a frame whose x axis points
# forward, y left and z up (a robot "tool" frame): columns are the camera axes.
TOOL_R_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
