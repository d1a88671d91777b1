"""Rigid-body statics of the four-cable base: equilibrium, the tilt it settles at, slack cables,
and the workspace check's tilt and tension limits."""

import dataclasses

import numpy as np
import pytest

from rig.core.errors import LimitError
from rig.devices.cable import statics
from rig.devices.cable.kinematics import base_pose_from_lengths, cable_lengths_m, check_workspace
from rig.devices.config import default_rig_config
from rig.devices.config import cable_geometry

GEOM = cable_geometry(default_rig_config().cable)  # centre of mass 15 cm below the attachments
POINTS = np.array([[1.2, 0.7, 0.6], [1.5, 0.7, 0.6], [1.2, 1.0, 0.6], [0.9, 0.4, 0.7], [1.6, 1.0, 0.5]])


def _level_lengths(p):
    return np.linalg.norm(GEOM.anchors_m[None] - (p[:, None] + GEOM.attachments_m[None]), axis=-1)


def test_inverse_then_forward_returns_the_commanded_pose_in_equilibrium():
    for p in POINTS:
        lengths = cable_lengths_m(GEOM, p)
        base, R = base_pose_from_lengths(GEOM, lengths, p + 0.02)
        np.testing.assert_allclose(base, p, atol=1e-9)
        # the pose balances gravity: sum of cable wrenches = weight and its moment about p
        A, L = statics.wrench_matrix(GEOM.body, base[None], R[None])
        np.testing.assert_allclose(L[0], lengths, atol=1e-12)
        w = statics.gravity_wrench(GEOM.body, R[None], GEOM.com_m[None])[0]
        t = np.linalg.lstsq(A[0], w, rcond=None)[0]
        np.testing.assert_allclose(A[0] @ t, w, atol=1e-9 * GEOM.weight_n)
        assert np.all(t > 0)
        assert abs(statics.roll_pitch_yaw(R[None])[0, 2]) < 1e-9  # yaw stays the world's


def test_off_centre_base_settles_tilted_by_the_issues_order_of_magnitude():
    # lengths commanded for a level base (the old model) settle the base tilted: the centre holds
    # level, 0.3-0.5 m off centre the base tilts about 5-12 degrees with the COM 15 cm down
    eq = statics.settle(GEOM.body, _level_lengths(POINTS), GEOM.com_m[None], POINTS)
    tilt = statics.tilt_deg(eq.R)
    assert tilt[0] < 1e-6
    assert 4.0 < tilt[1] < 6.0 and np.all((tilt[2:] > 9.0) & (tilt[2:] < 13.0)), tilt
    # a centre of mass level with the attachments tilts far more (one cable goes slack at the last point)
    level = dataclasses.replace(GEOM, com_m=np.zeros(3))
    eq0 = statics.settle(level.body, _level_lengths(POINTS), np.zeros((1, 3)), POINTS)
    assert np.all(statics.tilt_deg(eq0.R)[1:] > 2 * tilt[1:])


def test_a_paid_out_cable_goes_slack_and_the_base_hangs_on_three():
    p = POINTS[3]
    lengths = cable_lengths_m(GEOM, p)
    lengths[2] += 0.05
    eq = statics.settle(GEOM.body, lengths[None], GEOM.com_m[None], p[None])
    assert eq.taut[0].tolist() == [True, True, False, True]
    assert eq.tensions_n[0, 2] == 0 and np.all(eq.tensions_n[0, [0, 1, 3]] > 0)
    assert eq.residual[0] < 1e-8
    with pytest.raises(LimitError, match=r"cable 2 is 4\d\.\d+ mm slack"):
        base_pose_from_lengths(GEOM, lengths, p)


def test_workspace_check_bounds_the_tilt_and_names_it():
    p = np.array([1.9, 0.7, 0.3])
    strict = dataclasses.replace(GEOM, max_tilt_deg=5.0)
    check = check_workspace(strict, p)
    assert not check.ok and check.reason.startswith("the base would tilt") and "above the 5.0 deg limit" in check.reason
    ok = check_workspace(GEOM, POINTS[1])
    assert ok.ok and np.all(ok.tensions_n > GEOM.min_tension_n)


def test_rotations_match_the_geometry_helpers():
    rng = np.random.default_rng(0)
    w = rng.normal(0, 0.5, (5, 3))
    from rig.core.geometry import rot_rpy_deg, rotation_from_rotvec

    np.testing.assert_allclose(statics.rotations(w), [rotation_from_rotvec(v) for v in w], atol=1e-12)
    rpy = rng.uniform(-0.5, 0.5, (5, 3))
    R = statics.rpy_rotations(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    np.testing.assert_allclose(R, [rot_rpy_deg(*np.degrees(a)) for a in rpy], atol=1e-12)
    np.testing.assert_allclose(statics.roll_pitch_yaw(R), rpy, atol=1e-12)
