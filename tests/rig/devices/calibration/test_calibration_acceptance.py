"""Issue 14's acceptance for the tilting base, exercised as written: `rig capture --plant all` of
the shipped simulated rig whose hidden parameters are off (centre of mass by 3 cm, anchor 2 by
1 cm; the rig file's model does not know them), `rig reconstruct` of every stack, then
`rig calibrate robot` on the reconstructions.

The truth is the simulator's own physics (`true_rig_model`, the hidden anchors and centre of
mass) settled under the cable the winches really paid out, which with exact encoders is what the
stack records; the camera poses it gives are the rendering poses.
"""

import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from capture.stack import read_stack
from rig.cli import main
from rig.core.geometry import umeyama_similarity
from rig.devices.config import RigConfig, load_rig_config
from rig.devices.sim import true_rig_model

HIDDEN_SIM = {"time_scale": 400.0, "true_com_offset_m": [0.02, 0.01, -0.02],  # 3 cm
              "true_anchor_offsets_m": [[0, 0, 0], [0, 0, 0], [0.006, -0.008, 0.0], [0, 0, 0]]}  # 1 cm
_SUMMARY = re.compile(r"^(before|after): (\d+) images, position median ([\d.]+) mm", re.MULTILINE)


def hidden_rig_file(path: Path) -> Path:
    """The shipped simulated rig's file with the hidden parameters set in its `sim` section. The
    simulated servos' reply timeout is 3 s instead of 0.5 s: 360 shots on two cores shared with
    other jobs starve the simulator threads now and then (a real bus answers in a millisecond)."""
    data = yaml.safe_load(resources.files("rig.devices.presets").joinpath("sim_rig.yaml").read_text(encoding="utf-8"))
    data["sim"].update(HIDDEN_SIM)
    data["arm"]["backend"]["timeout_s"] = 3.0
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def true_centres_m(cfg: RigConfig, stack_dir: Path) -> dict[str, np.ndarray]:
    """Image file name -> true camera centre (3,) m: the hidden physics under the stack's own
    encoder readings."""
    truth = true_rig_model(cfg.cable, cfg.arm, cfg.sim)
    out = {}
    for im in read_stack(stack_dir).images:
        r = im.record
        pose = truth.pose_from_encoders(np.array(r["cable_lengths_m"]), np.array(r["joints_rad"]), np.array(r["base_xyz_m"]))
        out[Path(im.file).name] = pose.world_T_cam[:3, 3]
    return out


def shape_errors_m(cfg: RigConfig, stack_dir: Path, recon_dir: Path) -> np.ndarray:
    """Per registered image: the reconstructed centre's distance from the truth after the best
    similarity alignment (issue 3's shape error)."""
    import json

    truth = true_centres_m(cfg, stack_dir)
    cams = [c for c in json.loads((recon_dir / "cameras.json").read_text())["cameras"] if c["registered"]]
    est = np.array([np.array(c["world_T_cam"])[:3, 3] for c in cams])
    gt = np.array([truth[Path(c["name"]).name] for c in cams])
    s, R, t = umeyama_similarity(est, gt)
    return np.linalg.norm(s * est @ R.T + t - gt, axis=1)


def calibration_summary(output: str) -> dict[str, tuple[int, float]]:
    """{"before"/"after": (images, position median mm)} from `rig calibrate robot`'s output."""
    return {m.group(1): (int(m.group(2)), float(m.group(3))) for m in _SUMMARY.finditer(output)}


@pytest.mark.slow
def test_plant_all_capture_reconstructions_and_robot_calibration(tmp_path):
    rig = hidden_rig_file(tmp_path / "rig.yaml")
    cfg = load_rig_config(rig)
    runner = CliRunner()
    r = runner.invoke(main, ["capture", "--plan", "circle15deg", "--plant", "all", "--config", str(rig),
                             "--out", str(tmp_path / "bed"), "--no-progress"])
    assert r.exit_code == 0, r.output
    stacks = sorted(p for p in (tmp_path / "bed").iterdir() if p.is_dir())
    assert [read_stack(s).manifest["plant_id"] for s in stacks] == [p.id for p in sorted(cfg.plants, key=lambda p: p.id)]
    recons = []
    for stack in stacks:
        images = read_stack(stack).images
        assert len(images) == 120 and {im.record["tilt_source"] for im in images} == {"model"}
        r = runner.invoke(main, ["reconstruct", str(stack)])
        assert r.exit_code == 0, r.output
        recons.append(stack / "reconstruction")
        shape = shape_errors_m(cfg, stack, recons[-1])
        assert len(shape) == 120 and np.median(shape) < 0.001, (stack.name, np.median(shape))  # issue 3's figure
    out = tmp_path / "corrected.yaml"
    r = runner.invoke(main, ["calibrate", "robot", *map(str, recons), "--config", str(rig), "--out", str(out)])
    assert r.exit_code == 0, r.output
    summary = calibration_summary(r.output)
    assert summary["before"][0] == summary["after"][0] == 360, r.output
    assert summary["before"][1] > 5 * summary["after"][1], r.output
    true_anchor = np.array(cfg.cable.anchors_m[2]) + HIDDEN_SIM["true_anchor_offsets_m"][2]
    corrected = load_rig_config(out)
    assert np.linalg.norm(np.array(corrected.cable.anchors_m[2]) - true_anchor) < 0.003, corrected.cable.anchors_m
