"""`rig reconstruct` end to end on a stack the simulated rig captured through `rig capture`: a
progress line per stage, exit status 3 naming a deleted image, the atomic --force, and a model
without priors oriented gravity-up with its frame reported."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from rig.cli import main


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.mark.slow
def test_reconstruct_partial_stack_then_gravity_up_without_priors(tmp_path, fast_rig_file):
    plan = tmp_path / "arc.yaml"
    plan.write_text("name: arc\nsector_deg: 10\narc_deg: 40\nshots: [[0.15, 0.05], [0.2, 0.05]]\n")
    stack = tmp_path / "stack"
    r = run("capture", "--plan", str(plan), "--config", str(fast_rig_file), "--out", str(stack))
    assert r.exit_code == 0, r.output
    (stack / "images" / "0003.png").unlink()
    r = run("reconstruct", str(stack), "--workers", "1")
    assert r.exit_code == 3, r.output
    for stage in ("features", "matching", "tracks", "triangulation", "bundle", "export"):  # verified while matching
        assert f"reconstruct: {stage}: done" in r.output, stage
    assert "registered 9 of 10 images" in r.output
    assert "rig: partial: 1 of 10 images not in the model" in r.output
    assert f"image 0003.png skipped: missing: {stack / 'images' / '0003.png'} is listed in the manifest" in r.output
    assert "model frame: the pose priors' world frame" in r.output

    out = stack / "reconstruction"
    r = run("reconstruct", str(stack), "--workers", "1", "--no-priors")
    assert r.exit_code == 2 and "add --force to replace it" in r.output
    r = run("-q", "reconstruct", str(stack), "--workers", "1", "--no-priors", "--force")
    assert r.exit_code == 3, r.output
    assert "reconstruct: features" not in r.output  # -q: no progress
    assert "model frame: gravity-up: z up from the cameras' mean image-up direction" in r.output
    report = json.loads((out / "report.json").read_text())
    assert report["frame"]["name"] == "gravity-up" and report["input"]["priors"] is False
    cams = json.loads((out / "cameras.json").read_text())["cameras"]
    T = np.array([c["world_T_cam"] for c in cams if c["world_T_cam"] is not None])
    image_up = np.mean(-T[:, :3, 1], axis=0)
    assert len(T) == 9 and image_up[2] > 0.9  # the rig's cameras are upright: their image up is world up
    assert not [p for p in stack.iterdir() if p.name.startswith(".reconstruction.")]


@pytest.mark.slow
@pytest.mark.realdata
def test_romi_60_images_through_the_console_script(tmp_path, shared_data):
    """The issue's acceptance run: import the real ROMI scan, reconstruct it, a progress line per
    stage (with counts), every image registered, exit status 0."""
    stack = tmp_path / "romi"
    r = run("stack", "import", "romi", str(shared_data("romi_real_plant")), "--out", str(stack))
    assert r.exit_code == 0, r.output
    assert "60 rgb images, pose priors from approximate_pose" in r.output
    r = run("reconstruct", str(stack))
    assert r.exit_code == 0, r.output
    for line in ("reconstruct: features (60 images) ...", "reconstruct: features: done 60/60 images",
                 "reconstruct: matching: done", "reconstruct: verification: done", "reconstruct: bundle: done",
                 "registered 60 of 60 images", "model frame: the pose priors' world frame"):
        assert line in r.output, line
    assert "bundle polish: 60 cameras" in r.output
    assert "reconstruct: bundle: coarse: iteration 1, error " in r.output  # live, inside the adjustment
