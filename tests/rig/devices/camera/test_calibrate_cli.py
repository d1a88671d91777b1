"""`rig calibrate` as OpenCV users expect: the printed targets (chessboard, circle grids,
ChArUco), k3 fixed unless --k3, each parameter's standard deviation and every view's error
printed, and a warning when the views do not constrain the model."""

import re

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from rig.core.camera import Intrinsics
from rig.devices.camera.calibrate import render_board_views
from rig.devices.camera.targets import TargetSpec, detect_target
from rig.cli import main

TRUE = Intrinsics(np.array([[600.0, 0, 322.0], [0, 605.0, 236.0], [0, 0, 1]]), np.zeros(5), 640, 480)


def _write(views, folder):
    folder.mkdir()
    for i, v in enumerate(views):
        cv2.imwrite(str(folder / f"v{i:02d}.png"), v)
    return folder


def test_chessboard_prints_uncertainty_per_view_errors_and_fixed_k3(tmp_path):
    views = render_board_views(TRUE, 9, 6, 0.025, 12, np.random.default_rng(3), max_tilt_deg=50)
    folder = _write(views, tmp_path / "views")
    out = tmp_path / "K.yaml"
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25", "--out", str(out)])
    assert r.exit_code == 0, r.output
    fx, sd = re.search(r"  fx (\S+) \+- (\S+) px", r.output).groups()
    assert abs(float(fx) / 600 - 1) < 0.005 and 0 < float(sd) < 3
    assert "  k3 0 (fixed; --k3 to fit it)" in r.output
    assert re.search(r"per-view RMS \(px\): v00.png 0\.\d\d, v01.png", r.output)
    assert "uncertain" not in r.output and "faces the board" not in r.output  # well-posed views
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25", "--out", str(out), "--k3"])
    assert r.exit_code == 0 and re.search(r"  k3 \S+ \+- \S+", r.output)


def test_fronto_parallel_views_warn(tmp_path):
    views = render_board_views(TRUE, 9, 6, 0.025, 8, np.random.default_rng(4), max_tilt_deg=10)
    folder = _write(views, tmp_path / "views")
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25",
                                  "--out", str(tmp_path / "K.yaml")])
    assert r.exit_code == 0, r.output
    assert "rig: warning: calibration: every view faces the board (largest tilt" in r.output


def _circle_grid(spec: TargetSpec, px_per_m: float = 4000.0) -> np.ndarray:
    pts = spec.grid_points_m()[:, :2] * px_per_m + 60
    size = (pts.max(axis=0) + 60).astype(int)
    img = np.full((size[1], size[0]), 255, np.uint8)
    for x, y in pts:
        cv2.circle(img, (int(round(x)), int(round(y))), int(spec.spacing_mm * px_per_m / 1000 * 0.3), 0, -1, cv2.LINE_AA)
    return img


@pytest.mark.parametrize("pattern", ["circles", "acircles"])
def test_circle_grids_are_detected_in_order(pattern):
    spec = TargetSpec(pattern, 4, 5, 20.0)
    found = detect_target(_circle_grid(spec), spec)
    assert found is not None
    obj, img = found
    assert obj.shape == (20, 3) and img.shape == (20, 2)
    # image points are the object points up to one similarity (the drawing's scale and offset)
    A, *_ = np.linalg.lstsq(np.column_stack([obj[:, :2], np.ones(20)]), img, rcond=None)
    resid = np.column_stack([obj[:, :2], np.ones(20)]) @ A - img
    assert np.abs(resid).max() < 1.0


def test_charuco_board_is_detected():
    spec = TargetSpec("charuco", 7, 5, 30.0, 22.0)
    image = spec.charuco_board().generateImage((900, 650), marginSize=30)
    obj, img = detect_target(image, spec)
    assert obj.shape == (24, 3) and img.shape == (24, 2)  # (7 - 1) x (5 - 1) inner corners


def test_bad_target_names_the_option(tmp_path):
    (tmp_path / "a.png").write_bytes(b"")
    r = CliRunner().invoke(main, ["calibrate", str(tmp_path / "a.png"), "--board", "7x5", "--square-mm", "30",
                                  "--pattern", "charuco", "--marker-mm", "40"])
    assert r.exit_code == 2 and "marker size must be in (0, 30.0) mm" in r.output
    for args, message in ((["--dictionary", "NOPE"], "unknown ChArUco dictionary 'NOPE' (cv2.aruco's: DICT_4X4_100"),
                          (["--board", "20x20"], "a 20x20 charuco board has 200 markers; DICT_4X4_50 has only 50")):
        r = CliRunner().invoke(main, ["calibrate", str(tmp_path / "a.png"), "--board", "7x5", "--square-mm", "30",
                                      "--pattern", "charuco", *args])
        assert r.exit_code == 2 and message in r.output, r.output


def test_inputs_given_twice_an_out_that_is_an_input_and_impossible_squares_are_refused(tmp_path):
    """Found driving rig calibrate with bad inputs: one photo given five times calibrated (fx 682
    for a true 560) and exited 0; --out b00.png wrote YAML over the photo; --square-mm 1e300 and
    1e-300 ended in OpenCV tracebacks; an empty folder said 'got 0 (rejected: none rejected)'."""
    views = render_board_views(TRUE, 9, 6, 0.025, 3, np.random.default_rng(3), max_tilt_deg=50)
    folder = _write(views, tmp_path / "views")
    one = str(folder / "v00.png")
    r = CliRunner().invoke(main, ["calibrate", one, one, one, one, one, "--board", "9x6", "--square-mm", "25",
                                  "--out", str(tmp_path / "K.yaml")])
    assert r.exit_code == 2 and "4 of 5 images given more than once: each is used once" in r.output, r.output
    assert not (tmp_path / "K.yaml").exists()
    before = (folder / "v01.png").read_bytes()
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25", "--out",
                                  str(folder / "v01.png")])
    assert r.exit_code == 2 and "is one of the input images" in r.output and (folder / "v01.png").read_bytes() == before
    for square in ("1e300", "1e-300"):
        r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", square])
        assert r.exit_code == 2 and "is not a printed target's: give 0.1 to 10000 mm" in r.output, r.output
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25", "--marker-mm", "5"])
    assert r.exit_code == 2 and "a chessboard has no markers: --marker-mm is for --pattern charuco" in r.output, r.output
    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(main, ["calibrate", str(tmp_path / "empty"), "--board", "9x6", "--square-mm", "25"])
    assert r.exit_code == 2 and f"no image files in {tmp_path / 'empty'}" in r.output, r.output


