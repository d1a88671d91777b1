"""Forward and inverse kinematics of the camera arm (pure maths, no I/O).

The arm is a serial chain of revolute joints hanging from the cable robot's base. The base keeps
the world's orientation (a cable robot with fixed orientation), so `world_T_base` is a pure
translation by the base position.

Chain: for joint k, `parent_T_joint = Trans(origin_xyz_m) * Rot(axis, q_k)`. After the last
joint, `last_T_cam = Trans(camera_xyz_m) * Rot(camera_rpy) * TOOL_R_CAM`: with camera_rpy = 0
the camera looks along the last link's +x axis with image "up" along +z (OpenCV camera axes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from rig.core.errors import LimitError
from rig.core.geometry import TOOL_R_CAM, make_transform, rot_axis_angle, rot_rpy_deg, skew


@dataclass(frozen=True, slots=True)
class Joint:
    """One revolute joint.

    axis: (3,) unit rotation axis in the parent frame. origin_xyz_m: (3,) translation from the
    parent frame to the joint, applied before the rotation. limits_rad: (min, max).
    """

    name: str
    servo_id: int
    axis: tuple[float, float, float]
    origin_xyz_m: tuple[float, float, float]
    limits_rad: tuple[float, float]

    def __post_init__(self) -> None:
        n = float(np.linalg.norm(self.axis))
        if not math.isclose(n, 1.0, rel_tol=1e-6):
            raise ValueError(f"joint {self.name!r}: axis {self.axis} must be a unit vector (norm {n:.4f})")
        lo, hi = self.limits_rad
        if not lo < hi:
            raise ValueError(f"joint {self.name!r}: limits {self.limits_rad} must satisfy min < max")


@dataclass(frozen=True, slots=True)
class ArmModel:
    """Kinematic model: joints base -> tip, then the camera mount on the last link."""

    joints: tuple[Joint, ...]
    camera_xyz_m: tuple[float, float, float]
    camera_rpy_deg: tuple[float, float, float]
    _last_T_cam: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.joints:
            raise ValueError("the arm needs at least one joint")
        # built once: the IK evaluates base_T_cam thousands of times per viewpoint
        T = make_transform(rot_rpy_deg(*self.camera_rpy_deg) @ TOOL_R_CAM, np.array(self.camera_xyz_m, dtype=np.float64))
        T.setflags(write=False)
        object.__setattr__(self, "_last_T_cam", T)

    @property
    def last_T_cam(self) -> np.ndarray:
        """(4, 4) camera pose in the last link's frame."""
        return self._last_T_cam.copy()

    def base_T_cam(self, joints_rad: np.ndarray) -> np.ndarray:
        """(4, 4) camera pose in the base frame for joint angles (J,) rad."""
        q = np.asarray(joints_rad, dtype=np.float64)
        if q.shape != (len(self.joints),):
            raise ValueError(f"expected {len(self.joints)} joint angles, got shape {q.shape}")
        T = np.eye(4)
        for joint, angle in zip(self.joints, q):
            T = T @ make_transform(rot_axis_angle(np.array(joint.axis), angle), np.array(joint.origin_xyz_m))
        return T @ self._last_T_cam

    def optical_axis_and_jacobian(self, joints_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The camera's optical axis z (3,) in the base frame and its derivative (3, J) by the
        joint angles: joint j turns z about its own axis, so dz/dq_j = axis_j (base frame) x z."""
        q = np.asarray(joints_rad, dtype=np.float64)
        R = np.eye(3)
        axes = []
        for joint, angle in zip(self.joints, q):
            axes.append(R @ np.array(joint.axis))
            R = R @ rot_axis_angle(np.array(joint.axis), angle)
        z = R @ self._last_T_cam[:3, 2]
        return z, -skew(z) @ np.array(axes).T  # axis_j x z = -[z]x axis_j

    def world_T_cam(self, base_xyz_m: np.ndarray, joints_rad: np.ndarray) -> np.ndarray:
        """(4, 4) camera pose in the world for a base position (3,) m and joint angles (J,) rad."""
        return make_transform(np.eye(3), np.asarray(base_xyz_m, dtype=np.float64)) @ self.base_T_cam(joints_rad)

    def limit_violation(self, joints_rad: np.ndarray) -> tuple[float, str | None]:
        """(total excess beyond the limits in rad, message naming the worst joint) or (0, None)."""
        total, worst, message = 0.0, 0.0, None
        for joint, angle in zip(self.joints, joints_rad):
            lo, hi = joint.limits_rad
            excess = max(lo - angle, angle - hi, 0.0)
            total += excess
            if excess > 1e-9 and excess > worst:
                worst = excess
                message = (
                    f"joint {joint.name!r} (servo {joint.servo_id}) needs {math.degrees(angle):.2f} deg, "
                    f"outside its limits [{math.degrees(lo):.2f}, {math.degrees(hi):.2f}] deg"
                )
        return (total, message) if message else (0.0, None)

    def check_limits(self, joints_rad: np.ndarray) -> None:
        """Raise LimitError naming the joint furthest outside its limits."""
        _, message = self.limit_violation(joints_rad)
        if message:
            raise LimitError(message)


@dataclass(frozen=True, slots=True)
class ArmSolution:
    """IK result: base position (3,) m, joint angles (J,) rad, and the camera pose (4, 4)."""

    base_xyz_m: np.ndarray
    joints_rad: np.ndarray
    world_T_cam: np.ndarray
    aim_error_rad: float


def _wrap_into_limits(q: np.ndarray, joints: tuple[Joint, ...]) -> np.ndarray:
    """Shift each angle by multiples of 2*pi to land inside its limits where possible."""
    out = q.copy()
    for k, joint in enumerate(joints):
        lo, hi = joint.limits_rad
        centre = 0.5 * (lo + hi)
        out[k] = centre + math.remainder(out[k] - centre, 2 * math.pi)
    return out


def solve_aim(
    arm: ArmModel, camera_centre_m: np.ndarray, target_m: np.ndarray, aim_tol_rad: float = 1e-6,
    initial_joints_rad: np.ndarray | None = None,
) -> ArmSolution:
    """Joint angles and base position that put the camera centre at `camera_centre_m` (3,) with its
    optical axis through `target_m` (3,). Joint limits are enforced: LimitError names the joint,
    the angle it would need and its limits when the aim is impossible within them.
    `initial_joints_rad` (J,): tried first (a nearby aim's solution, so an iteration that moves
    the aim a little stays on its branch and converges in a few steps)."""
    c = np.asarray(camera_centre_m, dtype=np.float64)
    p = np.asarray(target_m, dtype=np.float64)
    d = p - c
    dist = float(np.linalg.norm(d))
    if dist < 1e-6:
        raise LimitError(f"viewpoint {np.round(c, 4).tolist()} m coincides with its target")
    d /= dist

    d_cross = skew(d)

    def residual(q: np.ndarray) -> np.ndarray:
        z_cam = arm.optical_axis_and_jacobian(q)[0]
        return -d_cross @ z_cam + max(0.0, -float(z_cam @ d))  # z x d, plus a push away from -d

    def jacobian(q: np.ndarray) -> np.ndarray:  # exact: a finite difference cost a chain per joint
        z_cam, dz = arm.optical_axis_and_jacobian(q)
        J = -d_cross @ dz
        return J - (d @ dz)[None, :] if float(z_cam @ d) < 0 else J

    n = len(arm.joints)
    rest = np.array([0.5 * (j.limits_rad[0] + j.limits_rad[1]) for j in arm.joints])
    starts = [np.zeros(n), rest]
    yaw = math.atan2(d[1], d[0])
    pitch = math.asin(np.clip(-d[2], -1.0, 1.0))
    guess = np.zeros(n)
    guess[0] = yaw
    if n > 1:
        guess[1] = pitch
    starts += [guess, guess + np.r_[math.pi, np.zeros(n - 1)] * 1.0]
    if initial_joints_rad is not None:
        starts.insert(0, np.asarray(initial_joints_rad, dtype=np.float64).reshape(n))
    best_violation: tuple[float, str] | None = None
    best_err = math.inf
    for q0 in starts:
        sol = least_squares(residual, q0, jac=jacobian, xtol=1e-14, ftol=1e-14, gtol=1e-14)
        q = _wrap_into_limits(sol.x, arm.joints)
        z_cam = arm.base_T_cam(q)[:3, 2]
        err = math.acos(float(np.clip(np.dot(z_cam, d), -1.0, 1.0)))
        if err > aim_tol_rad:
            best_err = min(best_err, err)
            continue
        excess, message = arm.limit_violation(q)
        if message:
            if best_violation is None or excess < best_violation[0]:
                best_violation = (excess, message)  # report the aim that misses its limits least
            continue
        base_T_cam = arm.base_T_cam(q)
        base_xyz = c - base_T_cam[:3, 3]
        return ArmSolution(base_xyz, q, arm.world_T_cam(base_xyz, q), err)
    where = f"aim from {np.round(c, 4).tolist()} m at {np.round(p, 4).tolist()} m"
    if best_violation is not None:
        raise LimitError(f"cannot {where}: {best_violation[1]}")
    raise LimitError(f"cannot {where}: the arm cannot point that way (best aim error {math.degrees(best_err):.2f} deg)")
