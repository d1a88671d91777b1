"""Inputs: folders with K.txt / calibration YAML / EXIF / nothing, stacks, corrupt images."""

import shutil

import cv2
import numpy as np
import pytest
import yaml
from PIL import Image

from capture.stack import StackWriter
from reconstruct.errors import InputError
from reconstruct.inputs import load_dataset, load_image
from reconstruct.view_intrinsics import FOCAL_GUESS_FACTOR, exif_focal_px, read_given_intrinsics

K = np.array([[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]])


def noise_image(seed, w=64, h=48):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def write_folder(folder, n=3, w=64, h=48):
    folder.mkdir()
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:02d}.png"), noise_image(i, w, h))
    return folder


def test_folder_with_text_K(tmp_path):
    folder = write_folder(tmp_path / "imgs")
    kfile = tmp_path / "K.txt"
    kfile.write_text("500 0 319.5\n0 510 239.5\n0 0 1\n")
    ds = load_dataset(folder, kfile)
    assert [v.name for v in ds.views] == ["00.png", "01.png", "02.png"]
    assert ds.kind == "folder" and not ds.intrinsics_estimated and not ds.has_priors
    assert ds.intrinsics_source == f"file:{kfile}"
    np.testing.assert_array_equal(ds.views[1].intrinsics.K, K)
    assert (ds.views[1].intrinsics.width_px, ds.views[1].intrinsics.height_px) == (64, 48)


def test_folder_with_calibration_yaml_and_size_mismatch(tmp_path):
    folder = write_folder(tmp_path / "imgs")
    yfile = tmp_path / "cam.yaml"
    yfile.write_text(yaml.safe_dump({"width_px": 64, "height_px": 48, "K": K.tolist(), "dist": [0.1, -0.01, 0, 0, 0]}))
    ds = load_dataset(folder, yfile)
    np.testing.assert_allclose(ds.views[0].intrinsics.dist, [0.1, -0.01, 0, 0, 0])
    yfile.write_text(yaml.safe_dump({"width_px": 640, "height_px": 480, "K": K.tolist(), "dist": [0] * 5}))
    with pytest.raises(InputError, match="64x48 px but the intrinsics are for 640x480"):
        load_dataset(folder, yfile)


def test_bad_intrinsics_files(tmp_path):
    f = tmp_path / "K.txt"
    f.write_text("1 2 3 4")
    with pytest.raises(InputError, match="expected 9 numbers"):
        read_given_intrinsics(f)
    f.write_text("500 0 1 0 500 1 0 1 1")
    with pytest.raises(InputError, match="last row"):
        read_given_intrinsics(f)
    with pytest.raises(InputError, match="cannot read"):
        read_given_intrinsics(tmp_path / "nope.txt")


def test_real_strecha_K(shared_data):
    images = shared_data("strecha_fountain_p11") / "images"
    Kr, dist, size = read_given_intrinsics(images / "K.txt")
    assert Kr[0, 0] == pytest.approx(2759.48) and Kr[1, 2] == pytest.approx(1006.81) and size is None


def test_a_self_calibrated_folder_is_one_camera(tmp_path):
    """One photo stripped of its EXIF (or of another size) made every image fail with 'calibration
    in the graph needs one shared camera', exit 2."""
    folder = write_folder(tmp_path / "imgs", n=4, w=80, h=60)
    cv2.imwrite(str(folder / "wide.png"), noise_image(9, 72, 60))
    ds = load_dataset(folder)
    assert [v.name for v in ds.views] == ["00.png", "01.png", "02.png", "03.png"]
    assert ds.skipped == (("wide.png", "72x60 px where 4 photos are 80x60: a focal length estimated in the bundle is "
                                       "one camera's (give --intrinsics to use every size)"),)
    assert ds.intrinsics_estimated and len({v.intrinsics.K.tobytes() for v in ds.views}) == 1
    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = 36  # 35 mm equivalent 36 mm: f = max(w, h)
    for k in range(3):
        Image.fromarray(noise_image(20 + k, 80, 60)).save(folder / f"e{k}.jpg", exif=exif)
    ds = load_dataset(folder)
    assert {v.intrinsics.K[0, 0] for v in ds.views} == {80.0} and ds.intrinsics_source == "exif"
    # photos of another size with their own EXIF focal are a second camera with known intrinsics: kept
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for k in range(6):
        Image.fromarray(noise_image(30 + k, 100, 75)).save(mixed / f"a{k}.jpg", exif=exif)
    for k in range(4):
        Image.fromarray(noise_image(40 + k, 80, 60)).save(mixed / f"b{k}.jpg", exif=exif)
    cv2.imwrite(str(mixed / "b9.png"), noise_image(50, 80, 60))  # stripped
    ds = load_dataset(mixed)
    assert len(ds.views) == 11 and not ds.skipped and not ds.intrinsics_estimated
    assert {v.name: v.intrinsics.K[0, 0] for v in ds.views}["b9.png"] == 80.0


