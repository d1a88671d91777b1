"""The rig's kinematic model (pure): cable-robot geometry + arm chain, built from the rig file's
`cable` and `arm` sections.

The base is a rigid body that tilts (rig.devices.cable.statics): its centre of mass is the
`cable.body` one moved by the arm's mass, which sits at the camera, so the tilt depends on the
arm's pose too. `RigModel.solve_viewpoint(camera_centre_m, target_m)` gives the base position and
joint angles that aim the camera from the base's equilibrium tilt (a fixed-point iteration: aim
in the tilted base frame, move the base, recompute the tilt), refusing (LimitError) a viewpoint
whose base position leaves the cable robot's workspace or whose aim breaks a joint limit.
`pose_from_encoders` is the forward model used to tag every shot; a measured tilt (an
inclinometer on the base) replaces the model's roll and pitch. `tag_uncertainty` says how wrong
such a tag can be because the centre of mass is only known to `cable.body.com_sigma_m`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rig.devices.cable import statics
from rig.devices.cable.statics import cable_vectors, roll_pitch_yaw, rpy_rotations, tilt_deg
from rig.devices.arm.kinematics import ArmModel, Joint, solve_aim
from rig.core.geometry import make_transform, rot_axis_angle, rotation_angle_deg, rotvec_from_rotation
from rig.devices.cable.kinematics import (
    CableRobotGeometry,
    base_pose_from_lengths,
    base_rotation,
    require_reachable,
    within_anchor_footprint,
)
from rig.devices.config import ArmConfig, CableConfig, cable_geometry
from rig.devices.dynamixel.control_table import COUNTS_PER_REV, counts_to_rad
from rig.core.errors import LimitError


_SERVO_MIN_RAD = counts_to_rad(0)
_SERVO_MAX_RAD = counts_to_rad(COUNTS_PER_REV - 1)


def servo_range(limits_rad: tuple[float, float]) -> tuple[float, float]:
    """Joint limits intersected with the servo's position-mode range (0..4095 counts): a
    full-turn joint such as [-180, 180] deg ends one count short of +180 deg."""
    return max(limits_rad[0], _SERVO_MIN_RAD), min(limits_rad[1], _SERVO_MAX_RAD)


def level_to_measured(world_R_base: np.ndarray, tilt_rad: tuple[float, float]) -> np.ndarray:
    """The rotation nearest `world_R_base` (3, 3) whose vertical is the measured one. An
    inclinometer's roll and pitch (Z-Y-X Euler) fix where "up" is in the base frame,
    (-sin p, cos p sin r, cos p cos r), whatever the heading; the model's orientation is turned by
    the smallest rotation that puts that direction on the world's z, so its heading is kept."""
    roll, pitch = float(tilt_rad[0]), float(tilt_rad[1])
    up_base = np.array([-math.sin(pitch), math.cos(pitch) * math.sin(roll), math.cos(pitch) * math.cos(roll)])
    v = world_R_base @ up_base
    axis = np.cross(v, [0.0, 0.0, 1.0])
    s, c = float(np.linalg.norm(axis)), float(v[2])
    if s < 1e-15:
        return world_R_base.copy()
    return rot_axis_angle(axis / s, math.atan2(s, c)) @ world_R_base


def _anderson_step(tilts: list[np.ndarray], settled: list[np.ndarray], depth: int = 2) -> np.ndarray:
    """Next (roll, pitch) of the viewpoint's fixed-point iteration tilt -> aim -> base -> tilt:
    Anderson mixing of the last `depth` steps (the plain iteration gains about one digit per
    round; the mixed one is a secant method in the two angles)."""
    g, f = np.array(settled[-depth - 1:]), np.array(settled[-depth - 1:]) - np.array(tilts[-depth - 1:])
    if len(f) == 1:
        return g[-1]
    dF, dG = np.diff(f, axis=0).T, np.diff(g, axis=0).T
    gamma = np.linalg.lstsq(dF, f[-1], rcond=None)[0]
    return g[-1] - dG @ gamma


@dataclass(frozen=True, slots=True)
class ShotSolution:
    """Where the rig must go for a shot: base position (3,) m, joint angles (J,) rad, cable
    lengths (4,) m, the commanded camera pose world_T_cam (4, 4), the base's equilibrium
    orientation world_R_base (3, 3) and the suspended mass's centre com_m (3,) base frame."""

    base_xyz_m: np.ndarray
    joints_rad: np.ndarray
    cable_lengths_m: np.ndarray
    world_T_cam: np.ndarray
    world_R_base: np.ndarray = field(default_factory=lambda: np.eye(3))
    com_m: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class TagUncertainty:
    """Per-axis standard deviations of a tag's camera centre (m, world) and orientation (deg,
    camera frame) that the model's own parameter uncertainty gives (the RMS over the three axes
    of each covariance, so a scalar sigma per kind)."""

    position_sigma_m: float
    rotation_sigma_deg: float


