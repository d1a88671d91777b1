"""The early self-calibration of the pipelined front end: it waits for exactly the pairs among
the first images, finds the focal from them, and stands aside when it cannot be trusted."""

import logging
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from reconstruct.early_focal import EarlyFocal
from reconstruct.focal import SelfCalibrationConfig
from reconstruct.inputs import centred_intrinsics, guess_intrinsics
from reconstruct.types import ViewInput
from test_focal import F_TRUE, _fundamental, _K, _ring

NUM = 12


def _views(tmp_path, sizes):
    tmp_path.mkdir(parents=True, exist_ok=True)
    views = []
    for i, (w, h) in enumerate(sizes):
        path = tmp_path / f"{i:04d}.png"
        if not cv2.imwrite(str(path), np.zeros((h, w), np.uint8)):
            raise OSError(f"could not write {path}")
        views.append(ViewInput(path.name, str(path), None))
    return views


@pytest.fixture
def ring():
    rng = np.random.default_rng(7)
    poses = _ring(NUM, 15.0, rng)
    pairs = [(i, j) for i in range(NUM) for j in (i + 1, i + 2) if j < NUM]
    K = _K(F_TRUE)
    fits = {k: (_fundamental(poses[a], poses[b], K), 200) for k, (a, b) in enumerate(pairs)}
    images = [SimpleNamespace(intrinsics=guess_intrinsics(640, 480)) for _ in range(NUM)]
    return poses, pairs, fits, images


def test_waits_for_the_first_images_pairs_then_finds_the_focal(tmp_path, ring):
    poses, pairs, fits, images = ring
    early = EarlyFocal(_views(tmp_path, [(640, 480)] * NUM), pairs, poses, SelfCalibrationConfig(early_fraction=0.5))
    first = [k for k, (a, b) in enumerate(pairs) if b < 6]
    later = [k for k in fits if k not in first]
    assert early.open and early.first_views == 6 and len(first) == 9
    order = later[:3] + first[::-1] + later[3:]  # pairs come in any order; the later ones do not count
    found = [k for k in order if early.fitted(k, fits[k], images)]
    assert found == [first[0]]  # the last of the early set to come in
    assert early.calibration.pairs == len(first) and early.calibration.method == "prior rotation angles"
    assert early.calibration.first_images == 6
    assert early.calibration.focal_px == pytest.approx(F_TRUE, rel=0.01)
    calibrated = early.intrinsics(images[9])
    assert calibrated.K[0, 0] == calibrated.K[1, 1] == early.calibration.focal_px
    other = SimpleNamespace(intrinsics=centred_intrinsics(900.0, 640, 480))  # a K of its own is kept
    assert early.intrinsics(other) is other.intrinsics


def test_stands_aside_for_mixed_sizes_a_fraction_of_one_and_no_focal(tmp_path, ring, caplog):
    poses, pairs, fits, images = ring
    mixed = [(640, 480)] * (NUM - 1) + [(480, 640)]
    for views, fraction in ((_views(tmp_path / "m", mixed), 0.5), (_views(tmp_path / "a", [(640, 480)] * NUM), 1.0)):
        early = EarlyFocal(views, pairs, poses, SelfCalibrationConfig(early_fraction=fraction))
        assert not early.open and not any(early.fitted(k, f, images) for k, f in fits.items())
        assert early.calibration is None
    early = EarlyFocal(_views(tmp_path / "n", [(640, 480)] * NUM), pairs, poses, SelfCalibrationConfig())
    assert early.open
    with caplog.at_level(logging.INFO, logger="reconstruct.early_focal"):
        assert not any(early.fitted(k, (None, 0), images) for k in fits)  # no F at all: no focal
    assert early.calibration is None and not early.open
    assert "found no focal" in caplog.text and "waiting for every pair" in caplog.text


def test_closing_ends_the_wait(tmp_path, ring):
    poses, pairs, fits, images = ring
    early = EarlyFocal(_views(tmp_path, [(640, 480)] * NUM), pairs, poses, SelfCalibrationConfig())
    early.close()
    assert not any(early.fitted(k, f, images) for k, f in fits.items()) and early.calibration is None


def test_early_fraction_is_checked():
    from reconstruct.errors import InputError

    for bad in (0.0, 1.5):
        with pytest.raises(InputError, match="early_fraction must be in"):
            SelfCalibrationConfig(early_fraction=bad)
