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


def _edit_first_camera(dirs, key, value, where="cameras"):
    path = dirs[0] / "cameras.json" if where == "cameras" else dirs[0].parent / "manifest.json"
    data = json.loads(path.read_text())
    entry = data["cameras"][0] if where == "cameras" else data["images"][0]
    entry[key] = value
    path.write_text(json.dumps(data))


@pytest.mark.parametrize("where, key, value, message", [
    ("cameras", "registered", "false", r"cameras\[0\].registered is 'false', not true or false"),
    ("cameras", "world_T_cam", np.zeros((4, 4)).tolist(), r"world_T_cam is not a rigid transform"),
    ("cameras", "world_T_cam", (3 * np.eye(4)).tolist(), r"world_T_cam is not a rigid transform"),
    ("manifest", "cable_lengths_m", [1.0, 1.0, 1.0], r"cable_lengths_m must be 4 lengths in \(0, 100\) m"),
    ("manifest", "cable_lengths_m", [1.0, 0.0, 1.0, 1.0], r"cable_lengths_m must be 4 lengths"),
    ("manifest", "cable_lengths_m", [1e300, 1.0, 1.0, 1.0], r"cable_lengths_m must be 4 lengths"),
])
def test_readings_no_rig_could_give_are_named_not_fitted(tmp_path, where, key, value, message):
    """These ran to exit 0 with a 173-degree fit, or ended in ValueError tracebacks from the fit."""
    dirs = _write_reconstructions(tmp_path, default_rig_config(), shots_per_plant=4)
    _edit_first_camera(dirs, key, value, where)
    r = CliRunner().invoke(main, ["calibrate", "robot", str(dirs[0])])
    assert r.exit_code == 2 and re.search(message, r.output), r.output


def test_a_reconstruction_given_twice_and_the_wrong_joint_count_are_refused(tmp_path):
    dirs = _write_reconstructions(tmp_path, default_rig_config(), shots_per_plant=6)
    r = CliRunner().invoke(main, ["calibrate", "robot", str(dirs[0]), str(dirs[0]) + "/", str(dirs[1])])
    assert r.exit_code == 2 and "the same reconstruction as" in r.output and "given twice" in r.output, r.output
    for d in dirs:  # three joint readings per image on a two-joint arm
        manifest = json.loads((d.parent / "manifest.json").read_text())
        for im in manifest["images"]:
            im["joints_rad"] = im["joints_rad"] + [0.0]
        (d.parent / "manifest.json").write_text(json.dumps(manifest))
    r = CliRunner().invoke(main, ["calibrate", "robot", *map(str, dirs)])
    assert r.exit_code == 2 and "3 joint readings per image, but the rig" in r.output, r.output


def test_an_implausible_fit_is_named_and_a_relative_intrinsics_file_still_resolves(tmp_path):
    """A reconstruction at 3x scale fitted a drum scale of 1.47 and a mount turned 31 deg and wrote
    the rig file (exit 0); a corrected rig file written elsewhere lost its intrinsics_file."""
    from rig.devices.calibration.robot import CalibrationResult, RobotParameters, implausible, write_rig_file

    cfg = default_rig_config()
    anchors = np.asarray(cfg.cable.anchors_m, dtype=np.float64)
    prm = RobotParameters(anchors + np.array([[0.0, 0.0, 0.0]] * 3 + [[0.2, 0.0, 0.0]]), np.zeros(3), 1.47, np.zeros(3),
                          np.zeros(3), np.zeros((1, 4, 4)))
    good = np.full(12, 0.001), np.full(12, 0.05)
    result = CalibrationResult(prm, *good, np.full(12, 0.05), np.full(12, 2.8), {}, cfg)
    problems = implausible(result, cfg)
    assert any("2.80 deg off" in p for p in problems) and any("anchor 3 moved 200 mm" in p for p in problems)
    assert any("drum scale 1.4700" in p for p in problems), problems
    ok = CalibrationResult(dataclasses.replace(prm, anchors_m=anchors, drum_scale=1.002), *good, *good, {}, cfg)
    assert implausible(ok, cfg) == []
    src = tmp_path / "cfgA"
    src.mkdir()
    (src / "intr.yaml").write_text("x")
    moved = dataclasses.replace(cfg, source=str(src / "rig.yaml"),
                                camera=dataclasses.replace(cfg.camera, K=None, intrinsics_file="intr.yaml"))
    (src / "rig.yaml").write_text("x")
    out = write_rig_file(moved, tmp_path / "outB" / "rig.yaml")
    assert "intrinsics_file: ../cfgA/intr.yaml" in out.read_text()
