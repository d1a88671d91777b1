"""Seeded synthetic SfM scenes for the back-end tests (no images: features are projections).

A ~0.2 m object of random points at `target` in the world (not at the origin, like a plant on
the bed), cameras on circles of radius 0.3 m around it looking at it, 640x480, f = 500 px.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rig.core.geometry import invert_transform, look_at, make_transform, rotation_from_rotvec
from rig.core.camera import Intrinsics
from reconstruct.types import Features, TwoViewReport, TwoViewResult

K_TRUE = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
TARGET = np.array([1.2, 0.8, 0.15])


@dataclass
class Scene:
    points_world: np.ndarray  # (P, 3)
    colors_rgb: np.ndarray  # (P, 3) uint8
    world_T_cams: list[np.ndarray]
    intrinsics: Intrinsics
    features: list[Features]
    feature_point: list[np.ndarray]  # per image (N_i,) index of the true point of each feature


def make_scene(seed: int, num_cameras: int = 24, num_points: int = 400, radius_m: float = 0.3,
               elevations_deg: tuple[float, ...] = (35.0,), noise_px: float = 0.5,
               dist: np.ndarray | None = None, roll_deg: float = 0.0) -> Scene:
    rng = np.random.default_rng(seed)
    pts = TARGET + rng.uniform(-0.1, 0.1, (num_points, 3))
    colors = rng.integers(0, 256, (num_points, 3), dtype=np.uint8)
    dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64)
    intr = Intrinsics(K_TRUE.copy(), dist, 640, 480)
    poses, feats, fpoint = [], [], []
    for i in range(num_cameras):
        az = 2 * np.pi * i / num_cameras
        el = np.radians(elevations_deg[i % len(elevations_deg)])
        c = TARGET + radius_m * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        T = look_at(c, TARGET + rng.normal(0, 0.01, 3))
        if roll_deg:
            T = T @ make_transform(rotation_from_rotvec([0, 0, np.radians(roll_deg) * np.sin(3 * az)]), np.zeros(3))
        poses.append(T)
        cam_T_world = invert_transform(T)
        rv, _ = cv2.Rodrigues(cam_T_world[:3, :3])
        px, _ = cv2.projectPoints(pts, rv, cam_T_world[:3, 3], K_TRUE, dist)
        px = px.reshape(-1, 2) + rng.normal(0, noise_px, (num_points, 2))
        inside = (px[:, 0] > 0) & (px[:, 0] < 639) & (px[:, 1] > 0) & (px[:, 1] < 479)
        idx = rng.permutation(np.flatnonzero(inside))
        feats.append(Features(px[idx].copy(), rng.normal(size=(idx.size, 8)).astype(np.float32), colors[idx].copy()))
        fpoint.append(idx.astype(np.int64))
    return Scene(pts, colors, poses, intr, feats, fpoint)


def pair_inliers(scene: Scene, i1: int, i2: int) -> np.ndarray:
    """(L, 2) int64 feature indices of the true correspondences between images i1 and i2."""
    inv2 = {int(p): k for k, p in enumerate(scene.feature_point[i2])}
    rows = [(k, inv2[int(p)]) for k, p in enumerate(scene.feature_point[i1]) if int(p) in inv2]
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


def verified_pairs(scene: Scene, max_gap: int | None = None) -> list[TwoViewResult]:
    """True-match TwoViewResults (poses from the ground truth, unit translation)."""
    n = len(scene.world_T_cams)
    out = []
    for i1 in range(n):
        for i2 in range(i1 + 1, n):
            gap = min(i2 - i1, n - (i2 - i1))
            if max_gap is not None and gap > max_gap:
                continue
            inl = pair_inliers(scene, i1, i2)
            i2_T_i1 = invert_transform(scene.world_T_cams[i2]) @ scene.world_T_cams[i1]
            t = i2_T_i1[:3, 3] / np.linalg.norm(i2_T_i1[:3, 3])
            rep = TwoViewReport(len(inl), 0, len(inl), 0, 1)
            out.append(TwoViewResult(i1, i2, i2_T_i1[:3, :3].copy(), t, inl, rep))
    return out


def perturb_pose(rng: np.random.Generator, T: np.ndarray, position_m: float, rotation_deg: float) -> np.ndarray:
    """T with a right-multiplied random rotation of exactly `rotation_deg` and a centre moved by
    exactly `position_m` in a random direction."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    shift = rng.normal(size=3)
    shift *= position_m / np.linalg.norm(shift)
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ rotation_from_rotvec(axis * np.radians(rotation_deg))
    out[:3, 3] = T[:3, 3] + shift
    return out


def camera_centres(world_T_cams) -> np.ndarray:
    """(N, 3) camera centres in the world of N (4, 4) world_T_cam poses."""
    return np.array([T[:3, 3] for T in world_T_cams])
