"""`rig calibrate robot`: the robot's kinematic parameters fitted to reconstructed camera poses
recover the simulator's hidden ones.

The shots are circle15deg round every plant of the bed. The encoder readings are what the rig
commands (the rig file's model); the camera's true poses come from the simulator's own physics
(`true_rig_model`: anchor 2 moved 1 cm, the centre of mass 3 cm, the drum scale 0.2 %, the camera
mount 5 mm / 0.5 deg); the "reconstruction" holds those true poses in a frame moved by a rigid
gauge transform (the reconstruction's frame is the tags', not the world's) with 0.3 mm / 0.02 deg
of noise, which is what the bundle adjustment leaves.
"""

import dataclasses
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from capture.plans import load_plan_params, make_plan
from rig.cli import main
from rig.core.geometry import make_transform, rot_rpy_deg, rotation_from_rotvec, rotvec_from_rotation
from rig.devices.cable.kinematics import cable_lengths_m
from rig.devices.calibration.robot import CalibrationProblem, Observations, calibrate_robot, load_observations
from rig.devices.config import default_rig_config, load_rig_config
from rig.devices.config import cable_geometry
from rig.devices.model import RigModel
from rig.devices.sim import true_rig_model

ANCHOR_OFFSET = (0.006, -0.008, 0.0)
HIDDEN = dict(true_com_offset_m=(0.02, 0.01, -0.02), true_anchor_offsets_m=((0, 0, 0), (0, 0, 0), ANCHOR_OFFSET, (0, 0, 0)),
              true_drum_scale=1.002)
MOUNT = make_transform(rot_rpy_deg(0.3, -0.4, 0.0), np.array([0.003, -0.004, 0.0]))
GAUGE = make_transform(rotation_from_rotvec(np.radians([0.1, -0.05, 0.2])), np.array([0.004, -0.003, 0.002]))


def _shots(cfg, viewpoints, rng):
    """Encoder readings (the nominal model's commands) and reconstructed poses (the hidden truth
    under the cable the winches really paid out, seen through MOUNT and GAUGE with noise) of
    (camera centre, target) pairs: lists of joints (J,), cable lengths (4,) and recon_T_cam (4, 4)."""
    nominal = RigModel.from_sections(cfg.cable, cfg.arm)
    truth = true_rig_model(cfg.cable, cfg.arm, cfg.sim)
    park_lengths = cable_lengths_m(cable_geometry(cfg.cable), cfg.cable.home_xyz_m)
    joints, lengths, poses = [], [], []
    for centre, target in viewpoints:
        sol = nominal.solve_viewpoint(np.asarray(centre), np.asarray(target))
        true_lengths = park_lengths + cfg.sim.true_drum_scale * (sol.cable_lengths_m - park_lengths)
        T = truth.pose_from_encoders(true_lengths, sol.joints_rad, sol.base_xyz_m).world_T_cam @ MOUNT
        noise = make_transform(rotation_from_rotvec(np.radians(rng.normal(0, 0.02 / np.sqrt(3), 3))),
                               rng.normal(0, 0.0003 / np.sqrt(3), 3))
        joints.append(sol.joints_rad)
        lengths.append(sol.cable_lengths_m)
        poses.append(GAUGE @ T @ noise)
    return joints, lengths, poses


def _write_reconstructions(tmp_path, cfg, shots_per_plant=None):
    """One stack + reconstruction directory per plant, from the nominal commands and the hidden truth."""
    rng = np.random.default_rng(0)
    dirs = []
    for plant in cfg.plants:
        plan = make_plan(load_plan_params("circle15deg"), plant.id, plant.xyz_m)
        stack = tmp_path / plant.id
        (stack / "reconstruction").mkdir(parents=True)
        images, cameras = [], []
        shots = plan.shots[:shots_per_plant]
        readings = _shots(cfg, [(shot.camera_centre_m, shot.target_m) for shot in shots], rng)
        for k, (q, lengths, T) in enumerate(zip(*readings)):
            name = f"{k:04d}.png"
            images.append({"index": k, "file": f"images/{name}", "cable_lengths_m": lengths.tolist(),
                           "joints_rad": q.tolist()})
            cameras.append({"index": k, "name": name, "registered": True, "world_T_cam": T.tolist()})
        (stack / "manifest.json").write_text(json.dumps({"images": images}))
        recon = stack / "reconstruction"
        (recon / "cameras.json").write_text(json.dumps({"cameras": cameras}))
        (recon / "report.json").write_text(json.dumps({"input": {"source": str(stack)}}))
        dirs.append(recon)
    return dirs


