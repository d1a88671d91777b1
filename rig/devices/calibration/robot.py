"""Kinematic calibration of the cable robot from reconstructions (closing the loop).

A reconstruction's refined camera poses (RECON_DIR/cameras.json) are measurements of where the
camera really was; the stack's manifest holds the encoder readings of each shot (cable_lengths_m,
joints_rad). `calibrate_robot` fits the rig's kinematic parameters so that the model's pose from
the encoders matches the reconstruction, by least squares over every image of every
reconstruction:

- anchor positions (world frame), horizontally, with the gauge fixed the way the world frame is
  defined: anchor 0 is the origin corner and anchor 1 lies along its x axis, so anchor 0 and
  anchor 1's y stay. The anchors' heights stay the rig file's (measure them with a level): tilting
  the anchors' plane is a tilt of gravity relative to the rig, which the base's equilibrium sees
  only as a horizontal shift of its centre of mass, so the poses cannot tell the two apart;
- the centre-of-mass offset (base frame), which sets the base's tilt;
- the drum scale (cable per controller millimetre);
- the camera mount (nominal_cam_T_cam, a rotation vector and a translation);
- and a rigid transform recon_T_world per reconstruction, because a reconstruction whose gauge came from the
  tags sits wherever the tags' mean error put it.

Pure computation on arrays; `load_observations` reads the JSON files (no reconstruct import).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import least_squares

from rig.core.atomic import atomic_write_text
from rig.core.configio import to_plain
from rig.core.errors import CalibrationError
from rig.core.jsonfile import read_json_object
from rig.core.geometry import TOOL_R_CAM, rot_rpy_deg, rotation_from_rotvec, rotvec_from_rotation
from rig.devices.cable import statics
from rig.devices.cable.kinematics import cable_lengths_m, level_start_m
from rig.devices.config import RigConfig
from rig.devices.config import cable_geometry
from rig.devices.model import RigModel

logger = logging.getLogger(__name__)

ROTATION_WEIGHT_M_PER_RAD = 0.1  # 1 degree of rotation residual weighs like 1.7 mm of position
# (anchor, axis) fitted: anchor 0 and anchor 1's y fix the frame; the heights stay (see the module doc)
_FREE_ANCHOR_COORDS = [(1, 0), (2, 0), (2, 1), (3, 0), (3, 1)]


@dataclass(frozen=True, slots=True)
class Observations:
    """N shots. recon_T_cam: (N, 4, 4) refined poses; cable_lengths_m: (N, 4) and joints_rad
    (N, J) encoder readings; names: (N,) "RECON_DIR:image" for messages; recon_index: (N,) int,
    which reconstruction (its own frame) each shot belongs to."""

    recon_T_cam: np.ndarray
    cable_lengths_m: np.ndarray
    joints_rad: np.ndarray
    names: tuple[str, ...]
    recon_index: np.ndarray


def _entries(doc: dict, key: str, path: Path) -> list[dict]:
    """`doc[key]`, a list of objects; CalibrationError naming the file and the key otherwise."""
    entries = doc.get(key)
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise CalibrationError(f"{path}: {key} must be a list of objects, got {entries!r:.80}")
    return entries


def _stack_dir(recon_dir: Path) -> Path:
    report = recon_dir / "report.json"
    if report.is_file():
        inputs = read_json_object(report, "the reconstruction's report", CalibrationError).get("input")
        source = inputs.get("source") if isinstance(inputs, dict) else None
        if isinstance(source, str) and source and (Path(source) / "manifest.json").is_file():
            return Path(source)
    if (recon_dir.parent / "manifest.json").is_file():
        return recon_dir.parent
    raise CalibrationError(f"{recon_dir}: cannot find the stack it reconstructs (report.json input.source, or its parent)")


MAX_CABLE_M = 100.0  # a cable reading beyond this is no rig's
# what a real correction stays within: pose residuals of a metric reconstruction, and the size of
# an assembly error (an anchor mounted off, a drum of another radius)
PLAUSIBLE = {"position_mm": 10.0, "rotation_deg": 1.0, "anchor_mm": 100.0, "drum_scale": 0.05}


def load_observations(recon_dirs: list[Path]) -> Observations:
    """Registered images of each reconstruction with their encoder readings from the stack's
    manifest (matched by image file name)."""
    poses, lengths, joints, names, which = [], [], [], [], []
    seen: dict[Path, Path] = {}
    for recon in map(Path, recon_dirs):  # the same images twice would count as twice the evidence
        if recon.resolve() in seen:
            raise CalibrationError(f"{recon}: the same reconstruction as {seen[recon.resolve()]}, given twice")
        seen[recon.resolve()] = recon
    for r, recon in enumerate(map(Path, recon_dirs)):
        path = recon / "cameras.json"
        if not path.is_file():
            raise CalibrationError(f"{recon}: no cameras.json (is it a reconstruction's output directory?)")
        cameras = _entries(read_json_object(path, "the cameras", CalibrationError), "cameras", path)
        stack = _stack_dir(recon)
        mpath = stack / "manifest.json"
        by_name = {Path(str(rec.get("file"))).name: rec for rec in _entries(read_json_object(mpath, "the stack's manifest", CalibrationError),
                                                                          "images", mpath)}
        for k, cam in enumerate(cameras):
            if not isinstance(cam.get("registered"), bool):
                raise CalibrationError(f"{path}: cameras[{k}].registered is {cam.get('registered')!r}, not true or false")
            if not cam["registered"]:
                continue
            rec = by_name.get(Path(str(cam.get("name"))).name)
            if rec is None or "cable_lengths_m" not in rec or "joints_rad" not in rec:
                raise CalibrationError(f"{path}: cameras[{k}] {cam.get('name')!r}: no encoder readings in {mpath}")
            try:
                pose = np.array(cam.get("world_T_cam"), dtype=np.float64).reshape(4, 4)
                length, joint = (np.array(rec[key], dtype=np.float64).ravel() for key in ("cable_lengths_m", "joints_rad"))
            except (TypeError, ValueError):
                raise CalibrationError(f"{path}: cameras[{k}] {cam.get('name')!r}: its world_T_cam (4x4) or the "
                                       f"manifest's cable_lengths_m / joints_rad are not numeric") from None
            if not (np.isfinite(pose).all() and np.isfinite(length).all() and np.isfinite(joint).all()):
                raise CalibrationError(f"{path}: cameras[{k}] {cam.get('name')!r}: pose or encoder readings are not finite")
            R = pose[:3, :3]
            if not (np.allclose(R.T @ R, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0
                    and np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0])):
                raise CalibrationError(f"{path}: cameras[{k}] {cam.get('name')!r}: world_T_cam is not a rigid "
                                       "transform (its rotation is not orthonormal, or its last row is not 0 0 0 1)")
            if length.shape != (4,) or not np.all(length > 0) or not np.all(length < MAX_CABLE_M):
                raise CalibrationError(f"{mpath}: {cam.get('name')!r}: cable_lengths_m must be 4 lengths in "
                                       f"(0, {MAX_CABLE_M:g}) m, got {length.tolist()}")
            if lengths and (length.shape != lengths[0].shape or joint.shape != joints[0].shape):
                raise CalibrationError(f"{path}: cameras[{k}] {cam.get('name')!r}: {length.size} cable lengths and "
                                       f"{joint.size} joints, where {names[0]} has {lengths[0].size} and {joints[0].size}")
            poses.append(pose)
            lengths.append(length)
            joints.append(joint)
            names.append(f"{recon}:{cam['name']}")
            which.append(r)
    if len(poses) < 12:
        raise CalibrationError(f"{len(poses)} registered images in {', '.join(map(str, recon_dirs))}: need at least 12")
    return Observations(np.array(poses), np.array(lengths, dtype=np.float64), np.array(joints, dtype=np.float64),
                        tuple(names), np.array(which, dtype=int))


@dataclass(frozen=True, slots=True)
class RobotParameters:
    """anchors_m (4, 3) world; com_offset_m (3,) base frame; drum_scale; mount_rotvec (3,) and
    mount_xyz_m (3,): nominal_cam_T_cam; recon_T_world (R, 4, 4), one per reconstruction."""

    anchors_m: np.ndarray
    com_offset_m: np.ndarray
    drum_scale: float
    mount_rotvec: np.ndarray
    mount_xyz_m: np.ndarray
    recon_T_world: np.ndarray


@dataclass(frozen=True, slots=True)
class CalibrationResult:
    """Fitted parameters, the per-image residuals before and after (position m, rotation deg,
    each (N,), after the best rigid alignment for "before"), the singular values of the scaled
    Jacobian per parameter name (small = weakly identifiable) and the corrected rig."""

    params: RobotParameters
    before_position_m: np.ndarray
    before_rotation_deg: np.ndarray
    after_position_m: np.ndarray
    after_rotation_deg: np.ndarray
    sensitivity: dict[str, float]
    corrected: RigConfig


class CalibrationProblem:
    """The fit's parameter vector (`names`: offsets from the rig file, then one gauge per
    reconstruction) <-> `RobotParameters`, and the batched prediction of every camera pose from
    them; `residual(x)` is what `calibrate_robot` minimises, public so that the model can be
    evaluated at known parameters."""

    names = ([f"anchor{a}.{'xyz'[i]}" for a, i in _FREE_ANCHOR_COORDS] + ["com.x", "com.y", "com.z", "drum_scale"]
             + [f"mount.r{'xyz'[i]}" for i in range(3)] + [f"mount.{'xyz'[i]}" for i in range(3)])

    def __init__(self, rig: RigConfig, obs: Observations) -> None:
        self.rig, self.obs = rig, obs
        self.model = RigModel.from_sections(rig.cable, rig.arm)
        self.park_lengths_m = cable_lengths_m(cable_geometry(rig.cable), rig.cable.home_xyz_m)
        self.base_T_cam = np.array([self.model.arm.base_T_cam(q) for q in obs.joints_rad])  # (N, 4, 4)
        share = self.model.arm_mass_kg / self.model.cable.base_mass_kg
        self.com_nominal = np.array([self.model.com_m(q) for q in obs.joints_rad])  # (N, 3)
        self.com_share = 1.0 - share  # the body's centre moves the whole centre by this fraction
        self.p_guess = None
        self.n_recon = int(obs.recon_index.max()) + 1
        self.names = CalibrationProblem.names + [f"gauge{r}.{k}" for r in range(self.n_recon)
                                       for k in ("rx", "ry", "rz", "x", "y", "z")]

    def unpack(self, x: np.ndarray) -> RobotParameters:
        anchors = self.model.cable.anchors_m.copy()
        for k, (a, i) in enumerate(_FREE_ANCHOR_COORDS):
            anchors[a, i] += x[k]
        j = len(_FREE_ANCHOR_COORDS)
        G = np.tile(np.eye(4), (self.n_recon, 1, 1))
        for r in range(self.n_recon):
            g = x[j + 10 + 6 * r:j + 16 + 6 * r]
            G[r, :3, :3], G[r, :3, 3] = rotation_from_rotvec(g[:3]), g[3:]
        return RobotParameters(anchors, x[j:j + 3].copy(), float(1.0 + x[j + 3]), x[j + 4:j + 7].copy(),
                               x[j + 7:j + 10].copy(), G)

    def predict(self, prm: RobotParameters) -> np.ndarray:
        """(N, 4, 4) predicted recon_T_cam."""
        body = statics.RigidBase(prm.anchors_m, self.model.cable.attachments_m, self.model.cable.base_mass_kg, np.zeros(3))
        lengths = self.park_lengths_m + prm.drum_scale * (self.obs.cable_lengths_m - self.park_lengths_m)
        com = self.com_nominal + self.com_share * prm.com_offset_m
        if self.p_guess is None:  # the level base's positions: from home, edge shots can settle with a cable slack
            geom = dataclasses.replace(self.model.cable, anchors_m=prm.anchors_m)
            self.p_guess = np.array([level_start_m(geom, shot) for shot in lengths])
        eq = statics.settle(body, lengths, com, self.p_guess)
        self.p_guess = eq.p_m
        world_T_base = np.tile(np.eye(4), (len(lengths), 1, 1))
        world_T_base[:, :3, :3], world_T_base[:, :3, 3] = eq.R, eq.p_m
        mount = np.eye(4)
        mount[:3, :3], mount[:3, 3] = rotation_from_rotvec(prm.mount_rotvec), prm.mount_xyz_m
        return prm.recon_T_world[self.obs.recon_index] @ world_T_base @ self.base_T_cam @ mount

    def residual(self, x: np.ndarray) -> np.ndarray:
        return pose_residual(self.predict(self.unpack(x)), self.obs.recon_T_cam)


def pose_residual(pred: np.ndarray, meas: np.ndarray) -> np.ndarray:
    """Stacked (N * 6,) residual: centre difference (m) and rotation vector of pred^-1 meas (scaled)."""
    dc = meas[:, :3, 3] - pred[:, :3, 3]
    dR = np.einsum("nji,njk->nik", pred[:, :3, :3], meas[:, :3, :3])
    rv = np.array([rotvec_from_rotation(r) for r in dR])
    return np.concatenate([dc, ROTATION_WEIGHT_M_PER_RAD * rv], axis=1).ravel()


def pose_errors(pred: np.ndarray, meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-image centre error (m) and rotation error (deg)."""
    r = pose_residual(pred, meas).reshape(-1, 6)
    return np.linalg.norm(r[:, :3], axis=1), np.degrees(np.linalg.norm(r[:, 3:], axis=1) / ROTATION_WEIGHT_M_PER_RAD)


