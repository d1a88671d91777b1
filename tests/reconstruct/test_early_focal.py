"""The early self-calibration of the pipelined front end: it waits for exactly the pairs among
the first images, finds the focal from them, and stands aside when it cannot be trusted."""

import logging

import numpy as np
import pytest

from reconstruct.early_focal import EarlyFocal
from reconstruct.focal import SelfCalibrationConfig
from reconstruct.view_intrinsics import centred_intrinsics, guess_intrinsics
from reconstruct.types import ViewInput
from test_focal import F_TRUE, _fundamental, _K, _ring

NUM = 12


def _views(sizes):
    """Views as `load_dataset` gives them: intrinsics of each header's size, None without one."""
    return [ViewInput(f"{i:04d}.png", f"/nonexistent/{i:04d}.png", None if wh is None else guess_intrinsics(*wh))
            for i, wh in enumerate(sizes)]


@pytest.fixture
def ring():
    rng = np.random.default_rng(7)
    poses = _ring(NUM, 15.0, rng)
    pairs = [(i, j) for i in range(NUM) for j in (i + 1, i + 2) if j < NUM]
    K = _K(F_TRUE)
    fits = {k: (_fundamental(poses[a], poses[b], K), 200) for k, (a, b) in enumerate(pairs)}
    guess = guess_intrinsics(640, 480)
    return poses, pairs, fits, (guess, guess)


def test_waits_for_the_first_images_pairs_then_finds_the_focal(ring):
    poses, pairs, fits, guess = ring
    early = EarlyFocal(_views([(640, 480)] * NUM), pairs, poses,
                       SelfCalibrationConfig(early_fraction=0.5, early_min_pairs=9))
    first = [k for k, (a, b) in enumerate(pairs) if b < 6]
    later = [k for k in fits if k not in first]
    assert early.open and early.first_views == 6 and len(first) == 9
    order = later[:3] + first[::-1] + later[3:]  # pairs come in any order; the later ones do not count
    found = [k for k in order if early.fitted(k, fits[k], guess)]
    assert found == [first[0]]  # the last of the early set to come in
    assert early.calibration.pairs == len(first) and early.calibration.method == "prior rotation angles"
    assert early.calibration.first_images == 6
    assert early.calibration.focal_px == pytest.approx(F_TRUE, rel=0.01)
    calibrated = early.intrinsics(guess[0])
    assert calibrated.K[0, 0] == calibrated.K[1, 1] == early.calibration.focal_px
    other = centred_intrinsics(900.0, 640, 480)  # a K of its own is kept
    assert early.intrinsics(other) is other


def test_stands_aside_for_mixed_sizes_few_pairs_a_fraction_of_one_and_no_focal(ring, caplog):
    poses, pairs, fits, guess = ring
    mixed = [(640, 480)] * (NUM - 1) + [(480, 640)]
    one_size = [(640, 480)] * NUM
    for views, config in ((_views(mixed), SelfCalibrationConfig(early_min_pairs=9)),
                          (_views(one_size), SelfCalibrationConfig(early_fraction=1.0)),
                          (_views(one_size), SelfCalibrationConfig(early_min_pairs=10))):  # 9 pairs
        early = EarlyFocal(views, pairs, poses, config)
        assert not early.open and not any(early.fitted(k, f, guess) for k, f in fits.items())
        assert early.calibration is None
    early = EarlyFocal(_views(one_size), pairs, poses, SelfCalibrationConfig(early_min_pairs=9))
    assert early.open
    with caplog.at_level(logging.INFO, logger="reconstruct.early_focal"):
        assert not any(early.fitted(k, (None, 0), guess) for k in fits)  # no F at all: no focal
    assert early.calibration is None and not early.open
    assert "found no focal" in caplog.text and "waiting for every pair" in caplog.text


def test_an_unreadable_or_undecodable_image_leaves_the_early_set(ring):
    poses, pairs, fits, guess = ring
    views = _views([(640, 480)] * 9 + [None] + [(640, 480)] * 2)  # a later image without a header: no size
    first = [k for k, (a, b) in enumerate(pairs) if b < 6]
    kept = [k for k in first if 2 not in pairs[k]]
    for min_pairs, found in ((5, True), (6, False)):  # 5 pairs are left without image 2's
        early = EarlyFocal(views, pairs, poses, SelfCalibrationConfig(early_min_pairs=min_pairs))
        assert early.open
        assert not any(early.fitted(k, fits[k], guess) for k in kept)  # still waits for the pairs of image 2
        assert early.image_failed(2) is found and not early.open  # image 2 does not decode: its pairs leave the set
        assert (early.calibration is not None) is found
    assert early.image_failed(3) is False  # once decided, it stays decided
    early = EarlyFocal(views, pairs, poses, SelfCalibrationConfig(early_min_pairs=5))
    for k in kept:
        early.fitted(k, fits[k], guess)
    early.image_failed(2)
    assert early.calibration.pairs == len(kept) == 5
    assert early.calibration.focal_px == pytest.approx(F_TRUE, rel=0.01)


def test_closing_ends_the_wait(ring):
    poses, pairs, fits, guess = ring
    early = EarlyFocal(_views([(640, 480)] * NUM), pairs, poses, SelfCalibrationConfig(early_min_pairs=9))
    early.close()
    assert not any(early.fitted(k, f, guess) for k, f in fits.items()) and early.calibration is None


def test_early_fraction_is_checked():
    from reconstruct.errors import InputError

    for bad in (0.0, 1.5):
        with pytest.raises(InputError, match="early_fraction must be in"):
            SelfCalibrationConfig(early_fraction=bad)
    with pytest.raises(InputError, match="early_min_pairs must be >= 1"):
        SelfCalibrationConfig(early_min_pairs=0)