def test_a_tiff_with_exif_and_a_header_claiming_too_many_pixels_do_not_crash(tmp_path):
    """A TIFF's EXIF sub-IFD was read after its file closed (ValueError: seek of closed file), and
    a 68-byte PNG saying 100000 x 100000 raised Pillow's DecompressionBombError: tracebacks."""
    import struct
    import zlib

    from rig.core.images import image_size_px

    exif = Image.Exif()
    sub = exif.get_ifd(0x8769)
    sub[0x920A], sub[0xA20E], sub[0xA210], sub[0xA002] = 4.0, 100.0, 4, 800
    Image.fromarray(noise_image(5, 80, 60)).save(tmp_path / "a.jpg", exif=exif)
    with Image.open(tmp_path / "a.jpg") as jpeg:  # a camera's EXIF block, as a converter keeps it in a TIFF
        Image.fromarray(noise_image(5, 80, 60)).save(tmp_path / "a.tif", exif=jpeg.info["exif"])
    assert exif_focal_px(tmp_path / "a.tif", 80, 60) == pytest.approx(4.0 * 100.0 * 80 / 800)
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)
    chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    (tmp_path / "huge.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))
    assert image_size_px(tmp_path / "huge.png") is None
    assert exif_focal_px(tmp_path / "huge.png", 80, 60) is None


def test_no_intrinsics_guess_and_exif(tmp_path):
    folder = write_folder(tmp_path / "imgs", n=2, w=80, h=60)
    ds = load_dataset(folder)
    assert ds.intrinsics_estimated and ds.intrinsics_source == "guess"
    assert ds.views[0].intrinsics.K[0, 0] == pytest.approx(FOCAL_GUESS_FACTOR * 80)
    assert ds.views[0].intrinsics.K[:2, 2] == pytest.approx([39.5, 29.5])
    # JPEG with EXIF: FocalLength 4 mm, focal plane 100 px / mm, written at 800 px width
    exif = Image.Exif()
    sub = exif.get_ifd(0x8769)
    sub[0x920A] = 4.0
    sub[0xA20E] = 100.0
    sub[0xA210] = 4  # mm
    sub[0xA002] = 800
    Image.fromarray(noise_image(5, 80, 60)).save(folder / "exif.jpg", exif=exif)
    assert exif_focal_px(folder / "exif.jpg", 80, 60) == pytest.approx(4.0 * 100.0 * 80 / 800)
    exif35 = Image.Exif()
    exif35.get_ifd(0x8769)[0xA405] = 36
    Image.fromarray(noise_image(6, 80, 60)).save(folder / "f35.jpg", exif=exif35)
    ds = load_dataset(folder)
    by = {v.name: v for v in ds.views}
    assert by["exif.jpg"].intrinsics.K[0, 0] == pytest.approx(40.0)
    assert by["f35.jpg"].intrinsics.K[0, 0] == pytest.approx(80.0)
    # two EXIF focals that disagree (a zoom) give the photos without one no focal to take: guessed
    assert ds.intrinsics_source == "exif+guess" and ds.intrinsics_estimated
    assert exif_focal_px(folder / "00.png", 80, 60) is None
    # PNG: the eXIf chunk ahead of the pixel data (where PIL writes it) is read from the header
    Image.fromarray(noise_image(7, 80, 60)).save(folder / "exif.png", exif=exif.tobytes())
    assert exif_focal_px(folder / "exif.png", 80, 60) == pytest.approx(4.0 * 100.0 * 80 / 800)


def test_real_exif_lund(shared_data):
    images = shared_data("opensfm_lund") / "images"
    first = sorted(images.iterdir())[0]
    assert exif_focal_px(first, 1024, 768) == pytest.approx(35 / 36 * 1024)


def test_corrupt_and_missing_image_reported_not_raised(tmp_path):
    folder = write_folder(tmp_path / "imgs", n=2)
    (folder / "bad.jpg").write_bytes(b"\xff\xd8\xff garbage, not a jpeg" * 10)
    kfile = tmp_path / "K.txt"
    kfile.write_text("500 0 31.5 0 510 23.5 0 0 1")
    ds = load_dataset(folder, kfile)
    bad = [v for v in ds.views if v.name == "bad.jpg"][0]
    assert bad.intrinsics is None  # size unknown
    loaded = load_image(bad)
    assert loaded.image is None and "bad.jpg: cannot decode" in loaded.reason
    good = load_image(ds.views[0])
    assert good.reason is None and good.image.shape == (48, 64, 3)
    shutil.rmtree(folder)
    gone = load_image(ds.views[0])
    assert gone.image is None and "cannot read" in gone.reason


def test_downscale_adjusts_intrinsics(tmp_path):
    folder = write_folder(tmp_path / "imgs", n=1, w=64, h=48)
    kfile = tmp_path / "K.txt"
    kfile.write_text("100 0 31.5 0 100 23.5 0 0 1")
    view = load_dataset(folder, kfile).views[0]
    loaded = load_image(view, max_image_px=32)
    assert loaded.image.shape == (24, 32, 3) and loaded.scale == 0.5
    np.testing.assert_allclose(loaded.intrinsics.K, [[50, 0, 15.5], [0, 50, 11.5], [0, 0, 1]])
    assert load_image(view, max_image_px=100).scale == 1.0


def stack_header(n, camera=True):
    h = {"stack_id": "s1", "plant_id": "p1", "plan": {"name": "t", "params": {}, "shots": [{"index": i} for i in range(n)]},
         "pose_prior_sigmas": {"position_m": 0.002, "rotation_deg": 0.25}}
    if camera:
        h["camera"] = {"K": K.tolist(), "dist": [0.0] * 5, "width_px": 64, "height_px": 48, "intrinsics_source": "config"}
    return h


def write_stack(path, n=3, camera=True):
    w = StackWriter.create(path, stack_header(n, camera))
    poses = []
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = [0.1 * i, 0.2, 0.3]
        poses.append(T)
        w.add_image(i, noise_image(i), {"world_T_cam": T.tolist(), "world_T_cam_source": "encoders"})
    w.mark_complete()
    return poses


def test_stack_with_priors(tmp_path):
    poses = write_stack(tmp_path / "st")
    ds = load_dataset(tmp_path / "st")
    assert ds.kind == "stack" and ds.has_priors and ds.intrinsics_source == "stack"
    assert ds.prior_position_sigma_m == 0.002 and ds.prior_rotation_sigma_deg == 0.25
    np.testing.assert_array_equal(ds.views[2].prior_world_T_cam, poses[2])
    np.testing.assert_array_equal(ds.views[0].intrinsics.K, K)
    ds2 = load_dataset(tmp_path / "st", no_priors=True)
    assert not ds2.has_priors and ds2.prior_position_sigma_m is None


def test_stack_without_camera_and_missing_image(tmp_path):
    write_stack(tmp_path / "st", camera=False)
    (tmp_path / "st" / "images" / "0001.png").unlink()
    ds = load_dataset(tmp_path / "st")
    assert ds.intrinsics_estimated and ds.intrinsics_source == "guess"
    assert [v.name for v in ds.views] == ["0000.png", "0002.png"]
    assert ds.skipped[0][0] == "0001.png" and "not on disk" in ds.skipped[0][1]


def test_not_a_stack_or_folder(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_dataset(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no image files"):
        load_dataset(tmp_path / "empty")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "manifest.json").write_text("{not json")
    with pytest.raises(InputError, match="cannot read manifest"):
        load_dataset(tmp_path / "broken")


def test_an_image_under_sixteen_pixels_is_skipped_as_too_small(tmp_path):
    """1x1 and 10x10 photos went through to 'not registered: 0 2D-3D correspondences < 12'."""
    from reconstruct.inputs import ViewInput

    cv2.imwrite(str(tmp_path / "tiny.png"), noise_image(1, 10, 10))
    loaded = load_image(ViewInput("tiny.png", str(tmp_path / "tiny.png"), None))
    assert loaded.image is None and loaded.reason == "image tiny.png: 10x10 px is too small (a side under 16 px)"


def test_copies_and_links_of_a_photo_are_skipped_as_the_same_image(tmp_path):
    """A byte-identical copy or a symlink to a photo was registered as a second camera at the same
    pose, exit 0 and no word."""
    import shutil

    folder = write_folder(tmp_path / "imgs", n=3, w=80, h=60)
    shutil.copy(folder / "00.png", folder / "03.png")
    (folder / "04.png").symlink_to(folder / "01.png")
    ds = load_dataset(folder)
    assert [v.name for v in ds.views] == ["00.png", "01.png", "02.png"]
    assert sorted(ds.skipped) == [("03.png", "the same image as 00.png (a copy or a link)"),
                                  ("04.png", "the same image as 01.png (a copy or a link)")]
