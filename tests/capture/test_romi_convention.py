"""The convention of ROMI's camera blocks (`rotmat`, `tvec`, OPENCV `camera_model`), checked
against what ROMI's own software computes rather than against this importer's reading of it.

- A virtual scan's metadata file in the exact layout ROMI's virtual scanner writes
  (romi/plant-imager: `AbstractScanner.scan_at` puts the shot's `pose`, `VirtualScanner.grab`
  adds `camera` = the Blender server's `camera_intrinsics` answer as `camera_model` beside its
  `camera_pose` answer, `scan` adds `shot_id` and `channel`), with `rotmat` and `tvec` computed
  the way that server's `Camera.get_RT` does: Blender's XYZ Euler camera (rx = 90 - tilt,
  rz = pan, location = the pose) turned world-to-camera with Blender's camera axes flipped to
  OpenCV's. The imported tag must be the camera that the approximate-pose formula gives for the
  same pose (a separate derivation), and the intrinsics Blender's centred principal point.
- The `colmap_camera` block of a real Plant Imager scan as ROMI's documentation prints it
  (romi-robots-docs, "metadata" page: `pose`, `calibrated_pose`, `colmap_camera`): read as
  world-to-camera in mm, its camera centre -rotmat^T tvec is the scanner's pose and ROMI's
  calibrated centre to 2.5 mm; read the other way round it would be 400 mm off.
"""

import json

import cv2
import numpy as np
from click.testing import CliRunner

from capture.romi import EXACT_POSE_SOURCE, romi_world_T_cam
from capture.romi_camera import read_camera_block
from capture.stack import read_stack
from rig.cli import main

WIDTH, HEIGHT, FOCAL = 48, 36, 24.0  # the scanner's `set_intrinsics(width, height, focal)` (35 mm equivalent)


def _euler_xyz(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    """Blender's rotation_mode 'XYZ': R = Rz @ Ry @ Rx."""
    a, b, c = np.radians([rx_deg, ry_deg, rz_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def blender_camera_block(pose: list[float]) -> dict:
    """What the virtual scanner's server answers for a camera moved to `pose` = [x, y, z, pan, tilt]."""
    x, y, z, pan, tilt = pose
    world_R_bcam = _euler_xyz(90.0 - tilt, 0.0, pan)  # VirtualScanner.set_position: rx = 90 - tilt, rz = pan
    location = np.array([x, y, z])
    R_world2bcam = world_R_bcam.T
    T_world2bcam = -R_world2bcam @ location
    R_bcam2cv = np.diag([1.0, -1.0, -1.0])  # Blender's camera looks down -z with y up
    angle = 2 * np.arctan(35.0 / FOCAL)  # Camera.set_intrinsics
    f_px = WIDTH / 2 / np.tan(angle / 2)  # Camera.get_K with a horizontal sensor fit
    model = {"width": WIDTH, "height": HEIGHT, "model": "OPENCV",
             "params": [f_px, f_px, WIDTH / 2, HEIGHT / 2, 0.0, 0.0, 0.0, 0.0]}
    return {"camera_model": model, "rotmat": (R_bcam2cv @ R_world2bcam).tolist(),
            "tvec": (R_bcam2cv @ T_world2bcam).tolist()}


def test_a_virtual_scan_as_romi_writes_it(tmp_path):
    scan = tmp_path / "vscan"
    (scan / "images").mkdir(parents=True)
    (scan / "metadata" / "images").mkdir(parents=True)
    rng = np.random.default_rng(3)
    poses = [[-2.0 + 300 * np.cos(k), 3.0 + 300 * np.sin(k), 34.2, 90.0 + np.degrees(k), 8.0] for k in (0.0, 0.9, 2.1)]
    for i, pose in enumerate(poses):
        meta = {"pose": pose, "camera": blender_camera_block(pose)}  # scan_at, then grab
        for channel in ("rgb", "leaf", "background"):
            cv2.imwrite(str(scan / "images" / f"{i:05d}_{channel}.png"),
                        rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8))
            with_ids = {**meta, "shot_id": f"{i:06d}", "channel": channel}
            (scan / "metadata" / "images" / f"{i:05d}_{channel}.json").write_text(json.dumps(with_ids, indent=4))
    out = tmp_path / "stack"
    r = CliRunner().invoke(main, ["stack", "import", "romi", str(scan), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "3 rgb images, intrinsics and exact poses from the metadata camera blocks" in r.output
    st = read_stack(out)
    f_px = WIDTH / 2 * FOCAL / 35.0
    np.testing.assert_allclose(st.manifest["camera"]["K"], [[f_px, 0, (WIDTH - 1) / 2], [0, f_px, (HEIGHT - 1) / 2],
                                                             [0, 0, 1]], atol=1e-9)  # the image centre, rig's pixels
    for im, pose in zip(st.images, poses):
        assert im.record["world_T_cam_source"] == EXACT_POSE_SOURCE
        T = np.array(im.record["world_T_cam"])
        np.testing.assert_allclose(T, romi_world_T_cam(pose), atol=1e-9)
        np.testing.assert_allclose(T[:3, 3], np.array(pose[:3]) / 1000.0, atol=1e-12)


ROMI_DOCS_METADATA = {  # romi-robots-docs, metadata page: metadata/images/*.json of a real scan after Colmap
    "calibrated_pose": [49.04537654162613, 401.1470121046677, -0.10613970524327433],
    "colmap_camera": {
        "camera_model": {"height": 1080, "id": 1, "model": "OPENCV", "width": 1616,
                         "params": [1106.9593323985682, 1106.9593323985682, 808.0, 540.0,
                                    -0.012379986602455324, -0.012379986602455324, 0.0, 0.0]},
        "rotmat": [[-0.07758281248083276, 0.9961595266033345, 0.040584538496628464],
                   [-0.4230067224604736, -0.069751540308706, 0.9034378979087665],
                   [0.9027991027691664, 0.05292372040950383, 0.42679369706827314]],
        "tvec": [-397.2357284138349, 49.50722946972662, -66.64522999892229]},
    "pose": [50.0, 400.0, 0, 0.0, 0.45],
}


def test_romis_documented_real_block_is_world_to_camera_in_mm():
    cam = read_camera_block({"camera": ROMI_DOCS_METADATA["colmap_camera"]}, "romi-robots-docs example")
    centre_mm = cam.world_T_cam[:3, 3] * 1000.0
    assert np.linalg.norm(centre_mm - ROMI_DOCS_METADATA["pose"][:3]) < 3.0
    assert np.linalg.norm(centre_mm - ROMI_DOCS_METADATA["calibrated_pose"]) < 2.5
    as_centre = np.array(ROMI_DOCS_METADATA["colmap_camera"]["tvec"])  # the other reading: tvec = the centre
    assert np.linalg.norm(as_centre - ROMI_DOCS_METADATA["pose"][:3]) > 400.0
    assert cam.width_px == 1616 and cam.K[0, 2] == 807.5 and cam.K[1, 2] == 539.5
    np.testing.assert_allclose(cam.dist, [-0.012379986602455324, -0.012379986602455324, 0, 0, 0])