def corrected_rig(rig: RigConfig, prm: RobotParameters) -> RigConfig:
    """`rig` with the fitted anchors, centre of mass, drum scale and camera mount."""
    cable, arm = rig.cable, rig.arm
    com = tuple(float(c + d) for c, d in zip(cable.body.com_xyz_m, prm.com_offset_m))
    cable = dataclasses.replace(cable, anchors_m=tuple(tuple(float(v) for v in a) for a in prm.anchors_m),
                                body=dataclasses.replace(cable.body, com_xyz_m=com),
                                drum_scale=float(cable.drum_scale * prm.drum_scale))
    # last_T_cam = Trans(xyz) Rot(rpy) TOOL_R_CAM; the corrected one is last_T_cam @ mount.
    R_link = rot_rpy_deg(*arm.camera_rpy_deg)
    R_new = R_link @ TOOL_R_CAM @ rotation_from_rotvec(prm.mount_rotvec) @ TOOL_R_CAM.T
    xyz = np.array(arm.camera_xyz_m) + R_link @ TOOL_R_CAM @ prm.mount_xyz_m
    rpy = np.degrees(statics.roll_pitch_yaw(R_new))
    arm = dataclasses.replace(arm, camera_xyz_m=tuple(float(v) for v in xyz), camera_rpy_deg=tuple(float(v) for v in rpy))
    return dataclasses.replace(rig, cable=cable, arm=arm)


