import cv2
import numpy as np
import pytest

from rig.core.camera import Intrinsics
from rig.core.intrinsics_file import read_intrinsics_file
from rig.devices.camera.calibrate import calibrate, find_board_corners, render_board_views, write_calibration
from rig.core.camera import project_points
from rig.core.geometry import invert_transform, look_at
from rig.devices.camera.render import render
from rig.devices.camera.scene import checkerboard_corners_m, make_checkerboard_scene
from rig.core.errors import CalibrationError

TRUE = Intrinsics(np.array([[600.0, 0, 322.0], [0, 605.0, 236.0], [0, 0, 1]]),
                  np.array([-0.25, 0.08, 0.001, -0.0005, 0.0]), 640, 480)
COLS, ROWS, SQUARE_M = 9, 6, 0.025


@pytest.fixture(scope="module")
def views():
    return render_board_views(TRUE, COLS, ROWS, SQUARE_M, 20, np.random.default_rng(2), max_tilt_deg=50)


@pytest.fixture(scope="module")
def result(views):
    return calibrate(views, COLS, ROWS, SQUARE_M * 1000)


def test_found_corners_match_projection():
    scene = make_checkerboard_scene(COLS, ROWS, SQUARE_M)
    corners = checkerboard_corners_m(COLS, ROWS, SQUARE_M)
    world_T_cam = look_at([0.25, 0.0, 0.35], corners.mean(axis=0))
    found = find_board_corners(render(scene, TRUE, world_T_cam), COLS, ROWS)
    expected = project_points(TRUE, invert_transform(world_T_cam), corners)
    nearest = np.min(np.linalg.norm(expected[:, None] - found[None], axis=2), axis=1)
    assert found.shape == (COLS * ROWS, 2) and nearest.max() < 0.3
    assert find_board_corners(np.full((480, 640, 3), 90, np.uint8), COLS, ROWS) is None


def test_calibration_recovers_intrinsics(result):
    K = result.intrinsics.K
    assert abs(K[0, 0] / 600.0 - 1) < 0.005 and abs(K[1, 1] / 605.0 - 1) < 0.005
    assert abs(K[0, 2] - 322.0) < 2.0 and abs(K[1, 2] - 236.0) < 2.0
    assert result.intrinsics.dist[0] < -0.1  # barrel distortion found
    assert result.rms_reprojection_px < 0.5
    assert len(result.used_images) == 20 and len(result.per_view_rms_px) == 20 and not result.rejected_images
    assert (result.intrinsics.width_px, result.intrinsics.height_px) == (640, 480)


def test_calibration_rejects_and_raises_naming_files(tmp_path, views):
    paths = []
    for i, image in enumerate(views[:4]):
        paths.append(tmp_path / f"view{i}.png")
        cv2.imwrite(str(paths[-1]), image)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 90, np.uint8))
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), views[5][:240, :320])
    missing = tmp_path / "missing.png"
    with pytest.raises(CalibrationError) as info:
        calibrate([*paths, blank, small, missing], COLS, ROWS, 25.0)
    msg = str(info.value)
    assert "got 4" in msg and "blank.png: no 9x6 inner-corner board found" in msg
    assert "small.png: size 320x240 differs" in msg and "missing.png: cannot read: No such file or directory" in msg
    ok = calibrate([*paths, views[6], blank], COLS, ROWS, 25.0)
    assert ok.used_images == (*map(str, paths), "image[4]")
    assert ok.rejected_images == ((str(blank), "no 9x6 inner-corner board found"),)


def test_calibration_file_roundtrip(tmp_path, result):
    path = tmp_path / "cam.yaml"
    write_calibration(result, path)
    back = read_intrinsics_file(path)
    np.testing.assert_allclose(back.K, result.intrinsics.K, rtol=1e-12)
    np.testing.assert_allclose(back.dist, result.intrinsics.dist, rtol=1e-12)
    assert (back.width_px, back.height_px) == (640, 480)
    text = path.read_text()
    assert "board:" in text and "square_mm: 25.0" in text and f"n_views: {len(result.used_images)}" in text
