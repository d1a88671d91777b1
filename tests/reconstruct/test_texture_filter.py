"""The DBSCAN repeated-texture pre-filter (first paper, 4.1.1)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from reconstruct.features import detect_sift
from reconstruct.texture_filter import (
    TextureFilterConfig,
    filter_features,
    filter_repeated_texture,
    normalise_descriptors,
)


def test_clustered_descriptors_rejected_unique_kept():
    rng = np.random.default_rng(0)
    centres = normalise_descriptors(rng.random((5, 128)).astype(np.float32))
    clustered = np.repeat(centres, 20, axis=0) + rng.normal(0, 0.004, (100, 128))
    unique = rng.random((100, 128))
    desc = (np.vstack([clustered, unique]) * 300).astype(np.float32)  # SIFT-like scale: irrelevant
    res = filter_repeated_texture(desc)
    np.testing.assert_array_equal(res.kept, np.arange(100, 200))
    assert res.report.num_clusters == 5 and res.report.num_rejected == 100 and res.report.num_kept == 100
    assert set(res.labels[:100]) == {0, 1, 2, 3, 4} and np.all(res.labels[100:] == -1)


def test_pairs_survive_min_samples_and_tiny_inputs_are_skipped():
    rng = np.random.default_rng(1)
    a = normalise_descriptors(rng.random((1, 128)).astype(np.float32))
    twins = np.vstack([a, a + 0.001, rng.random((30, 128)).astype(np.float32)])
    assert filter_repeated_texture(twins).report.num_rejected == 0          # 2 < min_samples 3
    assert filter_repeated_texture(twins, TextureFilterConfig(min_samples=2)).report.num_rejected == 2
    tiny = filter_repeated_texture(twins[:2])
    assert tiny.report.skipped and tiny.kept.tolist() == [0, 1]
    big = filter_repeated_texture(twins, TextureFilterConfig(max_features=10))
    assert big.report.skipped and big.report.num_kept == 32
    with pytest.raises(ValueError):
        TextureFilterConfig(eps=0)


def repeated_texture_image(seed=0):
    """A 512x640 image of one 64 px noise tile repeated, with four unique 96 px noise squares.

    Returns (image BGR, unique-region mask)."""
    rng = np.random.default_rng(seed)

    def noise(shape):
        n = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.6)
        return cv2.normalize(n, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)

    img = np.tile(noise((64, 64)), (8, 10))
    mask = np.zeros(img.shape, np.uint8)
    for y, x in [(40, 60), (300, 90), (120, 400), (360, 480)]:
        img[y:y + 96, x:x + 96] = noise((96, 96))
        mask[y:y + 96, x:x + 96] = 1
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), mask


def test_paper_claim_on_a_warped_repeated_texture():
    """Features on the repeated tile are clustered and rejected (> 70 %); features on the unique
    squares are kept (> 70 %), in a perspective view of the texture."""
    img, mask = repeated_texture_image()
    H = np.array([[0.9, 0.08, 20.0], [-0.05, 0.95, 15.0], [1e-4, 5e-5, 1.0]])
    view = cv2.warpPerspective(img, H, (640, 512), flags=cv2.INTER_LINEAR)
    unique_mask = cv2.warpPerspective(mask, H, (640, 512), flags=cv2.INTER_NEAREST)
    valid = cv2.warpPerspective(np.ones_like(mask), H, (640, 512), flags=cv2.INTER_NEAREST)
    # classify with a safety band: 12 px away from every boundary between the two kinds
    kernel = np.ones((25, 25), np.uint8)
    deep_unique = cv2.erode(unique_mask, kernel) > 0
    deep_tile = (cv2.erode(valid, kernel) > 0) & (cv2.dilate(unique_mask, kernel) == 0)
    f = detect_sift(view)
    kept, res = filter_features(f)
    r = np.rint(f.points_px).astype(int)
    on_tile = deep_tile[r[:, 1], r[:, 0]]
    on_unique = deep_unique[r[:, 1], r[:, 0]]
    assert on_tile.sum() > 200 and on_unique.sum() > 40
    is_kept = np.zeros(len(f), bool)
    is_kept[res.kept] = True
    assert (~is_kept[on_tile]).mean() > 0.7
    assert is_kept[on_unique].mean() > 0.7
    assert len(kept) == res.report.num_kept and res.report.num_clusters > 5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gram_dbscan_matches_sklearn(seed):
    rng = np.random.default_rng(seed)
    centres = normalise_descriptors(rng.random((8, 128)).astype(np.float32))
    clustered = np.repeat(centres, 6, axis=0) + rng.normal(0, 0.012, (48, 128))
    desc = np.vstack([clustered, rng.random((400, 128)), np.zeros((2, 128))]).astype(np.float32)
    desc = desc[rng.permutation(len(desc))]
    gram = filter_repeated_texture(desc, TextureFilterConfig(eps=0.2))
    ref = filter_repeated_texture(desc, TextureFilterConfig(eps=0.2, algorithm="brute"))
    np.testing.assert_array_equal(gram.kept, ref.kept)
    assert gram.report == ref.report and gram.report.num_clusters >= 6
    np.testing.assert_array_equal(gram.labels == -1, ref.labels == -1)
