"""EXIF GPS as position priors: the tags Pillow reads back from a photo written with piexif, their
east-north-up metres (against pymap3d's round trip), and a photo folder's priors on, off or required."""

from __future__ import annotations

import cv2
import numpy as np
import piexif
import pymap3d
import pytest

from reconstruct.errors import InputError
from reconstruct.geotags import GpsFix, enu_positions_m, exif_gps, position_priors
from reconstruct.inputs import load_dataset

HOME = (46.8426, -91.9945, 198.3)


def _rational(value: float, den: int = 10000) -> tuple[int, int]:
    return int(round(value * den)), den


def _dms(deg: float) -> tuple:
    d = int(abs(deg))
    m = int((abs(deg) - d) * 60)
    s = (abs(deg) - d - m / 60) * 3600
    return (d, 1), (m, 1), _rational(s)


def write_geotagged_jpeg(path, lat, lon, alt, seed=0):
    img = np.random.default_rng(seed).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    cv2.imwrite(str(path), img)
    gps = {piexif.GPSIFD.GPSLatitudeRef: b"N" if lat >= 0 else b"S", piexif.GPSIFD.GPSLatitude: _dms(lat),
           piexif.GPSIFD.GPSLongitudeRef: b"E" if lon >= 0 else b"W", piexif.GPSIFD.GPSLongitude: _dms(lon),
           piexif.GPSIFD.GPSAltitudeRef: 0, piexif.GPSIFD.GPSAltitude: _rational(alt, 1000)}
    piexif.insert(piexif.dump({"GPS": gps}), str(path))


def _enu_fixes(offsets_m):
    fixes = []
    for e, n, u in offsets_m:
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, *HOME)
        fixes.append((float(lat), float(lon), float(alt)))
    return fixes


def test_exif_gps_reads_signed_degrees_and_altitude(tmp_path):
    write_geotagged_jpeg(tmp_path / "a.jpg", -33.5, -70.25, 512.0)
    fix = exif_gps(tmp_path / "a.jpg")
    assert fix.lat_deg == pytest.approx(-33.5, abs=1e-8) and fix.lon_deg == pytest.approx(-70.25, abs=1e-8)
    assert fix.alt_m == pytest.approx(512.0)
    cv2.imwrite(str(tmp_path / "plain.jpg"), np.zeros((8, 8, 3), np.uint8))
    assert exif_gps(tmp_path / "plain.jpg") is None
    (tmp_path / "junk.jpg").write_bytes(b"not a jpeg")
    assert exif_gps(tmp_path / "junk.jpg") is None


@pytest.mark.parametrize("altitude", [None, (0, 0)], ids=["no-altitude", "altitude-0/0"])
def test_a_fix_without_a_usable_altitude_is_no_position(tmp_path, altitude):
    """A missing GPSAltitude was read as 0 m (a prior a flight's height below the others, exit 0),
    and 0/0 as NaN (NaN priors and a cameras.json no strict parser reads)."""
    path = tmp_path / "a.jpg"
    write_geotagged_jpeg(path, 46.84, -91.99, 198.0)
    exif = piexif.load(str(path))
    if altitude is None:
        del exif["GPS"][piexif.GPSIFD.GPSAltitude]
    else:
        exif["GPS"][piexif.GPSIFD.GPSAltitude] = altitude
    piexif.insert(piexif.dump(exif), str(path))
    assert exif_gps(path) is None


def test_enu_positions_from_the_first_fix():
    offsets = np.array([[0.0, 0.0, 0.0], [12.0, -3.0, 1.5], [-40.0, 25.0, -2.0]])
    fixes = [GpsFix(*f) for f in _enu_fixes(offsets)]
    np.testing.assert_allclose(enu_positions_m(fixes), offsets, atol=1e-6)
    priors = position_priors(fixes)
    assert len(priors) == 3 and np.array_equal(priors[1][:3, :3], np.eye(3))
    np.testing.assert_allclose(priors[2][:3, 3], offsets[2], atol=1e-6)


