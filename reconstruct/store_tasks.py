"""The front end's worker tasks over the feature store (`reconstruct.feature_store`): one image's
extraction into store records, and one pair's matching, fundamental fit and verification with
the two images' descriptors read from the store, so that a task's memory is one image or one
pair, whatever the stack's size. The records of pair products (matches int32, verification
results, fits) convert both ways here. Results go back to the main process, the store's only
writer.
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass, replace

import numpy as np

from reconstruct.feature_store import FeatureStore, StoredImage, image_record, stored_image, unpack
from reconstruct.features import SiftConfig
from reconstruct.matching import RatioTestConfig
from reconstruct.tasks import ImageFeatures, extract_features, fit_pair_fundamental, match_pair, verify_pair
from reconstruct.texture_filter import TextureFilterConfig
from reconstruct.two_view import TwoSetRansacConfig
from reconstruct.types import Features, PairMatches, TwoViewReport, TwoViewResult, ViewInput
from rig.core.camera import Intrinsics
from rig.core.geometry import undistorted_pixels

Fit = tuple[np.ndarray | None, int]


def peak_rss_mb() -> float:
    """This process's peak resident set so far, MiB (Linux reports KiB; MB in the reports)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mb() -> float:
    """This process's resident set now, MB (from /proc; the peak where there is none)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return peak_rss_mb()


@dataclass(frozen=True, slots=True)
class Extracted:
    """One image's extraction: `image` with (N, 0) descriptors (what the main process keeps), the
    store's (meta, descriptor) blobs (None when the image failed), the task's own seconds and
    its process's peak RSS (MB)."""

    index: int
    image: ImageFeatures
    records: tuple[bytes, bytes] | None
    seconds: float
    peak_rss_mb: float


def extract_image(index: int, view: ViewInput, max_image_px: int | None, sift: SiftConfig,
                  texture: TextureFilterConfig | None) -> Extracted:
    """`extract_features` of one view, packed for the store; the keypoints are rounded to
    float32 here, so a first run and a run from the store compute on the same values."""
    t0 = time.perf_counter()
    out = extract_features(view, max_image_px, sift, texture)
    if out.features is None:
        return Extracted(index, out, None, time.perf_counter() - t0, peak_rss_mb())
    meta, desc = image_record(out.features, out.intrinsics, out.num_detected, out.num_clusters)
    image = replace(out, features=stored_image(unpack(meta)).features)
    return Extracted(index, image, (meta, desc), time.perf_counter() - t0, peak_rss_mb())


@dataclass(frozen=True, slots=True)
class PairJob:
    """One pair's front-end work. k: the pair's position in the selection (the seeds follow it);
    i1 < i2: indices among the loaded images; image_keys: theirs in the store; intrinsics: theirs
    as loaded (the keypoints are undistorted with these); match_key: the matches' entry (read
    when stored, else computed with `ratio_test`); fit: (entry key, threshold px, seed) of a
    fundamental fit for the self-calibration, or None; verify: (entry key, K1, K2 (3, 3), the
    seeded RANSAC settings, prior (4, 4) i2_T_i1 or None), or None."""

    k: int
    i1: int
    i2: int
    image_keys: tuple[str, str]
    intrinsics: tuple[Intrinsics, Intrinsics]
    match_key: str
    ratio_test: RatioTestConfig
    fit: tuple[str, float, int] | None = None
    verify: tuple[str, np.ndarray, np.ndarray, TwoSetRansacConfig, np.ndarray | None] | None = None


@dataclass(frozen=True, slots=True)
class PairOutcome:
    """A pair job's products: matches (a new store record, None when read from the store), the
    match counts, the fit and the verification (None when not asked), seconds, peak RSS (MB)."""

    job: PairJob
    matches_record: dict[str, np.ndarray] | None
    num_hypothesis: int
    num_validation: int
    fit: Fit | None
    result: TwoViewResult | None
    seconds: float
    peak_rss_mb: float


class MissingEntry(LookupError):
    """A pair task found image `image`'s features missing or damaged in the store (stored by an
    earlier run and damaged since, or changed underneath this run)."""

    def __init__(self, message: str, image: int):
        super().__init__(message, image)
        self.message, self.image = message, image

    def __str__(self) -> str:
        return self.message


