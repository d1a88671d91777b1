"""Focal length from fundamental matrices: Mendonca-Cipolla and the prior-rotation estimator."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.errors import InputError
from reconstruct.focal import essential_rotation_angles_deg, focal_from_fundamentals, focal_from_prior_rotations
from rig.core.geometry import invert_transform, look_at, rotation_angle_deg, skew

F_TRUE = 700.0
PRINCIPAL = np.array([320.0, 240.0])


def _K(f: float) -> np.ndarray:
    return np.array([[f, 0, PRINCIPAL[0]], [0, f, PRINCIPAL[1]], [0, 0, 1.0]])


def _ring(num: int, step_deg: float, rng) -> list[np.ndarray]:
    """world_T_cam of a ring of cameras 0.3 m from the origin looking at it (a plant scan),
    with a small random wobble (orbital motion)."""
    poses = []
    for k in range(num):
        a = np.radians(k * step_deg)
        centre = np.array([0.3 * np.cos(a), 0.3 * np.sin(a), 0.1 + rng.normal(0, 0.002)])
        poses.append(look_at(centre, rng.normal(0, 0.003, 3)))
    return poses


def _fundamental(world_T_a, world_T_b, K):
    b_T_a = invert_transform(world_T_b) @ world_T_a
    E = skew(b_T_a[:3, 3]) @ b_T_a[:3, :3]
    Ki = np.linalg.inv(K)
    return Ki.T @ E @ Ki


def test_essential_rotation_angles_pick_the_relative_rotation_not_its_twisted_pair():
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(8, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles_true = rng.uniform(2.0, 60.0, 8)
    Rs = Rotation.from_rotvec(axes * np.radians(angles_true)[:, None]).as_matrix()
    Es = np.array([skew(rng.normal(size=3)) @ R for R in Rs])
    np.testing.assert_allclose(essential_rotation_angles_deg(Es), angles_true, atol=1e-6)


def test_prior_rotations_recover_the_focal_of_a_ring_scan_despite_a_mount_offset():
    rng = np.random.default_rng(0)
    poses = _ring(24, 6.0, rng)
    # the tags describe the kinematics: the real camera sits 3 degrees and 1 cm off
    mount = np.eye(4)
    mount[:3, :3] = Rotation.from_rotvec(np.radians([2.0, -2.0, 1.0])).as_matrix()
    mount[:3, 3] = [0.01, 0.0, -0.005]
    tags = [T @ invert_transform(mount) for T in poses]
    Fs, angles = [], []
    for i in range(len(poses)):
        for j in (i + 1, i + 2, i + 3):
            if j < len(poses):
                Fs.append(_fundamental(poses[i], poses[j], _K(F_TRUE)))
                angles.append(rotation_angle_deg(tags[i][:3, :3], tags[j][:3, :3]))
    f, cost = focal_from_prior_rotations(Fs, angles, np.ones(len(Fs)), PRINCIPAL, 640, (0.3, 3.0))
    assert f == pytest.approx(F_TRUE, rel=0.005)
    assert cost < 0.05


def test_mendonca_cipolla_recovers_a_general_motion_focal():
    rng = np.random.default_rng(0)
    Fs = []
    for _ in range(5):
        R = Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix()
        Ki = np.linalg.inv(_K(F_TRUE))
        Fs.append(Ki.T @ skew(rng.normal(size=3)) @ R @ Ki)
    f, cost = focal_from_fundamentals(Fs, [1] * 5, PRINCIPAL, 640, (0.3, 3.0))
    assert f == pytest.approx(F_TRUE, rel=0.005) and cost < 1e-3


def test_focal_search_inputs_are_checked():
    F = np.eye(3)
    with pytest.raises(InputError, match="weights"):
        focal_from_fundamentals([F, F], [1.0], PRINCIPAL, 640, (0.3, 3.0))
    with pytest.raises(InputError, match="prior angles"):
        focal_from_prior_rotations([F, F], [5.0], [1.0, 1.0], PRINCIPAL, 640, (0.3, 3.0))
    assert focal_from_prior_rotations([], [], [], PRINCIPAL, 640, (0.3, 3.0))[0] is None