@pytest.mark.slow
def test_calibration_recovers_the_hidden_parameters(tmp_path):
    cfg = default_rig_config()
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, **HIDDEN))
    dirs = _write_reconstructions(tmp_path, cfg, shots_per_plant=20)
    result = calibrate_robot(cfg, load_observations(dirs))
    before, after = np.median(result.before_position_m), np.median(result.after_position_m)
    assert before > 5 * after, (before, after)
    assert np.median(result.before_rotation_deg) > 5 * np.median(result.after_rotation_deg)
    true_anchor = np.array(cfg.cable.anchors_m[2]) + ANCHOR_OFFSET
    assert np.linalg.norm(result.params.anchors_m[2] - true_anchor) < 0.003, result.params.anchors_m
    for i in (0, 1, 3):
        assert np.linalg.norm(result.params.anchors_m[i] - cfg.cable.anchors_m[i]) < 0.003
    # the drum scale is the weakest parameter: with one frame per reconstruction a common scaling of
    # the cable pay-out is partly absorbed by the three gauges (measured: 1.0011 for 1.002)
    assert abs(result.params.drum_scale - 1.002) < 1e-3 and result.params.drum_scale > 1.0
    np.testing.assert_allclose(result.params.com_offset_m, HIDDEN["true_com_offset_m"], atol=0.005)
    np.testing.assert_allclose(result.params.mount_xyz_m, MOUNT[:3, 3], atol=0.002)


@pytest.mark.slow
def test_cli_writes_a_corrected_rig_file_that_loads(tmp_path):
    cfg = default_rig_config()
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, **HIDDEN))
    dirs = _write_reconstructions(tmp_path, cfg, shots_per_plant=20)
    out = tmp_path / "corrected.yaml"
    r = CliRunner().invoke(main, ["calibrate", "robot", *map(str, dirs), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "before:" in r.output and "after:" in r.output and f"wrote {out}" in r.output
    corrected = load_rig_config(out)
    assert corrected.cable.drum_scale == pytest.approx(1.002, abs=1e-3)
    assert np.linalg.norm(np.array(corrected.cable.anchors_m[2]) - np.array(cfg.cable.anchors_m[2]) - ANCHOR_OFFSET) < 0.004


def test_missing_encoder_readings_are_named(tmp_path):
    cfg = default_rig_config()
    dirs = _write_reconstructions(tmp_path, cfg, shots_per_plant=4)
    manifest = json.loads((tmp_path / "plant1" / "manifest.json").read_text())
    del manifest["images"][3]["joints_rad"]
    (tmp_path / "plant1" / "manifest.json").write_text(json.dumps(manifest))
    r = CliRunner().invoke(main, ["calibrate", "robot", str(dirs[0])])
    assert r.exit_code == 2 and "cameras[3] '0003.png': no encoder readings" in r.output, r.output


@pytest.mark.parametrize("text, message", [
    ("{bad", r"cameras.json: cannot read the cameras: Expecting property name"),
    ("[1, 2]", r"cameras.json: the cameras must be a JSON object at the top level, got list"),
    ('{"cameras": 5}', r"cameras.json: cameras must be a list of objects, got 5"),
    ('{"cameras": [{"name": "0000.png", "registered": true, "world_T_cam": "x"}]}',
     r"cameras\[0\] '0000.png': its world_T_cam \(4x4\) or the manifest's cable_lengths_m / joints_rad are not numeric"),
])
def test_a_damaged_cameras_file_is_named(tmp_path, text, message):
    dirs = _write_reconstructions(tmp_path, default_rig_config(), shots_per_plant=4)
    (dirs[0] / "cameras.json").write_text(text)
    r = CliRunner().invoke(main, ["calibrate", "robot", str(dirs[0])])
    assert r.exit_code == 2 and re.search(message, r.output), r.output



# Viewpoints whose base sits near the frame's edge, close to its minimum cable tension: the
# statics started at the home position settle their lengths with a cable wrongly left slack,
# 28 cm from the equilibrium (2 of 3000 reachable viewpoints sampled near the edges).
EDGE_VIEWPOINTS = [((0.506, 0.277, 0.3235), (0.474, 0.123, 0.04)), ((1.977, 0.33, 0.34), (2.047, 0.182, 0.04))]


def test_edge_shots_meet_the_model_from_its_first_evaluation():
    cfg = default_rig_config()
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, **HIDDEN))
    plant = cfg.plants[1]
    plan = make_plan(load_plan_params("circle15deg"), plant.id, plant.xyz_m)
    viewpoints = [(shot.camera_centre_m, shot.target_m) for shot in plan.shots[:20]] + EDGE_VIEWPOINTS
    joints, lengths, poses = _shots(cfg, viewpoints, np.random.default_rng(0))
    n = len(viewpoints)
    obs = Observations(np.array(poses), np.array(lengths), np.array(joints),
                       tuple(f"shot{k}" for k in range(n)), np.zeros(n, dtype=int))
    problem = CalibrationProblem(cfg, obs)
    known = {}  # the rig file's physics, with the camera mount and the gauge the shots were seen through
    for name, T in (("mount", MOUNT), ("gauge0", GAUGE)):
        known.update(zip((f"{name}.r{a}" for a in "xyz"), rotvec_from_rotation(T[:3, :3])))
        known.update(zip((f"{name}.{a}" for a in "xyz"), T[:3, 3]))
    first = problem.residual(np.array([known.get(name, 0.0) for name in problem.names])).reshape(n, 6)
    miss_m = np.linalg.norm(first[:, :3], axis=1)
    # the first evaluation misses by what the hidden parameters move (mm), not by a wrong equilibrium (dm)
    assert np.max(miss_m) < 0.02, miss_m
    result = calibrate_robot(cfg, obs)
    assert np.max(result.after_position_m) < 0.0015, result.after_position_m
