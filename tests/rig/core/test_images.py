"""Image files: what is wrong with a damaged one (named for the message), and broken links in a
photo folder named in one warning instead of dropped silently."""

import cv2
import numpy as np
from PIL import Image

from rig.core.images import image_files, image_problem


def _noise(seed, w=64, h=48):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_image_problem_names_empty_garbage_and_truncated_files(tmp_path):
    for suffix in (".jpg", ".png"):
        cv2.imwrite(str(tmp_path / f"whole{suffix}"), _noise(1))
        data = (tmp_path / f"whole{suffix}").read_bytes()
        (tmp_path / f"cut{suffix}").write_bytes(data[: len(data) // 2])
        (tmp_path / f"padded{suffix}").write_bytes(data + bytes(200))  # bytes after the end marker: whole
        assert image_problem(tmp_path / f"whole{suffix}") is None
        assert image_problem(tmp_path / f"padded{suffix}") is None
    jpeg_cut = len((tmp_path / "cut.jpg").read_bytes())
    assert image_problem(tmp_path / "cut.jpg").startswith(f"truncated JPEG ({jpeg_cut} bytes, no end-of-image marker): "
                                                          "image file is truncated")
    assert image_problem(tmp_path / "cut.png").startswith("truncated PNG (")
    (tmp_path / "empty.jpg").write_bytes(b"")
    assert image_problem(tmp_path / "empty.jpg") == "empty file (0 bytes)"
    (tmp_path / "junk.jpg").write_bytes(b"not an image")
    assert image_problem(tmp_path / "junk.jpg") == "not an image (12 bytes, no JPEG, PNG, TIFF or BMP header)"
    assert image_problem(tmp_path / "none.jpg") == "cannot read: No such file or directory"


def test_a_truncated_multi_picture_jpeg_is_named_as_a_jpeg(tmp_path):
    """A DJI photo with its preview is an MPO to Pillow: it was taken for whole without a look at
    its end. Cut in its preview (after the main image's end marker) it still decodes whole."""
    path = tmp_path / "dji.jpg"
    Image.fromarray(_noise(2)).save(path, format="MPO", save_all=True, append_images=[Image.fromarray(_noise(3))])
    with Image.open(path) as im:
        assert im.format == "MPO"
    assert image_problem(path) is None
    data = path.read_bytes()
    path.write_bytes(data[:-300])
    assert image_problem(path) is None
    path.write_bytes(data[: len(data) // 4])
    assert image_problem(path).startswith(f"truncated JPEG ({len(data) // 4} bytes, no end-of-image marker): ")


def test_broken_links_are_named_in_one_warning(tmp_path, caplog):
    cv2.imwrite(str(tmp_path / "a.png"), _noise(1))
    (tmp_path / "b.png").symlink_to(tmp_path / "a.png")
    (tmp_path / "c.JPG").symlink_to(tmp_path / "gone" / "c.JPG")
    (tmp_path / "d.png").symlink_to(tmp_path / "d.png")  # a loop
    (tmp_path / "notes.txt").symlink_to(tmp_path / "gone.txt")  # no image either way: not reported
    with caplog.at_level("WARNING", logger="rig.core.images"):
        assert [p.name for p in image_files(tmp_path)] == ["a.png", "b.png"]
    assert len(caplog.records) == 1
    assert caplog.records[0].getMessage() == (f"{tmp_path}: 2 broken symbolic links skipped (the file they point to "
                                              f"is missing): c.JPG -> {tmp_path / 'gone' / 'c.JPG'}, "
                                              f"d.png -> {tmp_path / 'd.png'}")
