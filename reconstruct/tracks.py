"""Feature tracks over verified matches.

Every (image, feature) pair is a node; every verified match joins two nodes. The connected
components (union-find, here `scipy.sparse.csgraph.connected_components`) are the tracks. A
component holding two different features of one image is inconsistent (some match in it is wrong,
and we cannot tell which) and is dropped.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from reconstruct.errors import InputError
from reconstruct.types import Track, TwoViewResult, tracks_from_rows

logger = logging.getLogger(__name__)

PairInliers = tuple[int, int, np.ndarray]
"""(i1, i2, inliers (L, 2) int64 feature indices (in i1, in i2))."""


@dataclass(frozen=True, slots=True)
class TrackReport:
    """Counts from `build_tracks`.

    num_pairs: pairs used (invalid TwoViewResults are skipped). num_matches: matches joined.
    num_tracks: tracks returned. num_inconsistent: components dropped for holding two features
    of one image. num_too_short: consistent components shorter than `min_length`.
    """

    num_pairs: int
    num_matches: int
    num_tracks: int
    num_inconsistent: int
    num_too_short: int


def _as_pairs(verified: Sequence[TwoViewResult | PairInliers]) -> list[PairInliers]:
    pairs: list[PairInliers] = []
    for k, item in enumerate(verified):
        if isinstance(item, TwoViewResult):
            if not item.valid():
                continue
            i1, i2, inl = item.i1, item.i2, item.inliers
        else:
            try:
                i1, i2, inl = item
            except (TypeError, ValueError):
                raise InputError(f"verified[{k}]: expected TwoViewResult or (i1, i2, inliers), got {type(item).__name__}") from None
            inl = np.asarray(inl)
        if inl.ndim != 2 or inl.shape[1] != 2:
            raise InputError(f"verified[{k}] ({i1}, {i2}): inliers must have shape (L, 2), got {inl.shape}")
        if int(i1) == int(i2):
            raise InputError(f"verified[{k}]: pair joins image {i1} with itself")
        if inl.size and inl.min() < 0:
            raise InputError(f"verified[{k}] ({i1}, {i2}): negative feature index {int(inl.min())}")
        pairs.append((int(i1), int(i2), inl.astype(np.int64, copy=False)))
    return pairs


def build_tracks_with_report(
    verified: Sequence[TwoViewResult | PairInliers], min_length: int = 2
) -> tuple[list[Track], TrackReport]:
    """Tracks from verified matches, plus counts (see `build_tracks`)."""
    if min_length < 2:
        raise InputError(f"min_length must be >= 2, got {min_length}")
    pairs = _as_pairs(verified)
    if not pairs:
        return [], TrackReport(0, 0, 0, 0, 0)
    num_images = max(max(i1, i2) for i1, i2, _ in pairs) + 1
    num_features = np.zeros(num_images, dtype=np.int64)
    for i1, i2, inl in pairs:
        if inl.size:
            num_features[i1] = max(num_features[i1], int(inl[:, 0].max()) + 1)
            num_features[i2] = max(num_features[i2], int(inl[:, 1].max()) + 1)
    offset = np.concatenate([[0], np.cumsum(num_features)])
    a = np.concatenate([offset[i1] + inl[:, 0] for i1, _, inl in pairs])
    b = np.concatenate([offset[i2] + inl[:, 1] for _, i2, inl in pairs])
    num_nodes = int(offset[-1])
    graph = coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(num_nodes, num_nodes))
    _, labels = connected_components(graph, directed=False)

    used = np.zeros(num_nodes, dtype=bool)
    used[a] = True
    used[b] = True
    nodes = np.flatnonzero(used)
    node_image = np.searchsorted(offset, nodes, side="right") - 1
    node_feature = nodes - offset[node_image]
    node_label = labels[nodes]
    order = np.lexsort((node_image, node_label))
    nodes_label = node_label[order]
    starts = np.flatnonzero(np.r_[True, nodes_label[1:] != nodes_label[:-1]])
    ends = np.r_[starts[1:], nodes_label.size]

    inconsistent = too_short = 0
    # the tracks are row slices of one (nodes, 2) int64 array (see `tracks_from_rows`)
    rows = np.column_stack([node_image[order], node_feature[order]])
    images_sorted = rows[:, 0]
    kept_starts: list[int] = []
    kept_ends: list[int] = []
    for s, e in zip(starts.tolist(), ends.tolist()):
        imgs = images_sorted[s:e]
        if np.any(imgs[1:] == imgs[:-1]):
            inconsistent += 1
            continue
        if e - s < min_length:
            too_short += 1
            continue
        kept_starts.append(s)
        kept_ends.append(e)
    tracks = list(tracks_from_rows(rows, kept_starts, kept_ends))
    report = TrackReport(len(pairs), int(a.size), len(tracks), inconsistent, too_short)
    logger.info("tracks: %d from %d matches over %d pairs (%d inconsistent dropped)",
                len(tracks), a.size, len(pairs), inconsistent)
    return tracks, report


def build_tracks(verified: Sequence[TwoViewResult | PairInliers], min_length: int = 2) -> list[Track]:
    """Tracks from verified matches.

    verified: TwoViewResults (invalid ones are skipped) or (i1, i2, inliers (L, 2)) tuples.
    Returns tracks with observations sorted by image index, at most one feature per image,
    at least `min_length` observations each; components with two features of one image are
    dropped. Track order is deterministic (by connected-component label).
    """
    return build_tracks_with_report(verified, min_length)[0]


def track_lookup(tracks: Sequence[Track], num_features: Sequence[int]) -> list[np.ndarray]:
    """Per image, an (N_i,) int64 array mapping feature index -> track index (-1: none)."""
    lookup = [np.full(int(n), -1, dtype=np.int64) for n in num_features]
    for t, track in enumerate(tracks):
        for img, feat in track.observations:
            if img >= len(lookup) or feat >= lookup[img].size:
                raise InputError(f"track {t}: observation (image {img}, feature {feat}) is out of range")
            lookup[img][feat] = t
    return lookup


def restrict_inliers(results: Sequence[TwoViewResult], allowed: Sequence[np.ndarray]) -> list[TwoViewResult]:
    """Each result with only the inliers that also appear in `allowed[k]` ((A_k, 2) int64 feature
    index pairs (in i1, in i2)), e.g. the pair's hypothesis (ratio-test) matches.

    Used to build tracks from ratio-test matches only: two-set RANSAC also accepts validation
    matches (failed ratio test) within its threshold of the epipolar line, and those double the
    rate of track observations far from the ground-truth projection (bench/RESULTS.md)."""
    if len(results) != len(allowed):
        raise InputError(f"restrict_inliers: {len(results)} results but {len(allowed)} allowed sets")
    out = []
    for k, (res, ok) in enumerate(zip(results, allowed)):
        ok = np.asarray(ok, dtype=np.int64).reshape(-1, 2)
        inl = res.inliers
        if inl.size == 0 or ok.size == 0:
            out.append(replace(res, inliers=inl[:0]))
            continue
        width = int(max(inl[:, 1].max(), ok[:, 1].max())) + 1
        keep = np.isin(inl[:, 0] * width + inl[:, 1], ok[:, 0] * width + ok[:, 1])
        out.append(replace(res, inliers=inl[keep]))
    return out
