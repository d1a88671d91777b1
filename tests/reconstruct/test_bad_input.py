"""Bad input on a small rendered stack: a truncated image, a missing image, a blank image (too few
matches), a pure-rotation pair, and a stack without intrinsics. The report names what failed,
where and why; nothing raises and the rest is reconstructed.

(test_pipeline.py covers a corrupt JPEG in an image folder on real data; this adds a stack.)
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from sim_stack_fixture import sim_config

from capture.stack import StackWriter
from reconstruct.inputs import load_dataset
from reconstruct.config import ImagesConfig, PipelineConfig
from reconstruct.pipeline import reconstruct
from reconstruct.two_view import TwoSetRansacConfig
from rig.devices.camera.render import render
from rig.devices.sim import make_bed_scene
from rig.core.geometry import look_at, make_transform

WIDTH_PX = 480
GOOD = 6  # shots on an arc around plant1, 8 degrees apart


def yawed(T: np.ndarray, deg: float) -> np.ndarray:
    """T rotated about its own y axis by `deg` (same centre: a pure rotation)."""
    a = np.radians(deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return make_transform(T[:3, :3] @ R, T[:3, 3])


@pytest.fixture(scope="module")
def bad_stack(tmp_path_factory):
    """Images 0..5 good; 6: same centre as 2, rotated 6 deg; 7: blank; 8: truncated PNG;
    9: listed but missing. Returns (stack dir, camera section)."""
    cfg = sim_config(WIDTH_PX)
    intr = cfg.camera_intrinsics()
    scene = make_bed_scene(cfg.plants, np.random.default_rng(0))
    plant = np.array(cfg.plant("plant1").xyz_m)
    poses = []
    for k in range(GOOD):
        a = np.radians(8.0 * k)
        poses.append(look_at(plant + [0.3 * np.cos(a), 0.3 * np.sin(a), 0.2], plant + [0, 0, 0.03]))
    poses += [yawed(poses[2], 6.0), poses[3], poses[4], poses[5]]
    rng = np.random.default_rng(5)
    images = [render(scene, intr, T, rng, 2.0) for T in poses[:7]]
    images.append(np.full_like(images[0], 128))
    images += [images[0], images[0]]
    camera = {"width_px": intr.width_px, "height_px": intr.height_px, "K": intr.K.tolist(), "dist": intr.dist.tolist()}
    path = tmp_path_factory.mktemp("bad") / "stack"
    header = {"stack_id": "bad", "plant_id": "plant1", "camera": camera,
              "plan": {"name": "t", "params": {}, "shots": [{"index": i} for i in range(len(poses))]},
              "pose_prior_sigmas": {"position_m": 0.002, "rotation_deg": 0.2}}
    writer = StackWriter.create(path, header)
    for i, (img, T) in enumerate(zip(images, poses)):
        writer.add_image(i, img, {"world_T_cam": T.tolist(), "world_T_cam_source": "test"})
    writer.mark_complete()
    data = (path / "images" / "0008.png").read_bytes()
    (path / "images" / "0008.png").write_bytes(data[: len(data) // 3])
    (path / "images" / "0009.png").unlink()
    return path, camera


CONFIG = PipelineConfig(workers=1, images=ImagesConfig(max_image_px=None), plot=False, ransac=TwoSetRansacConfig(max_iters=500))


def test_bad_images_are_reported_and_the_rest_reconstructed(bad_stack, tmp_path):
    path, _ = bad_stack
    result = reconstruct(load_dataset(path), CONFIG, tmp_path / "out")
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    failed = {f["name"]: f["reason"] for f in rep["images"]["failed"]}
    assert set(failed) == {"0008.png", "0009.png"}, failed
    assert "0008.png" in failed["0008.png"] and "cannot decode" in failed["0008.png"]
    assert "missing" in failed["0009.png"] and str(path / "images" / "0009.png") in failed["0009.png"]
    assert rep["images"]["num_images"] == 10 and rep["images"]["num_loaded"] == 8
    # too few matches: the blank image has no features, is in no verified pair, is unregistered
    per = {p["name"]: p for p in rep["images"]["per_image"]}
    assert per["0007.png"]["features_detected"] == 0
    unreg = {u["name"]: u["reason"] for u in rep["registration"]["unregistered"]}
    assert "0007.png" in unreg and "landmark observations" in unreg["0007.png"]
    assert "0008.png" in unreg and "cannot decode" in unreg["0008.png"]
    # the pure-rotation pair (0002, 0006) is a failed pair whose reason says so
    failed_pairs = {tuple(p["pair"]): p["reason"] for p in rep["pairs"]["failed"]}
    assert ("0002.png", "0006.png") in failed_pairs, failed_pairs
    assert "degenerate" in failed_pairs[("0002.png", "0006.png")] and "parallax" in failed_pairs[("0002.png", "0006.png")]
    # what could be reconstructed is kept: every good image registered, outputs written
    good = [f"{i:04d}.png" for i in range(GOOD)]
    assert set(good) <= set(rep["registration"]["registered"])
    assert rep["landmarks"]["num_points"] > 200 and rep["landmarks"]["mean_reprojection_error_px"] < 1.0
    assert rep["stage_errors"] == []
    assert (tmp_path / "out" / "points.ply").is_file() and (tmp_path / "out" / "cameras.json").is_file()
    assert result.num_registered >= GOOD


def test_stack_without_intrinsics_is_estimated_and_reported(bad_stack, tmp_path):
    path, camera = bad_stack
    manifest = json.loads((path / "manifest.json").read_text())
    del manifest["camera"]
    copy = tmp_path / "nocam"
    copy.mkdir()
    (copy / "images").symlink_to(path / "images", target_is_directory=True)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    (copy / "COMPLETE").write_text("")
    result = reconstruct(load_dataset(copy), CONFIG)
    rep = result.report
    assert rep["input"]["intrinsics_estimated"] and "guess" in rep["input"]["intrinsics_source"]
    assert "self_calibration" in rep and "intrinsics_estimated" in rep
    assert {f["name"] for f in rep["images"]["failed"]} == {"0008.png", "0009.png"}
    # the focal is calibrated in the bundle adjustment from the 1.2 * width guess towards the truth
    f_true = camera["K"][0][0]
    f_final = rep["reconstruction"]["bundle_rounds"][-1]["focal_px"]
    assert abs(f_final - f_true) < abs(1.2 * WIDTH_PX - f_true)
    assert result.num_registered >= GOOD - 1
