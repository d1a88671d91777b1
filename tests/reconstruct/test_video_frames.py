"""Frame selection from a video by target overlap (KLT) or by rate."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from reconstruct.errors import InputError
from reconstruct.video_frames import VideoFramesConfig, estimate_overlap, select_frames

W, H, FPS = 320, 240, 20.0
STEP_PX = 8  # camera pans 8 px per frame


def pan_video(path, n_frames, seed=0, fourcc="FFV1"):
    """A camera panning right over a large random texture at STEP_PX px per frame (lossless)."""
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur(rng.uniform(0, 255, (H, W + STEP_PX * n_frames + 10)).astype(np.float32), (0, 0), 1.5)
    big = cv2.normalize(big, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (W, H))
    if not writer.isOpened():
        pytest.skip(f"OpenCV cannot write {fourcc} video here")
    for i in range(n_frames):
        writer.write(cv2.cvtColor(big[:, i * STEP_PX: i * STEP_PX + W], cv2.COLOR_GRAY2BGR))
    writer.release()
    return path


def indices(paths):
    return [int(p.stem.split("_")[1]) for p in paths]


def test_estimate_overlap():
    assert estimate_overlap(100, 100, np.array([0.0, 0.0]), W, H) == 1.0
    assert np.isclose(estimate_overlap(100, 100, np.array([160.0, 0.0]), W, H), 0.5)
    assert np.isclose(estimate_overlap(30, 100, np.array([16.0, 0.0]), W, H), 0.3)
    assert estimate_overlap(0, 0, np.zeros(2), W, H) == 0.0


def test_by_rate(tmp_path):
    video = pan_video(tmp_path / "pan.avi", 40)
    paths = select_frames(video, tmp_path / "out", rate_hz=5.0).paths
    assert indices(paths) == [0, 4, 8, 12, 16, 20, 24, 28, 32, 36]
    assert all(p.suffix == ".png" and p.is_file() for p in paths)
    assert cv2.imread(str(paths[0])).shape == (H, W, 3)
    jpgs = select_frames(video, tmp_path / "jpg", rate_hz=1.0, config=VideoFramesConfig(image_format="jpg")).paths
    assert indices(jpgs) == [0, 20] and jpgs[0].suffix == ".jpg"


def test_by_overlap_keeps_frames_at_the_target_overlap(tmp_path):
    video = pan_video(tmp_path / "pan.avi", 60)
    paths = select_frames(video, tmp_path / "out", overlap=0.75).paths
    idx = indices(paths)
    # 75 % overlap of a 320 px frame = 80 px = 10 frames of 8 px; kept frames still overlap >= 75 %
    gaps = np.diff(idx)
    assert idx[0] == 0 and len(idx) >= 5
    assert np.all(gaps >= 8) and np.all(gaps <= 10), idx
    fewer = indices(select_frames(video, tmp_path / "out50", overlap=0.5).paths)
    assert len(fewer) < len(idx) and np.all(np.diff(fewer) >= 16) and np.all(np.diff(fewer) <= 20)


def test_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        select_frames(tmp_path / "missing.avi", tmp_path / "out", rate_hz=1.0)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video at all")
    with pytest.raises(InputError, match="cannot read"):
        select_frames(junk, tmp_path / "out", rate_hz=1.0)
    video = pan_video(tmp_path / "pan.avi", 5)
    with pytest.raises(ValueError, match="exactly one"):
        select_frames(video, tmp_path / "out", overlap=0.5, rate_hz=2.0)
    with pytest.raises(ValueError, match="overlap"):
        select_frames(video, tmp_path / "out", overlap=1.5)


def test_a_truncated_video_is_short_and_never_replaces_whole_frames(tmp_path):
    """A video cut at half its bytes stopped at frame 60 of 120 and reported '3 frames written',
    exit 0; with --force it replaced the frames of the whole video."""
    from click.testing import CliRunner

    from rig.cli import main

    video = pan_video(tmp_path / "pan.avi", 40)
    whole = select_frames(video, tmp_path / "whole", rate_hz=5.0)
    assert not whole.short and whole.frames_read == 40 and whole.frames_listed == 40
    cut = tmp_path / "cut.avi"
    cut.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    short = select_frames(cut, tmp_path / "short", rate_hz=5.0)
    if short.frames_listed is None:
        pytest.skip("this OpenCV build lists no frame count for a cut AVI")
    assert short.short and short.frames_read < 30, (short.frames_read, short.frames_listed)
    assert not select_frames(video, tmp_path / "capped", rate_hz=5.0,
                             config=VideoFramesConfig(max_frames=2)).short  # stopped on purpose
    r = CliRunner().invoke(main, ["frames", str(cut), "--rate", "5", "--out", str(tmp_path / "new")])
    assert r.exit_code == 3 and f"the video ended at frame {short.frames_read} of the 40" in r.output, r.output
    r = CliRunner().invoke(main, ["frames", str(cut), "--rate", "5", "--out", str(tmp_path / "whole"), "--force"])
    assert r.exit_code == 2 and "the earlier frames in" in r.output, r.output
    assert sorted(p.name for p in (tmp_path / "whole").iterdir()) == sorted(p.name for p in whole.paths)
    r = CliRunner().invoke(main, ["frames", str(video), "--rate", "1e308", "--out", str(tmp_path / "every")])
    assert r.exit_code == 0 and len(list((tmp_path / "every").iterdir())) == 40, r.output  # was an OverflowError


@pytest.mark.parametrize("name, fmt", [("photo.png", "PNG"), ("photo.JPG", "JPEG"), ("photo.mp4", "JPEG"),
                                       ("photo.tif", "TIFF")])
def test_a_photo_is_refused_as_an_image_not_a_video(tmp_path, name, fmt):
    """OpenCV's FFmpeg backend opens a photo as a video of one frame at 25 fps: `rig frames
    photo.png` wrote frame_000000.png and exited 0. Told by the content, whatever the suffix."""
    from PIL import Image

    photo = tmp_path / name
    Image.fromarray(np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)).save(photo, format=fmt)
    with pytest.raises(InputError) as err:
        select_frames(photo, tmp_path / "out", rate_hz=1.0)
    assert str(err.value) == (f"{photo} is a {fmt} image, not a video: rig frames takes a video file; give a folder "
                              "of photos to rig reconstruct as it is")
    assert not (tmp_path / "out").exists()
    junk = tmp_path / "junk.jpeg"
    junk.write_bytes(b"not an image either")
    with pytest.raises(InputError, match=r"junk.jpeg is an image file by its suffix \(.jpeg\), not a video"):
        select_frames(junk, tmp_path / "out", rate_hz=1.0)


def test_a_photo_given_to_rig_frames_exits_2_naming_it(tmp_path):
    from click.testing import CliRunner

    from rig.cli import main

    photo = tmp_path / "DJI_0001.JPG"
    cv2.imwrite(str(photo), np.zeros((H, W, 3), np.uint8))
    r = CliRunner().invoke(main, ["frames", str(photo), "--rate", "1", "--out", str(tmp_path / "frames")])
    assert r.exit_code == 2, r.output
    assert f"rig: error: {photo} is a JPEG image, not a video: rig frames takes a video file" in r.output
    assert not (tmp_path / "frames").exists()
