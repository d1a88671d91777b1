"""Image pair selection from pose priors, frusta, exhaustively and sequentially."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.pairs import (
    FrustumOverlapConfig,
    PosePriorPairsConfig,
    exhaustive_pairs,
    pairs_from_frustum_overlap,
    pairs_from_pose_priors,
    sequential_pairs,
    visible_points,
)


def look_at(centre, target):
    """world_T_cam with +z towards target (world z up)."""
    c, t = np.asarray(centre, float), np.asarray(target, float)
    z = (t - c) / np.linalg.norm(t - c)
    x = np.cross(z, [0, 0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0, 0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, c
    return T


def ring(n, radius=0.4, height=0.3):
    """n cameras on a circle around a plant at the origin, looking at it (like a circular stack)."""
    a = np.radians(np.arange(n) * 360.0 / n)
    return [look_at((radius * np.cos(t), radius * np.sin(t), height), (0, 0, 0.05)) for t in a]


def test_exhaustive_and_sequential():
    assert exhaustive_pairs(4) == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    assert exhaustive_pairs(1) == [] and len(exhaustive_pairs(10)) == 45
    assert sequential_pairs(5, 2) == [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]
    assert sequential_pairs(3, 10) == exhaustive_pairs(3)
    with pytest.raises(ValueError):
        sequential_pairs(5, 0)


def test_pose_priors_on_a_ring_pair_neighbouring_sectors_only():
    cams = ring(24)  # 15 degree sectors, like the paper's stacks
    # k sectors apart = 2 r sin(7.5 k deg): 0.104, 0.207, 0.306 m; axes ~14 deg per sector
    pairs = pairs_from_pose_priors(cams, PosePriorPairsConfig(max_centre_distance_m=0.25, max_axis_angle_deg=40))
    steps = {min((j - i) % 24, (i - j) % 24) for i, j in pairs}
    assert steps == {1, 2}
    assert len(pairs) == 24 * 2
    assert all(i < j for i, j in pairs) and pairs == sorted(pairs)
    # the axis criterion alone cuts opposite views even when centres are close enough
    wide = pairs_from_pose_priors(cams, PosePriorPairsConfig(max_centre_distance_m=1.0, max_axis_angle_deg=50))
    assert (0, 12) not in wide and (0, 1) in wide
    limited = pairs_from_pose_priors(cams, PosePriorPairsConfig(max_centre_distance_m=1.0, max_axis_angle_deg=50,
                                                               max_neighbours=2))
    assert {min((j - i) % 24, (i - j) % 24) for i, j in limited} == {1}


def test_pose_priors_reject_bad_input():
    with pytest.raises(ValueError, match="4, 4"):
        pairs_from_pose_priors([np.eye(3)])
    assert pairs_from_pose_priors([np.eye(4)]) == []


def test_frustum_overlap():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    rng = np.random.default_rng(0)
    plant = rng.uniform([-0.1, -0.1, 0], [0.1, 0.1, 0.2], (500, 3))
    cams = ring(8, radius=0.5)
    far_away = look_at((5.0, 5.0, 0.3), (6.0, 6.0, 0.3))  # looks away from the plant
    cams.append(far_away)
    vis = visible_points(cams[0], K, 640, 480, plant)
    assert vis.all()
    assert not visible_points(far_away, K, 640, 480, plant).any()
    pairs = pairs_from_frustum_overlap(cams, K, 640, 480, plant, FrustumOverlapConfig(min_shared_fraction=0.5))
    assert len(pairs) == 28 and all(8 not in p for p in pairs)
    # a narrow depth window keeps only cameras that see the plant at the same distance
    none = pairs_from_frustum_overlap(cams, K, 640, 480, plant, FrustumOverlapConfig(near_m=0.01, far_m=0.05))
    assert none == []