def test_a_named_pipe_is_refused_not_read_for_ever(tmp_path):
    import os

    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    r = CliRunner().invoke(main, ["calibrate", str(fifo), "--board", "9x6", "--square-mm", "25"])
    assert r.exit_code == 2, r.output
    assert f"{fifo} is a named pipe, not a regular file (give image files or folders of them)" in r.output
    r = CliRunner().invoke(main, ["frames", str(fifo), "--rate", "1", "--out", str(tmp_path / "f")])
    assert r.exit_code == 2 and f"rig: error: video {fifo} is a named pipe, not a regular file" in r.output, r.output
    link = tmp_path / "v00.png"  # named on the command line, a dangling link is an error, not a warning
    link.symlink_to(tmp_path / "card" / "v00.png")
    r = CliRunner().invoke(main, ["calibrate", str(link), "--board", "9x6", "--square-mm", "25"])
    assert r.exit_code == 2, r.output
    assert f"{link} is a broken symbolic link (its target {tmp_path / 'card' / 'v00.png'} is missing)" in r.output
    r = CliRunner().invoke(main, ["frames", str(tmp_path / "none.mp4"), "--rate", "1", "--out", str(tmp_path / "f")])
    assert r.exit_code == 2 and f"rig: error: video {tmp_path / 'none.mp4'} not found" in r.output, r.output


def test_the_odd_sized_view_is_rejected_not_the_majority(tmp_path):
    """One 800x600 photo named first set the size, and the ten 640x480 views were all rejected."""
    views = render_board_views(TRUE, 9, 6, 0.025, 10, np.random.default_rng(3), max_tilt_deg=50)
    folder = _write(views, tmp_path / "views")
    cv2.imwrite(str(folder / "a_odd.png"), cv2.resize(views[0], (800, 600)))
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25",
                                  "--out", str(tmp_path / "K.yaml")])
    assert r.exit_code == 3, r.output
    assert "from 10 of 11 images" in r.output and "a_odd.png: size 800x600 differs from most views' 640x480" in r.output


def test_a_broken_link_in_the_folder_is_named_not_dropped_silently(tmp_path):
    views = render_board_views(TRUE, 9, 6, 0.025, 6, np.random.default_rng(5), max_tilt_deg=50)
    folder = _write(views, tmp_path / "views")
    (folder / "v06.png").symlink_to(tmp_path / "card" / "v06.png")  # the card is not mounted
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25",
                                  "--out", str(tmp_path / "K.yaml")])
    assert r.exit_code == 0, r.output
    assert "from 6 of 6 images" in r.output
    assert (f"WARNING rig.core.images: {folder}: 1 broken symbolic links skipped (the file they point to is missing): "
            f"v06.png -> {tmp_path / 'card' / 'v06.png'}") in r.output


def test_a_truncated_or_empty_jpeg_is_named_with_what_is_wrong_and_the_rest_calibrate(tmp_path):
    """A truncated JPEG decoded half grey and was rejected as 'no 9x6 inner-corner board found'
    (libjpeg's 'Premature end of JPEG file' on stderr named no file); an empty one was 'cannot read
    image file'. As with OpenCV's own tools the other views still calibrate."""
    views = render_board_views(TRUE, 9, 6, 0.025, 8, np.random.default_rng(3), max_tilt_deg=50)
    folder = tmp_path / "views"
    folder.mkdir()
    for i, v in enumerate(views):
        cv2.imwrite(str(folder / f"v{i:02d}.jpg"), v)
    whole = (folder / "v03.jpg").read_bytes()
    (folder / "v03.jpg").write_bytes(whole[: len(whole) * 6 // 10])  # the board's lower rows are cut off
    (folder / "v05.jpg").write_bytes(b"")
    r = CliRunner().invoke(main, ["calibrate", str(folder), "--board", "9x6", "--square-mm", "25",
                                  "--out", str(tmp_path / "K.yaml")])
    assert r.exit_code == 3, r.output
    assert "from 6 of 8 images" in r.output and (tmp_path / "K.yaml").is_file()
    fx = float(re.search(r"  fx (\S+) \+-", r.output).group(1))
    assert abs(fx / 600 - 1) < 0.005
    assert "rig: partial: 2 of 8 images not used" in r.output
    assert (f"  {folder / 'v03.jpg'}: truncated JPEG ({len(whole) * 6 // 10} bytes, no end-of-image marker): "
            "image file is truncated") in r.output
    assert f"  {folder / 'v05.jpg'}: empty file (0 bytes)" in r.output
    r = CliRunner().invoke(main, ["calibrate", *(str(folder / f"v0{i}.jpg") for i in (0, 1, 2, 3, 4)), "--board", "9x6",
                                  "--square-mm", "25", "--out", str(tmp_path / "K2.yaml")])
    assert r.exit_code == 2 and "needs >= 5 usable views of a 9x6 chessboard, got 4" in r.output, r.output
    assert f"{folder / 'v03.jpg'}: truncated JPEG (" in r.output