@dataclass(frozen=True, slots=True)
class MeasuredPose:
    """The pose read back from the encoders. world_T_cam (4, 4); base_xyz_m (3,) from the cable
    lengths by forward kinematics; joints_rad (J,); cable_lengths_m (4,); world_R_base (3, 3);
    tilt_source: "model" (the statics' equilibrium tilt) or the sensor that measured it.
    tilt_rad: the measured (roll, pitch) when a sensor gave them, else None. uncertainty: what
    the model's parameter uncertainty makes of the tag (`RigModel.tag_uncertainty`), when computed."""

    world_T_cam: np.ndarray
    base_xyz_m: np.ndarray
    joints_rad: np.ndarray
    cable_lengths_m: np.ndarray
    world_R_base: np.ndarray = field(default_factory=lambda: np.eye(3))
    tilt_source: str = "model"
    tilt_rad: tuple[float, float] | None = None
    uncertainty: TagUncertainty | None = None


@dataclass(frozen=True, slots=True)
class RigModel:
    arm: ArmModel
    cable: CableRobotGeometry
    home_xyz_m: np.ndarray  # (3,)
    fk_residual_tol_m: float = 0.005

    arm_mass_kg: float = 0.0
    com_sigma_m: float = 0.0  # per-axis uncertainty of the body's centre of mass (base frame)

    @classmethod
    def from_sections(cls, cable: CableConfig, arm: ArmConfig) -> "RigModel":
        """The model of the rig whose `cable` and `arm` sections these are."""
        joints = tuple(
            Joint(j.name, j.id, j.axis, j.origin_xyz_m, servo_range((math.radians(j.limits_deg[0]), math.radians(j.limits_deg[1]))))
            for j in arm.joints
        )
        chain = ArmModel(joints, arm.camera_xyz_m, arm.camera_rpy_deg)
        return cls(chain, cable_geometry(cable), np.array(cable.home_xyz_m, dtype=np.float64), cable.fk_residual_tol_m,
                   cable.body.arm_mass_kg, cable.body.com_sigma_m)

    def com_m(self, joints_rad: np.ndarray) -> np.ndarray:
        """(3,) centre of the suspended mass (base frame) with the arm at `joints_rad`."""
        base_com = self.cable.com_m if self.cable.com_m is not None else np.zeros(3)
        share = self.arm_mass_kg / self.cable.base_mass_kg
        return (1.0 - share) * base_com + share * self.arm.base_T_cam(np.asarray(joints_rad, dtype=np.float64))[:3, 3]

    def geometry_for(self, joints_rad: np.ndarray) -> CableRobotGeometry:
        """The cable geometry with the centre of mass of this arm pose (unchanged for a level base)."""
        return self.cable if self.cable.com_m is None else self.cable.with_com(self.com_m(joints_rad))

    def solve_viewpoint(self, camera_centre_m: np.ndarray, target_m: np.ndarray, iterations: int = 8) -> ShotSolution:
        c = np.asarray(camera_centre_m, dtype=np.float64)
        d = np.asarray(target_m, dtype=np.float64) - c
        R = np.eye(3)
        base = c
        q = None
        tilts, settled = [], []  # (roll, pitch) the aim assumed and the equilibrium it led to
        for _ in range(iterations):
            try:  # the aim in the (tilted) base frame, from the last iteration's joints
                sol = solve_aim(self.arm, c, c + R.T @ d, initial_joints_rad=q)
            except LimitError as exc:
                if not np.any(R != np.eye(3)):
                    raise
                self._require_base_reachable(geom, c, base)  # statics outside the footprint mean nothing
                raise LimitError(
                    f"viewpoint {np.round(c, 3).tolist()} m aimed at {np.round(c + d, 3).tolist()} m needs the base at "
                    f"{np.round(base, 3).tolist()} m, tilted {float(tilt_deg(R)):.1f} deg: {str(exc).split(': ', 1)[-1]}"
                ) from None
            q = sol.joints_rad
            base = c - R @ self.arm.base_T_cam(q)[:3, 3]
            geom = self.geometry_for(q)
            if not within_anchor_footprint(geom, base):  # its statics would mean nothing: refuse it here
                self._require_base_reachable(geom, c, base)
            tilt = roll_pitch_yaw(R)[:2]
            R_new = base_rotation(geom, base, tilt)
            if rotation_angle_deg(R_new, R) < 1e-6:
                break
            tilts.append(tilt)
            settled.append(roll_pitch_yaw(R_new)[:2])
            roll, pitch = _anderson_step(tilts, settled)
            R = rpy_rotations(roll, pitch, 0.0)
        R = R_new
        base = c - R @ self.arm.base_T_cam(q)[:3, 3]
        self._require_base_reachable(geom, c, base)
        R = base_rotation(geom, base, roll_pitch_yaw(R)[:2])
        world_T_cam = make_transform(R, base) @ self.arm.base_T_cam(q)
        lengths = np.linalg.norm(cable_vectors(geom.body, base[None], R[None])[0][0], axis=-1)  # at R, solved once
        return ShotSolution(base, q, lengths, world_T_cam, R, geom.com_m)

    @staticmethod
    def _require_base_reachable(geom: CableRobotGeometry, c: np.ndarray, base: np.ndarray) -> None:
        """`LimitError` naming the viewpoint and the base position if the base cannot go there."""
        try:
            require_reachable(geom, base)
        except LimitError as exc:
            raise LimitError(
                f"viewpoint {np.round(c, 3).tolist()} m needs the base at "
                f"{np.round(base, 3).tolist()} m: {exc}"
            ) from None

    def pose_from_encoders(self, cable_lengths: np.ndarray, joints_rad: np.ndarray, initial_xyz_m=None,
                           tilt_rad: tuple[float, float] | None = None, tilt_source: str = "model") -> MeasuredPose:
        """The camera pose from measured cable lengths (4,) m and joint angles (J,) rad. `tilt_rad`
        (roll, pitch) measured on the base sets its vertical (`level_to_measured`); `tilt_source`
        names where it came from."""
        q = np.asarray(joints_rad, dtype=np.float64)
        lengths = np.asarray(cable_lengths, dtype=np.float64)
        base, R = base_pose_from_lengths(self.geometry_for(q), lengths, initial_xyz_m, residual_tol_m=self.fk_residual_tol_m)
        if tilt_rad is not None:
            R = level_to_measured(R, tilt_rad)
        elif tilt_source != "model":
            raise ValueError(f"tilt_source {tilt_source!r} given without a measured tilt")
        world_T_cam = make_transform(R, base) @ self.arm.base_T_cam(q)
        tilt = None if tilt_rad is None else (float(tilt_rad[0]), float(tilt_rad[1]))
        return MeasuredPose(world_T_cam, base, q, lengths, R, tilt_source, tilt)

    def tag_uncertainty(self, measured: MeasuredPose) -> TagUncertainty:
        """How far the tag `measured` can be off because the body's centre of mass is known only
        to `com_sigma_m` per axis: the tag recomputed with the centre moved by one sigma along
        each base axis (one batched statics solve, linear at this scale), the covariance of the
        three changes. With a measured tilt only the heading (and the base position) stays the
        model's, so the sensor's tag comes out tighter by the same computation."""
        if self.com_sigma_m <= 0 or self.cable.com_m is None:
            return TagUncertainty(0.0, 0.0)
        q = measured.joints_rad
        geom = self.geometry_for(q)
        body_share = 1.0 - self.arm_mass_kg / self.cable.base_mass_kg  # the body's part of the centre
        com = geom.com_m[None] + body_share * self.com_sigma_m * np.eye(3)
        eq = statics.settle(geom.body, np.broadcast_to(measured.cable_lengths_m, (3, 4)), com,
                            np.broadcast_to(measured.base_xyz_m, (3, 3)),
                            np.broadcast_to(rotvec_from_rotation(measured.world_R_base), (3, 3)))
        base_T_cam = self.arm.base_T_cam(q)
        d_pos, d_rot = np.zeros((3, 3)), np.zeros((3, 3))
        for k in range(3):
            R = eq.R[k] if measured.tilt_rad is None else level_to_measured(eq.R[k], measured.tilt_rad)
            T = make_transform(R, eq.p_m[k]) @ base_T_cam
            d_pos[k] = T[:3, 3] - measured.world_T_cam[:3, 3]
            d_rot[k] = rotvec_from_rotation(measured.world_T_cam[:3, :3].T @ T[:3, :3])
        if not (np.all(np.isfinite(d_pos)) and np.all(np.isfinite(d_rot))):
            raise LimitError(f"the statics do not settle the base at {np.round(measured.base_xyz_m, 3).tolist()} m "
                             f"with its centre of mass moved by {self.com_sigma_m} m")
        # covariance = sum over the axes of d d^T; its mean diagonal is the per-axis variance
        return TagUncertainty(float(np.sqrt(np.sum(d_pos**2) / 3.0)), float(np.degrees(np.sqrt(np.sum(d_rot**2) / 3.0))))