def test_folder_with_gps_gets_position_priors_unless_off(tmp_path):
    offsets = [(0.0, 0.0, 30.0), (5.0, 0.0, 30.0), (10.0, 1.0, 30.0)]
    for k, (lat, lon, alt) in enumerate(_enu_fixes(offsets)):
        write_geotagged_jpeg(tmp_path / f"im{k}.jpg", lat, lon, alt, seed=k)
    ds = load_dataset(tmp_path)
    assert ds.prior_kind == "position" and not ds.prior_rotation_known and ds.prior_position_sigma_m == 3.0
    np.testing.assert_allclose(ds.views[2].prior_world_T_cam[:3, 3], np.subtract(offsets[2], offsets[0]), atol=1e-3)
    assert load_dataset(tmp_path, gps_priors=False).prior_kind == "none"
    assert load_dataset(tmp_path, no_priors=True, gps_priors=True).prior_kind == "none"
    cv2.imwrite(str(tmp_path / "im3.jpg"), np.zeros((48, 64, 3), np.uint8))  # one photo without GPS
    assert load_dataset(tmp_path).prior_kind == "none"
    with pytest.raises(InputError, match="im3.jpg"):
        load_dataset(tmp_path, gps_priors=True)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_an_unreadable_photo_is_skipped_and_the_others_keep_their_gps(tmp_path, caplog, damage):
    """One corrupt file in a drone folder turned the GPS priors off for every photo (a warning,
    the model in its own frame); ODM and COLMAP users expect that file skipped, by name."""
    offsets = [(0.0, 0.0, 30.0), (5.0, 0.0, 30.0), (10.0, 1.0, 30.0)]
    for k, (lat, lon, alt) in enumerate(_enu_fixes(offsets)):
        write_geotagged_jpeg(tmp_path / f"im{k}.jpg", lat, lon, alt, seed=k)
    bad = tmp_path / "im1b.jpg"
    if damage == "truncated":  # an interrupted copy: the EXIF (with its GPS) is there, the pixels end early
        write_geotagged_jpeg(bad, *_enu_fixes([(2.0, 0.0, 30.0)])[0], seed=9)
        bad.write_bytes(bad.read_bytes()[:-200])
    else:
        bad.write_bytes(b"" if damage == "empty" else b"\xff\xd8\xff not a jpeg" * 10)
    with caplog.at_level("WARNING", logger="reconstruct.inputs"):
        ds = load_dataset(tmp_path)
    assert ds.prior_kind == "position" and ds.prior_position_sigma_m == 3.0
    assert [v.name for v in ds.views] == ["im0.jpg", "im1.jpg", "im2.jpg"]
    np.testing.assert_allclose([v.prior_world_T_cam[:3, 3] for v in ds.views], offsets - np.array(offsets[0]), atol=1e-3)
    reason = {"garbage": "not an image (", "truncated": "truncated JPEG (", "empty": "empty file (0 bytes)"}[damage]
    assert len(ds.skipped) == 1 and ds.skipped[0][0] == "im1b.jpg" and ds.skipped[0][1].startswith(reason)
    assert f"1 unreadable files skipped, the EXIF GPS of the other 3 photos used: im1b.jpg: {reason}" in caplog.text
    assert load_dataset(tmp_path, gps_priors=True).prior_kind == "position"  # required: still no error for it
    assert load_dataset(tmp_path, gps_priors=False).skipped == ()  # no priors: the load reports it, as before


def test_a_readable_photo_without_gps_still_turns_the_priors_off_beside_an_unreadable_one(tmp_path):
    for k, (lat, lon, alt) in enumerate(_enu_fixes([(0.0, 0.0, 30.0), (5.0, 0.0, 30.0)])):
        write_geotagged_jpeg(tmp_path / f"im{k}.jpg", lat, lon, alt, seed=k)
    cv2.imwrite(str(tmp_path / "im2.jpg"), np.zeros((48, 64, 3), np.uint8))
    (tmp_path / "im3.jpg").write_bytes(b"not a jpeg")
    ds = load_dataset(tmp_path)
    assert ds.prior_kind == "none" and len(ds.views) == 4  # the unreadable one is left to the load's reason
    with pytest.raises(InputError, match=r"1 have none \(or no altitude\): im2.jpg$"):
        load_dataset(tmp_path, gps_priors=True)
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("a.jpg", "b.jpg"):  # nothing readable: no priors, nothing skipped, every load says why
        (broken / name).write_bytes(b"")
    ds = load_dataset(broken)
    assert ds.prior_kind == "none" and [v.name for v in ds.views] == ["a.jpg", "b.jpg"] and ds.skipped == ()


def test_brighton_folder_with_a_damaged_photo_and_a_broken_link_keeps_its_gps(shared_data, tmp_path, caplog):
    """The 18 DJI photos (read in place through links) with a garbage file and a dangling link
    beside them: the same 18 position priors as the clean folder, each stray file named."""
    photos = sorted((shared_data("odm_brighton_beach") / "images").iterdir())
    clean, dirty = tmp_path / "clean", tmp_path / "dirty"
    for folder in (clean, dirty):
        folder.mkdir()
        for p in photos:
            (folder / p.name).symlink_to(p)
    (dirty / "DJI_9999.JPG").write_bytes(b"\xff\xd8\xff\xe1" + bytes(500))  # a copy stopped inside the EXIF
    (dirty / "DJI_0000.JPG").symlink_to(tmp_path / "unmounted" / "DJI_0000.JPG")
    with caplog.at_level("WARNING"):
        ds = load_dataset(dirty)
    want = load_dataset(clean)
    assert ds.prior_kind == want.prior_kind == "position" and len(ds.views) == 18
    np.testing.assert_array_equal([v.prior_world_T_cam for v in ds.views], [v.prior_world_T_cam for v in want.views])
    assert [n for n, _ in ds.skipped] == ["DJI_9999.JPG"]
    assert "1 unreadable files skipped, the EXIF GPS of the other 18 photos used: DJI_9999.JPG: " in caplog.text
    assert f"1 broken symbolic links skipped (the file they point to is missing): DJI_0000.JPG -> {tmp_path}" in caplog.text
