"""Union-find tracks over verified matches."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.errors import InputError
from reconstruct.tracks import build_tracks, build_tracks_with_report, restrict_inliers, track_lookup
from reconstruct.types import Track, TwoViewReport, TwoViewResult, stack_observations


def _pair(i1, i2, rows):
    return (i1, i2, np.array(rows, dtype=np.int64).reshape(-1, 2))


def _as_sets(tracks):
    return sorted(tuple(map(tuple, t.observations.tolist())) for t in tracks)


def test_chains_merge_and_inconsistent_tracks_drop():
    pairs = [
        _pair(0, 1, [(0, 5), (1, 6), (2, 7)]),
        _pair(1, 2, [(5, 9), (6, 3)]),
        _pair(2, 3, [(9, 0)]),
        # feature 2 of image 0 -> 7 of image 1 -> 4 of image 2 -> 8 of image 0: inconsistent
        _pair(1, 2, [(7, 4)]),
        _pair(0, 2, [(8, 4)]),
    ]
    tracks, report = build_tracks_with_report(pairs)
    assert _as_sets(tracks) == [((0, 0), (1, 5), (2, 9), (3, 0)), ((0, 1), (1, 6), (2, 3))]
    assert report.num_inconsistent == 1 and report.num_tracks == 2 and report.num_matches == 8
    for t in tracks:
        assert np.all(np.diff(t.observations[:, 0]) > 0)  # sorted by image, one per image


def test_min_length_and_invalid_results_skipped():
    good = TwoViewResult(0, 1, np.eye(3), np.array([1.0, 0, 0]), np.array([[0, 0], [1, 1]], np.int64),
                         TwoViewReport(2, 0, 2, 0, 1))
    failed = TwoViewResult(1, 2, None, None, np.array([[0, 0]], np.int64), TwoViewReport(1, 0, 0, 0, 1, "too few"))
    chain = _pair(1, 2, [(1, 4)])
    tracks, report = build_tracks_with_report([good, failed, chain], min_length=3)
    assert _as_sets(tracks) == [((0, 1), (1, 1), (2, 4))]
    assert report.num_pairs == 2 and report.num_too_short == 1
    assert len(build_tracks([good, failed, chain])) == 2


def test_random_graph_matches_truth():
    """Matches drawn from ground-truth point identities give exactly the true tracks."""
    rng = np.random.default_rng(3)
    num_images, num_points = 6, 50
    perm = [rng.permutation(num_points) for _ in range(num_images)]  # feature index of point p
    pairs = [_pair(a, a + 1, np.column_stack([perm[a], perm[a + 1]])) for a in range(num_images - 1)]
    tracks = build_tracks(pairs)
    assert len(tracks) == num_points
    lookup = track_lookup(tracks, [num_points] * num_images)
    for p in range(num_points):
        t = lookup[0][perm[0][p]]
        assert all(lookup[i][perm[i][p]] == t for i in range(num_images))


def test_bad_input_named():
    with pytest.raises(InputError, match=r"verified\[0\].*shape"):
        build_tracks([(0, 1, np.zeros((3, 3), np.int64))])
    with pytest.raises(InputError, match="itself"):
        build_tracks([_pair(2, 2, [(0, 1)])])
    assert build_tracks([]) == []


def _result(i1, i2, rows):
    inl = np.array(rows, dtype=np.int64).reshape(-1, 2)
    return TwoViewResult(i1, i2, np.eye(3), np.array([1.0, 0, 0]), inl, TwoViewReport(len(rows), 0, len(rows), 0, 1))


def test_restrict_inliers_keeps_only_allowed_matches():
    results = [_result(0, 1, [(0, 5), (1, 6), (2, 7), (3, 70)]), _result(1, 2, [(4, 4)]), _result(0, 2, [(1, 1)])]
    allowed = [np.array([[1, 6], [3, 70], [2, 8], [9, 9]]), np.zeros((0, 2), np.int64), np.array([[1, 1]])]
    out = restrict_inliers(results, allowed)
    assert out[0].inliers.tolist() == [[1, 6], [3, 70]]
    assert out[1].inliers.shape == (0, 2) and out[1].inliers.dtype == np.int64
    assert out[2].inliers.tolist() == [[1, 1]]
    assert out[0].i2_R_i1 is results[0].i2_R_i1 and out[0].report is results[0].report
    # (2, 7) vs allowed (2, 8): same first index, different second - not confused by the encoding
    assert [2, 7] not in out[0].inliers.tolist()
    with pytest.raises(InputError, match="2 allowed sets"):
        restrict_inliers(results, allowed[:2])


def test_stack_observations_keeps_order_and_owner():
    tracks = [Track(np.array([[0, 3], [2, 1]], np.int64)), Track(np.zeros((0, 2), np.int64)),
              Track(np.array([[1, 7]], np.int64))]
    obs, owner = stack_observations(tracks)
    np.testing.assert_array_equal(obs, [[0, 3], [2, 1], [1, 7]])
    np.testing.assert_array_equal(owner, [0, 0, 2])
    assert obs.dtype == owner.dtype == np.int64
    empty_obs, empty_owner = stack_observations([])
    assert empty_obs.shape == (0, 2) and empty_owner.shape == (0,)


@pytest.mark.parametrize("bad", [np.zeros((3, 3), np.int64), np.zeros((3, 2), np.int32), [[1, 2]]])
def test_track_rejects_wrong_observations(bad):
    with pytest.raises(ValueError, match="observations"):
        Track(bad)
