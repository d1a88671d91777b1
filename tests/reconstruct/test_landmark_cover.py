"""The observation cover of a full bundle round: per-camera share, minimum, pair links, spread."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.errors import InputError
from reconstruct.landmark_cover import COVER_GRID, _cells, cover_observations

NUM_CAMERAS = 40
SIZE = np.tile([640.0, 480.0], (NUM_CAMERAS, 1))


def _problem(seed: int = 0, num_points: int = 4000):
    """Tracks over 2-9 consecutive cameras of a ring (as a circle plan's), uniform pixels; a few
    cameras see only a handful of landmarks, and cameras 0 and 20 share exactly one."""
    rng = np.random.default_rng(seed)
    cams, pts = [], []
    for p in range(num_points):
        first = int(rng.integers(NUM_CAMERAS))
        length = int(rng.integers(2, 10))
        cams.append((first + np.arange(length)) % NUM_CAMERAS)
        pts.append(np.full(length, p))
    cams.append(np.array([0, 20]))
    pts.append(np.array([num_points, num_points]))
    obs_cam, obs_point = np.concatenate(cams).astype(np.int64), np.concatenate(pts).astype(np.int64)
    obs_px = rng.uniform([0, 0], [640, 480], (obs_cam.size, 2))
    errors = rng.uniform(0.1, 2.0, num_points + 1)
    return obs_cam, obs_point, obs_px, errors


def _pairs(obs_cam, obs_point, mask):
    out = set()
    for p in np.unique(obs_point[mask]):
        c = np.unique(obs_cam[mask & (obs_point == p)])
        out.update((int(a), int(b)) for i, a in enumerate(c) for b in c[i + 1:])
    return out


def test_cover_keeps_a_share_per_camera_spread_over_the_image_and_every_pair_linked():
    obs_cam, obs_point, obs_px, errors = _problem()
    per_camera, k = 60, 25
    keep = cover_observations(obs_cam, obs_point, obs_px, SIZE, errors.size, errors, per_camera, k)
    per_cam = np.bincount(obs_cam[keep], minlength=NUM_CAMERAS)
    assert per_cam.min() >= k
    pairs_all = _pairs(obs_cam, obs_point, np.ones_like(keep))
    assert keep.sum() <= NUM_CAMERAS * per_camera + 2 * len(pairs_all) + 2 * NUM_CAMERAS * k
    assert keep.sum() < 0.2 * keep.size  # the whole problem has ~11 times the per-camera share
    assert _pairs(obs_cam, obs_point, keep) == pairs_all  # incl. the one landmark 0 and 20 share
    kept_per_point = np.bincount(obs_point[keep], minlength=errors.size)
    assert not np.any(kept_per_point == 1)
    cells = _cells(obs_cam, obs_px, SIZE)
    for c in range(NUM_CAMERAS):
        covered = np.unique(cells[keep & (obs_cam == c)]).size
        assert covered >= 0.9 * COVER_GRID[0] * COVER_GRID[1], (c, covered)  # a random pick: 30-38 of 48


def test_cover_prefers_long_then_low_error_tracks():
    obs_cam, obs_point, obs_px, errors = _problem(1)
    keep = cover_observations(obs_cam, obs_point, obs_px, SIZE, errors.size, errors, 40, 10)
    lengths = np.bincount(obs_point, minlength=errors.size)
    taken = np.bincount(obs_point[keep], minlength=errors.size) > 0
    assert lengths[taken].mean() > lengths.mean() + 1.5
    long = lengths >= 8
    assert errors[taken & long].mean() < errors[~taken & long].mean()


def test_camera_with_few_landmarks_keeps_its_minimum():
    obs_cam, obs_point, obs_px, errors = _problem(2)
    # camera 7 loses all but 12 of its landmarks: each of those is shared with camera 8
    sees7 = np.unique(obs_point[obs_cam == 7])
    dropped = np.isin(obs_point, sees7[12:]) & (obs_cam == 7)
    obs_cam, obs_point, obs_px = obs_cam[~dropped], obs_point[~dropped], obs_px[~dropped]
    keep = cover_observations(obs_cam, obs_point, obs_px, SIZE, errors.size, errors, 50, 20)
    assert np.bincount(obs_cam[keep], minlength=NUM_CAMERAS)[7] == 12


def test_cover_rejects_bad_arguments():
    obs_cam, obs_point, obs_px, errors = _problem(3, 50)
    with pytest.raises(InputError, match="per_camera"):
        cover_observations(obs_cam, obs_point, obs_px, SIZE, errors.size, errors, 10, 11)
    with pytest.raises(InputError, match="point_error_px"):
        cover_observations(obs_cam, obs_point, obs_px, SIZE, errors.size, errors[:-1], 10, 5)
