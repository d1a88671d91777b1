"""Two-nearest-neighbour matching and the ratio-test split into hypothesis / validation sets."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.features import empty_features
from reconstruct.matching import RatioTestConfig, ratio_test_split, two_nearest
from reconstruct.texture_filter import normalise_descriptors
from reconstruct.types import Features


def feats(desc):
    n = len(desc)
    return Features(np.zeros((n, 2)), np.ascontiguousarray(desc, dtype=np.float32), np.zeros((n, 3), np.uint8))


def scenario(seed=0, n=200, n_ambiguous=60):
    """Image 2 holds a noisy, shuffled copy of image 1's descriptors; for the first
    `n_ambiguous` features it also holds a second, almost equally close look-alike."""
    rng = np.random.default_rng(seed)
    d1 = normalise_descriptors(rng.random((n, 128)).astype(np.float32))
    copy = d1 + rng.normal(0, 0.01, d1.shape).astype(np.float32)
    twin = d1[:n_ambiguous] + rng.normal(0, 0.01, (n_ambiguous, 128)).astype(np.float32)
    d2 = np.vstack([copy, twin])
    perm = rng.permutation(len(d2))
    d2 = d2[perm]
    where = np.argsort(perm)  # where[k] = new row of old row k
    return d1, d2, where[:n], where[n:]


def test_split_sends_unambiguous_to_hypothesis_and_ambiguous_to_validation():
    d1, d2, true_row, twin_row = scenario()
    m = ratio_test_split(feats(d1), feats(d2), 3, 7)
    assert (m.i1, m.i2) == (3, 7)
    assert m.hypothesis.dtype == np.int64 and m.validation.dtype == np.int64
    hyp = dict(map(tuple, m.hypothesis))
    val = dict(map(tuple, m.validation))
    assert set(range(60, 200)) <= set(hyp) and len(hyp) <= 140 + 3  # ratios ~1 +- 0.09 for twins
    assert len(set(val) & set(range(60))) >= 57 and set(val) <= set(range(60))
    assert all(hyp[i] == true_row[i] for i in range(60, 200))
    # the validation nearest neighbour is the copy or its twin: correct information, ambiguous
    assert all(val[i] in (true_row[i], twin_row[i]) for i in val)
    assert not set(hyp) & set(val)


def test_ratio_and_validation_cap():
    d1, d2, _, _ = scenario(1)
    strict = ratio_test_split(feats(d1), feats(d2), 0, 1, RatioTestConfig(ratio=0.16))
    loose = ratio_test_split(feats(d1), feats(d2), 0, 1, RatioTestConfig(ratio=0.8))
    assert 0 < len(strict.hypothesis) < len(loose.hypothesis)  # unambiguous ratios ~0.11 / 0.7
    assert len(strict.hypothesis) + len(strict.validation) == 200
    capped = ratio_test_split(feats(d1), feats(d2), 0, 1, RatioTestConfig(ratio=0.16, max_validation_ratio=0.5))
    assert len(capped.hypothesis) == len(strict.hypothesis) and len(capped.validation) < len(strict.validation)
    nn = two_nearest(d1, d2)
    assert np.all(nn.dist1 <= nn.dist2)
    with pytest.raises(ValueError):
        RatioTestConfig(ratio=0.8, max_validation_ratio=0.5)


def test_mutual_check_removes_many_to_one():
    rng = np.random.default_rng(2)
    d2 = normalise_descriptors(rng.random((50, 128)).astype(np.float32))
    d1 = np.vstack([d2 + rng.normal(0, 0.01, d2.shape), d2[:10] + rng.normal(0, 0.05, (10, 128))]).astype(np.float32)
    plain = ratio_test_split(feats(d1), feats(d2), 0, 1)
    mutual = ratio_test_split(feats(d1), feats(d2), 0, 1, RatioTestConfig(mutual=True))
    all_plain = np.vstack([plain.hypothesis, plain.validation])
    all_mutual = np.vstack([mutual.hypothesis, mutual.validation])
    assert len(np.unique(all_plain[:, 1])) < len(all_plain)          # rows 50..59 duplicate targets
    assert len(np.unique(all_mutual[:, 1])) == len(all_mutual) == 50
    assert np.all(all_mutual[:, 0] == all_mutual[:, 1])


def test_flann_agrees_with_brute_force_and_empty_inputs():
    d1, d2, _, _ = scenario(3, n=300, n_ambiguous=0)
    bf = ratio_test_split(feats(d1), feats(d2), 0, 1)
    fl = ratio_test_split(feats(d1), feats(d2), 0, 1, RatioTestConfig(matcher="flann", flann_checks=256))
    common = set(map(tuple, bf.hypothesis)) & set(map(tuple, fl.hypothesis))
    assert len(common) >= 0.95 * len(bf.hypothesis)
    e = ratio_test_split(empty_features(), feats(d2), 0, 1)
    assert e.hypothesis.shape == (0, 2) and e.validation.shape == (0, 2)
    e = ratio_test_split(feats(d1), empty_features(), 0, 1)
    assert e.hypothesis.shape == (0, 2) and e.validation.shape == (0, 2)


def test_gemm_matcher_is_exact_like_brute_force():
    d1, d2, _, _ = scenario(4, n=500, n_ambiguous=100)
    gemm = two_nearest(d1, d2, RatioTestConfig(matcher="gemm"))
    bf = two_nearest(d1, d2, RatioTestConfig(matcher="bf"))
    np.testing.assert_array_equal(gemm.index1, bf.index1)
    np.testing.assert_allclose(gemm.dist1, bf.dist1, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(gemm.dist2, bf.dist2, rtol=1e-5, atol=1e-6)
    one = two_nearest(d1[:3], d2[:1], RatioTestConfig(matcher="gemm"))   # a single train row
    assert np.all(one.index1 == 0) and np.all(np.isinf(one.dist2))
