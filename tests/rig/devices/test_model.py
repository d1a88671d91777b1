"""The whole rig model: viewpoint -> (base position, joints) -> cable lengths -> forward
kinematics from the encoders gives back the same camera pose, over the workspace."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rig.devices.config import default_rig_config
from rig.core.errors import LimitError
from rig.devices.model import RigModel
from rig.core.geometry import rotation_angle_deg

_RIG = default_rig_config()
MODEL = RigModel.from_sections(_RIG.cable, _RIG.arm)


@settings(max_examples=150, deadline=None)
@given(
    x=st.floats(0.5, 1.9),
    y=st.floats(0.4, 1.0),
    az=st.floats(-math.pi, math.pi),
    radius=st.floats(0.15, 0.45),
    height=st.floats(0.05, 0.35),
)
# a base near the frame's edge: the statics, started under the anchors' centroid, had left cable 0
# slack; they now start at the level base's position for the lengths
@example(x=0.5, y=0.7265625, az=1.0625, radius=0.40625, height=0.34375)
def test_viewpoint_round_trip_through_encoders(x, y, az, radius, height):
    target = np.array([x, y, 0.04])
    centre = target + np.array([radius * math.cos(az), radius * math.sin(az), height])
    try:
        sol = MODEL.solve_viewpoint(centre, target)
    except LimitError as exc:  # outside the workspace or a joint range: must name the target and the limit
        msg = str(exc)
        assert "viewpoint" in msg or "cannot aim from" in msg
        assert "outside" in msg or "tension" in msg or "limit" in msg
        return
    measured = MODEL.pose_from_encoders(sol.cable_lengths_m, sol.joints_rad)
    np.testing.assert_allclose(measured.base_xyz_m, sol.base_xyz_m, atol=1e-7)
    np.testing.assert_allclose(measured.world_T_cam[:3, 3], centre, atol=1e-7)
    assert rotation_angle_deg(measured.world_T_cam[:3, :3], sol.world_T_cam[:3, :3]) < 1e-5


def test_base_outside_frame_refused_with_target_and_limit():
    with pytest.raises(LimitError, match=r"viewpoint \[2.5, 0.7, 0.2\] m needs the base at .*x .* outside"):
        MODEL.solve_viewpoint(np.array([2.5, 0.7, 0.2]), np.array([2.2, 0.7, 0.0]))


def test_pan_gap_of_the_servo_is_named():
    """A full-turn pan servo reaches [-180, 179.91] deg: a view needing pan 179.999 deg is refused
    naming the pan joint (not some other, worse aim)."""
    target = np.array([1.0, 1.0, 0.04])
    centre = target + np.array([0.25 * math.cos(-1e-5), 0.25 * math.sin(-1e-5), 0.25])
    with pytest.raises(LimitError, match=r"joint 'pan' \(servo 1\) needs -180.00 deg"):
        MODEL.solve_viewpoint(centre, target)


def test_tag_uncertainty_follows_the_centre_of_mass_uncertainty():
    """The tag's sigmas are the pose's response to the centre of mass moved by its stated
    uncertainty: none when it is exact, half for half the uncertainty (linear at this scale), and
    a measured tilt leaves only the heading's share of the rotation."""
    import dataclasses

    sol = MODEL.solve_viewpoint(np.array([1.35, 0.7, 0.25]), np.array([1.2, 0.7, 0.05]))
    pose = MODEL.pose_from_encoders(sol.cable_lengths_m, sol.joints_rad, sol.base_xyz_m)
    full = MODEL.tag_uncertainty(pose)
    assert MODEL.com_sigma_m == 0.02 and full.rotation_sigma_deg > 1.0 and full.position_sigma_m > 0.001, full
    half = dataclasses.replace(MODEL, com_sigma_m=0.01).tag_uncertainty(pose)
    assert half.rotation_sigma_deg == pytest.approx(full.rotation_sigma_deg / 2, rel=0.05)
    assert half.position_sigma_m == pytest.approx(full.position_sigma_m / 2, rel=0.05)
    exact = dataclasses.replace(MODEL, com_sigma_m=0.0).tag_uncertainty(pose)
    assert (exact.position_sigma_m, exact.rotation_sigma_deg) == (0.0, 0.0)
    roll_pitch = (0.1, -0.05)
    sensed = MODEL.pose_from_encoders(sol.cable_lengths_m, sol.joints_rad, sol.base_xyz_m, tilt_rad=roll_pitch,
                                      tilt_source="imu:test")
    assert MODEL.tag_uncertainty(sensed).rotation_sigma_deg < 0.6 * full.rotation_sigma_deg
