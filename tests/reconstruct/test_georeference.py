"""Position priors put the incremental model into their frame by the similarity of the camera
centres (poses, landmarks and the initial state alike); collinear centres leave it as it was and
say why."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.backend import BackEndResult
from reconstruct.georeference import georeference
from reconstruct.types import Landmarks, Track
from rig.core.geometry import make_transform, rotation_from_rotvec


def test_georeference_maps_poses_and_points_onto_the_gps_centres():
    rng = np.random.default_rng(3)
    local = [make_transform(rotation_from_rotvec(rng.normal(0, 0.05, 3)), rng.normal(0, 1, 3)) for _ in range(5)]
    points = rng.normal(0, 1, (20, 3))
    S = make_transform(rotation_from_rotvec(np.array([0.1, -0.2, 2.5])), np.array([30.0, -12.0, 40.0]))
    scale = 13.6
    tagged = [S @ make_transform(T[:3, :3], scale * T[:3, 3]) for T in local]
    gps = [make_transform(np.eye(3), T[:3, 3]) for T in tagged] + [np.eye(4)]  # positions only
    landmarks = Landmarks(points, np.zeros((20, 3), np.uint8), tuple(Track(np.array([[0, k]])) for k in range(20)))
    back = BackEndResult("incremental", tuple(local) + (None,), tuple(local) + (None,), points.copy(), landmarks, (),
                         {5: "not registered"})
    out = georeference(back, gps, 3.0)
    assert out.georeference["applied"] and out.georeference["scale"] == pytest.approx(scale)
    assert out.georeference["cameras"] == 5 and out.georeference["centre_residual_max_m"] < 1e-9
    for T, want in zip(out.world_T_cams[:5], tagged):
        np.testing.assert_allclose(T, want, atol=1e-9)
    assert out.world_T_cams[5] is None and out.initial_world_T_cams[5] is None
    np.testing.assert_allclose(out.landmarks.points_world, scale * points @ S[:3, :3].T + S[:3, 3], atol=1e-9)
    np.testing.assert_allclose(out.initial_points_world, out.landmarks.points_world, atol=1e-9)

def test_collinear_centres_leave_the_model_and_say_why():
    local = [make_transform(np.eye(3), np.array([0.1 * k, 0.0, 0.0])) for k in range(5)]
    back = BackEndResult("incremental", tuple(local), tuple(local), np.zeros((0, 3)),
                         Landmarks(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), ()), (), {})
    line = [make_transform(np.eye(3), np.array([k, 0.0, 0.0])) for k in range(5)]
    same = georeference(back, line, 3.0)
    assert not same.georeference["applied"] and "collinear" in same.georeference["reason"]
    assert same.world_T_cams is back.world_T_cams


def _strip(rng, flip: np.ndarray, n: int = 8, jitter_m: float = 0.01):
    """A nadir camera strip along east at 40 m (cameras look down, image-up along the flight) in a
    local model frame rotated by `flip` and scaled by 1/10, with its fixes jittered by `jitter_m`."""
    down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # x east, y south, z down
    truth = [make_transform(down, np.array([5.0 * k, 0.0, 40.0])) for k in range(n)]
    local = [make_transform(flip @ T[:3, :3], flip @ (T[:3, 3] + rng.normal(0, 0.02, 3)) / 10.0) for T in truth]
    fixes = [make_transform(np.eye(3), T[:3, 3] + rng.normal(0, jitter_m, 3)) for T in truth]
    back = BackEndResult("incremental", tuple(local), tuple(local), np.zeros((0, 3)),
                         Landmarks(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), ()), (), {})
    return back, fixes


@pytest.mark.parametrize("seed, jitter_m", [(0, 0.01), (1, 0.01), (2, 0.01), (3, 0.01), (4, 3.0), (5, 3.0), (6, 3.0)])
def test_a_single_straight_strip_is_turned_so_that_its_cameras_look_down(seed, jitter_m):
    """A straight strip leaves the turn about the flight line to the fixes' noise: the model came
    out with its cameras looking up and the ground 38 m above them. With GPS at its 3 m noise the
    35 m strip is no line by its shape, only against that noise."""
    rng = np.random.default_rng(seed)
    flip = rotation_from_rotvec(rng.normal(0, 2.0, 3))
    back, fixes = _strip(rng, flip, jitter_m=jitter_m)
    out = georeference(back, fixes, 3.0)
    down = -0.999 if jitter_m < 0.1 else -0.95  # 3 m fixes on a 35 m line tilt it by degrees; up was the fault
    for T in out.world_T_cams:
        assert T[2, 2] < down, T  # the optical axis points down
    g = out.georeference
    assert g["applied"] and g["along_one_line"] and g["roll_about_line"] == "the cameras' reversed optical axis"
    assert g["centre_residual_median_m"] < 3 * jitter_m + 0.02 and "misfit" not in g


def test_a_fix_far_off_is_reported_as_a_misfit():
    rng = np.random.default_rng(7)
    back, fixes = _strip(rng, np.eye(3))
    assert "misfit" not in georeference(back, fixes, 3.0).georeference
    fixes[3][:3, 3] += [0.0, 0.0, -400.0]  # a photo without GPSAltitude was read as 0 m
    g = georeference(back, fixes, 3.0).georeference
    assert "more than 3 x the fixes' 3 m: a fix or the model is wrong" in g["misfit"], g


@pytest.mark.parametrize("section, problem", [
    ({"applied": False, "reason": "2 registered cameras: need at least 3 points"},
     "not georeferenced (2 registered cameras: need at least 3 points): the model is in its own frame"),
    ({"applied": True, "roll_about_line": "undetermined: no camera direction is consistent across the line"},
     "its turn about the line undetermined: no camera direction is consistent across the line"),
    ({"applied": True, "misfit": "the median camera centre is 59.7 m from its GPS fix, more than 3 x the fixes' 3 m"},
     "georeference: the median camera centre is 59.7 m from its GPS fix"),
])
def test_a_georeference_not_made_or_not_trusted_makes_the_run_partial(section, problem):
    """Exit 0 and 'the pose priors' world frame (a drone stack: east-north-up)' for a model that
    the fixes never moved, or moved 2 700 km off."""
    from reconstruct.outcome import PARTIAL, reconstruction_outcome

    outcome = reconstruction_outcome({"registration": {"num_registered": 5}, "georeference": section})
    assert outcome.status == PARTIAL and any(problem in p for p in outcome.problems), outcome.problems
