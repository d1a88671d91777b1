"""Simulated stacks with exact ground truth for the reconstruction acceptance tests.

`capture_sim_stack` (capture.simulated) runs a plan on the simulated rig (real drivers against
the pty emulators) with a known scene and records the true rendering pose of every shot;
`sim_config` is the shipped sim rig sped up for tests.

`perturb_stack` writes a copy of a stack (images symlinked) whose `world_T_cam` tags carry seeded
isotropic Gaussian noise of a given RMS magnitude: "1 cm / 1 degree" means E|dc|^2 = (1 cm)^2 for
the centre error and E|w|^2 = (1 deg)^2 for the rotation vector w, i.e. per-axis sigmas of
1 cm / sqrt(3) and 1 deg / sqrt(3). The rotation is applied on the right
(world_T_cam @ [Exp(w), 0; 0, 1], camera frame). `pose_prior_sigmas` of the copy are the
per-axis sigmas, which is what the bundle adjustment's diagonal prior noise model means (the
images' own sigmas, which describe the encoder tags' uncertainty, are dropped: the copy's tags
carry the test noise instead).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from capture.simulated import SimStack, capture_sim_stack  # noqa: F401 (the tests' import point)
from capture.stack import read_stack
from rig.devices.config import RigConfig, default_rig_config
from rig.core.geometry import rotation_angle_deg


def sim_config(width_px: int | None = None, prior_sigmas: tuple[float, float] | None = None, **sim) -> RigConfig:
    """The shipped sim rig with simulated time at 400x and optional sim overrides; `width_px`
    downscales the camera (K scaled, same distortion) for faster rendering and matching;
    `prior_sigmas` (position_m, rotation_deg) are written to the stack's pose_prior_sigmas."""
    cfg = default_rig_config()
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, time_scale=400.0, **sim))
    if prior_sigmas is not None:
        cfg = dataclasses.replace(cfg, capture=dataclasses.replace(
            cfg.capture, pose_prior_position_m=prior_sigmas[0], pose_prior_rotation_deg=prior_sigmas[1]))
    if width_px is not None:
        s = width_px / cfg.camera.width_px
        K = np.array(cfg.camera.K, dtype=np.float64)
        K[:2, :2] *= s
        K[:2, 2] = (K[:2, 2] + 0.5) * s - 0.5
        cam = dataclasses.replace(cfg.camera, width_px=int(width_px), height_px=int(round(cfg.camera.height_px * s)),
                                  K=tuple(tuple(float(v) for v in row) for row in K))
        cfg = dataclasses.replace(cfg, camera=cam)
    return cfg


def _rotvec_matrix(w_rad: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(w_rad, dtype=np.float64).reshape(3, 1))[0]


def perturb_stack(src: Path, dst: Path, position_rms_m: float, rotation_rms_deg: float,
                  rng: np.random.Generator) -> dict[int, np.ndarray]:
    """Copy of stack `src` at `dst` with noisy tags (see module doc); returns index -> noisy tag."""
    position_sigma_m = position_rms_m / np.sqrt(3.0)
    rotation_sigma_deg = rotation_rms_deg / np.sqrt(3.0)
    dst.mkdir(parents=True)
    (dst / "images").symlink_to(Path(src).resolve() / "images", target_is_directory=True)
    manifest = json.loads((Path(src) / "manifest.json").read_text())
    noisy = {}
    for rec in manifest["images"]:
        T = np.array(rec["world_T_cam"], dtype=np.float64)
        N = np.eye(4)
        N[:3, :3] = _rotvec_matrix(np.radians(rng.normal(0.0, rotation_sigma_deg, 3)))
        T = T @ N
        T[:3, 3] += rng.normal(0.0, position_sigma_m, 3)
        rec["world_T_cam"] = T.tolist()
        rec["world_T_cam_source"] = "encoders + test noise"
        rec.pop("pose_prior_sigmas", None)
        noisy[int(rec["index"])] = T
    manifest["pose_prior_sigmas"] = {"position_m": position_sigma_m, "rotation_deg": rotation_sigma_deg}
    (dst / "manifest.json").write_text(json.dumps(manifest))
    if (Path(src) / "COMPLETE").exists():
        (dst / "COMPLETE").write_bytes((Path(src) / "COMPLETE").read_bytes())
    return noisy


@dataclass(frozen=True, slots=True)
class PoseErrors:
    """Per registered image: centre error (m) and rotation error (deg) against the truth."""

    centre_m: np.ndarray
    rotation_deg: np.ndarray


def pose_errors(model, stack_dir: Path, truth: dict[int, np.ndarray]) -> PoseErrors:
    """Absolute (no alignment) errors of the model's registered cameras; names map to shot
    indices through the stack manifest."""
    index_of = {Path(im.file).name: im.index for im in read_stack(stack_dir).images}
    c, r = [], []
    for i in model.registered:
        T = model.world_T_cams[i]
        G = truth[index_of[model.image_names[i]]]
        c.append(np.linalg.norm(T[:3, 3] - G[:3, 3]))
        r.append(rotation_angle_deg(T[:3, :3], G[:3, :3]))
    return PoseErrors(np.array(c), np.array(r))


def tag_errors(stack_dir: Path, truth: dict[int, np.ndarray]) -> PoseErrors:
    """Errors of the stack's tags themselves against the truth."""
    c, r = [], []
    for im in read_stack(stack_dir).images:
        G = truth[im.index]
        c.append(np.linalg.norm(im.world_T_cam[:3, 3] - G[:3, 3]))
        r.append(rotation_angle_deg(im.world_T_cam[:3, :3], G[:3, :3]))
    return PoseErrors(np.array(c), np.array(r))