class PairImages:
    """The two images of one pair task, read from the store once each: the interface the
    per-pair tasks of `reconstruct.tasks` take (`features(i)`, `undistorted_px(i)`)."""

    def __init__(self, store: FeatureStore, job: PairJob):
        self._store = store
        self._keys = {job.i1: job.image_keys[0], job.i2: job.image_keys[1]}
        self._intrinsics = {job.i1: job.intrinsics[0], job.i2: job.intrinsics[1]}
        self._images: dict[int, StoredImage] = {}
        self._features: dict[int, Features] = {}
        self._undistorted: dict[int, np.ndarray] = {}

    def _stored(self, i: int) -> StoredImage:
        if i not in self._images:
            stored = self._store.image(self._keys[i])
            if stored is None:
                raise MissingEntry(f"{self._store.path}: image {i}'s features are missing or damaged", i)
            self._images[i] = stored
        return self._images[i]

    def features(self, i: int) -> Features:
        """Image i's keypoints and float32 descriptors."""
        if i not in self._features:
            stored, desc = self._stored(i), self._store.descriptors(self._keys[i])
            if desc is None or len(desc) != len(stored.features):
                raise MissingEntry(f"{self._store.path}: image {i}'s descriptors are missing or damaged", i)
            self._features[i] = Features(stored.features.points_px, desc, stored.features.colors_rgb)
        return self._features[i]

    def undistorted_px(self, i: int) -> np.ndarray:
        """(F_i, 2) undistorted keypoints of image i (its descriptors are not read)."""
        if i not in self._undistorted:
            intr = self._intrinsics[i]
            self._undistorted[i] = undistorted_pixels(self._stored(i).features.points_px, intr.K, intr.dist)
        return self._undistorted[i]


def matches_record(matches: PairMatches) -> dict[str, np.ndarray]:
    return {"hypothesis": matches.hypothesis.astype(np.int32), "validation": matches.validation.astype(np.int32)}


def matches_from_record(i1: int, i2: int, record: dict[str, np.ndarray]) -> PairMatches:
    """PairMatches from a stored record (ValueError / KeyError when it does not fit)."""
    return PairMatches(i1, i2, record["hypothesis"].astype(np.int64).reshape(-1, 2),
                       record["validation"].astype(np.int64).reshape(-1, 2))


def fit_record(fit: Fit) -> dict[str, np.ndarray]:
    F, n = fit
    return {"F": np.zeros(0) if F is None else F, "inliers": np.array([n], np.int64)}


def fit_from_record(record: dict[str, np.ndarray]) -> Fit:
    """(F or None, inlier count) from a stored record (ValueError / KeyError when it does not fit)."""
    F = record["F"]
    return (None if F.size == 0 else F.reshape(3, 3).astype(np.float64)), int(record["inliers"][0])


def result_record(result: TwoViewResult) -> dict[str, np.ndarray]:
    r = result.report
    reason = np.frombuffer(("" if r.reason is None else r.reason).encode(), np.uint8)  # the store holds numbers only
    out = {"inliers": result.inliers.astype(np.int32), "reason": reason,
           "counts": np.array([r.num_hypothesis, r.num_validation, r.num_inliers_hypothesis,
                               r.num_inliers_validation, r.iterations, r.reason is None], np.int64)}
    if result.i2_R_i1 is not None:
        out |= {"R": result.i2_R_i1, "t": result.i2_t_i1}
    return out


def result_from_record(i1: int, i2: int, record: dict[str, np.ndarray]) -> TwoViewResult:
    """TwoViewResult from a stored record (ValueError / KeyError when it does not fit)."""
    c = [int(v) for v in record["counts"]]
    report = TwoViewReport(c[0], c[1], c[2], c[3], c[4], None if c[5] else record["reason"].astype(np.uint8).tobytes().decode(errors="replace"))
    R, t = record.get("R"), record.get("t")
    return TwoViewResult(i1, i2, None if R is None else R.astype(np.float64).reshape(3, 3),
                         None if t is None else t.astype(np.float64).reshape(3),
                         record["inliers"].astype(np.int64).reshape(-1, 2), report)


def stored_matches(store: FeatureStore, job: PairJob) -> PairMatches | None:
    """The pair's matches from the store, or None (missing or damaged)."""
    record = store.get("pairs", job.match_key)
    try:
        return None if record is None else matches_from_record(job.i1, job.i2, record)
    except (KeyError, ValueError):
        return store.damaged("pairs", job.match_key, f"pair ({job.i1}, {job.i2})'s matches", "bad arrays")


def run_pair(store: FeatureStore, job: PairJob) -> PairOutcome:
    """Match (or read the stored matches of) one pair, then fit F and / or verify it as asked."""
    t0 = time.perf_counter()
    images = PairImages(store, job)
    matches, record = stored_matches(store, job), None
    if matches is None:
        matches = match_pair(images, job.i1, job.i2, job.ratio_test)
        record = matches_record(matches)
    fit = None if job.fit is None else fit_pair_fundamental(images, matches, job.fit[1], job.fit[2])
    result = None
    if job.verify is not None:
        _, K1, K2, ransac, prior = job.verify
        result = verify_pair(images, matches, K1, K2, ransac, prior)
    return PairOutcome(job, record, len(matches.hypothesis), len(matches.validation), fit, result,
                       time.perf_counter() - t0, peak_rss_mb())