def calibrate_robot(rig: RigConfig, obs: Observations) -> CalibrationResult:
    """Least-squares fit of the robot's kinematic parameters to the reconstructed poses."""
    if obs.joints_rad.shape[1] != len(rig.arm.joints):
        raise CalibrationError(f"{obs.names[0]}: {obs.joints_rad.shape[1]} joint readings per image, but the rig "
                               f"{rig.name!r} has {len(rig.arm.joints)} joints: the stacks are not this rig's")
    problem = CalibrationProblem(rig, obs)
    x0 = np.zeros(len(problem.names))
    # "before": the rig file's model, only the gauges fitted (otherwise the frame offset dominates)
    gauge = slice(len(CalibrationProblem.names), len(x0))
    fit0 = least_squares(lambda g: problem.residual(np.r_[x0[:gauge.start], g]), x0[gauge], x_scale=0.01)
    before = pose_errors(problem.predict(problem.unpack(np.r_[x0[:gauge.start], fit0.x])), obs.recon_T_cam)
    scale = np.r_[np.full(len(_FREE_ANCHOR_COORDS), 0.01), [0.01] * 3, [0.001], [0.01] * 6, np.full(6 * problem.n_recon, 0.01)]
    fit = least_squares(problem.residual, np.r_[x0[:gauge.start], fit0.x], x_scale=scale, method="trf",
                        diff_step=1e-6, xtol=1e-12, ftol=1e-12)
    prm = problem.unpack(fit.x)
    after = pose_errors(problem.predict(prm), obs.recon_T_cam)
    J = fit.jac * scale[None, :]
    _, sing, vt = np.linalg.svd(J, full_matrices=False)
    # per parameter: the smallest singular value among the directions it dominates
    sensitivity = {}
    for k, name in enumerate(problem.names):
        sensitivity[name] = float(sing[int(np.argmax(np.abs(vt[:, k])))])
    logger.info("robot calibration: %d images, %d evaluations", len(obs.names), fit.nfev)
    return CalibrationResult(prm, before[0], before[1], after[0], after[1], sensitivity, corrected_rig(rig, prm))


