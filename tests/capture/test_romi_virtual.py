"""ROMI virtual-scanner scans as ROMI writes them, through `rig stack import romi`: several
channels per shot (only rgb is imported) and each shot's exact camera block (OPENCV intrinsics,
rotmat, tvec) as the stack's camera and tight pose priors; the console says what was used."""

import json

import cv2
import numpy as np
from click.testing import CliRunner

from capture.romi import EXACT_POSE_SOURCE, romi_world_T_cam
from capture.stack import read_stack
from reconstruct.inputs import load_dataset
from rig.cli import main

PARAMS = [1000.0, 1001.0, 20.5, 15.5, -0.01, 0.002, 0.0005, -0.0003]


def virtual_scan(root, n=3, camera=True):
    (root / "images").mkdir(parents=True)
    (root / "metadata" / "images").mkdir(parents=True)
    rng = np.random.default_rng(1)
    poses = []
    for i in range(n):
        for channel in ("rgb", "leaf", "background"):
            cv2.imwrite(str(root / "images" / f"{i:05d}_{channel}.png"), rng.integers(0, 255, (32, 42, 3), dtype=np.uint8))
        pose = [375.0 + 300 * np.cos(i), 375.0 + 300 * np.sin(i), 50.0, 30.0 * i, 5.0]
        T = romi_world_T_cam(pose)  # the rendering camera, in metres
        R, t_mm = T[:3, :3].T, -T[:3, :3].T @ T[:3, 3] * 1000.0
        meta = {"approximate_pose": [p + 3.0 for p in pose[:3]] + pose[3:], "channel": "rgb", "shot_id": f"{i:06d}"}
        if camera:
            meta["camera"] = {"camera_model": {"id": 1, "model": "OPENCV", "width": 42, "height": 32, "params": PARAMS},
                              "rotmat": R.tolist(), "tvec": t_mm.tolist()}
        (root / "metadata" / "images" / f"{i:05d}_rgb.json").write_text(json.dumps(meta))
        poses.append(T)
    return poses


def test_virtual_scan_imports_rgb_with_exact_cameras(tmp_path):
    truth = virtual_scan(tmp_path / "scan")
    out = tmp_path / "stack"
    r = CliRunner().invoke(main, ["stack", "import", "romi", str(tmp_path / "scan"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert (f"stack {out}: 3 rgb images, intrinsics and exact poses from the metadata camera blocks (tight priors); "
            "channels left out: background, leaf") in r.output
    st = read_stack(out)
    assert len(st.images) == 3 and [im.record["romi_file"] for im in st.images] == [f"{i:05d}_rgb.png" for i in range(3)]
    cam = st.manifest["camera"]
    np.testing.assert_allclose(cam["K"], [[1000.0, 0, 20.0], [0, 1001.0, 15.0], [0, 0, 1]])  # COLMAP's +0.5 px off
    np.testing.assert_allclose(cam["dist"], [-0.01, 0.002, 0.0005, -0.0003, 0.0])
    assert st.manifest["pose_prior_sigmas"] == {"position_m": 0.001, "rotation_deg": 0.1}
    assert not st.manifest.get("estimate_mount_offset")
    for im, T in zip(st.images, truth):  # the camera block, not the (offset) approximate pose
        assert im.record["world_T_cam_source"] == EXACT_POSE_SOURCE
        np.testing.assert_allclose(im.record["world_T_cam"], T, atol=1e-9)
    ds = load_dataset(out)
    assert not ds.intrinsics_estimated and ds.has_priors


def test_channels_without_camera_blocks_keep_approximate_poses(tmp_path):
    virtual_scan(tmp_path / "scan", camera=False)
    r = CliRunner().invoke(main, ["stack", "import", "romi", str(tmp_path / "scan"), "--out", str(tmp_path / "st")])
    assert r.exit_code == 0, r.output
    assert "3 rgb images, pose priors from approximate_pose; focal length and camera mount to be estimated" in r.output
    assert len(read_stack(tmp_path / "st").images) == 3


def test_channels_without_rgb_are_refused(tmp_path):
    virtual_scan(tmp_path / "scan")
    for p in (tmp_path / "scan" / "images").glob("*_rgb.png"):
        p.unlink()
    r = CliRunner().invoke(main, ["stack", "import", "romi", str(tmp_path / "scan"), "--out", str(tmp_path / "st")])
    assert r.exit_code == 2
    assert "has channels ['background', 'leaf'] but no 'rgb' channel" in r.output