def implausible(result: CalibrationResult, rig: RigConfig) -> list[str]:
    """Why the fit does not describe a real correction of `rig` (empty when it does): poses it
    leaves far off, or parameters moved further than any assembly error (wrong scale, wrong
    stacks, garbage poses)."""
    problems = []
    pos_mm = 1000.0 * float(np.median(result.after_position_m))
    rot_deg = float(np.median(result.after_rotation_deg))
    if pos_mm > PLAUSIBLE["position_mm"] or rot_deg > PLAUSIBLE["rotation_deg"]:
        problems.append(f"after the fit the median pose is {pos_mm:.1f} mm / {rot_deg:.2f} deg off (more than "
                        f"{PLAUSIBLE['position_mm']:g} mm / {PLAUSIBLE['rotation_deg']:g} deg): the model does not "
                        "explain these poses")
    moved = 1000.0 * np.linalg.norm(result.params.anchors_m - np.asarray(rig.cable.anchors_m), axis=1)
    if moved.max() > PLAUSIBLE["anchor_mm"]:
        problems.append(f"anchor {int(moved.argmax())} moved {moved.max():.0f} mm (more than {PLAUSIBLE['anchor_mm']:g} mm)")
    if abs(result.params.drum_scale - 1.0) > PLAUSIBLE["drum_scale"]:
        problems.append(f"drum scale {result.params.drum_scale:.4f} (more than {PLAUSIBLE['drum_scale']:.0%} from 1)")
    return problems


def write_rig_file(rig: RigConfig, path: str | Path) -> Path:
    """Write `rig` as a rig file (every key explicit; `rig config check` reads it back); a relative
    camera.intrinsics_file is rewritten relative to the new file's folder, so it names the same file."""
    data = to_plain(rig)
    data.pop("source", None)
    intr = (data.get("camera") or {}).get("intrinsics_file")
    if intr and not Path(intr).is_absolute() and Path(str(rig.source)).is_file():  # relative to the rig file
        where = (Path(str(rig.source)).parent / intr).resolve()
        data["camera"]["intrinsics_file"] = os.path.relpath(where, Path(path).resolve().parent)
    text = f"# rig file corrected by `rig calibrate robot` from {rig.source}\n" + yaml.safe_dump(data, sort_keys=False)
    atomic_write_text(Path(path), text)
    return Path(path)
