"""Degenerate inputs (blank and mask-like images, a handful of points, collinear, duplicated and
NaN points) through every per-image and per-pair estimator and through the whole pipeline: each
gives its typed product with a reason, never an exception (hypothesis draws the inputs)."""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from reconstruct.config import PipelineConfig
from reconstruct.features import SiftConfig
from reconstruct.focal import pair_fundamental
from reconstruct.incremental import _essential_pose, _register, IncrementalConfig
from reconstruct.inputs import load_dataset
from reconstruct.view_intrinsics import guess_intrinsics
from reconstruct.pipeline import ReconstructionResult, reconstruct
from reconstruct.tasks import ImageFeatures, extract_features, fit_pair_fundamental, match_pair, verify_pair
from rig.core.geometry import undistorted_pixels
from reconstruct.texture_filter import TextureFilterConfig
from reconstruct.two_view import TwoSetRansacConfig
from reconstruct.types import Features, PairMatches, TwoViewResult, ViewInput

KINDS = ("blank", "mask", "tiny", "stripes", "noise")


def degenerate_image(kind: str, seed: int) -> np.ndarray:
    """A (H, W, 3) uint8 image of `kind`: constant, a binary silhouette (a ROMI mask channel),
    4x4 px, one-directional stripes (an aperture problem), or sparse noise."""
    rng = np.random.default_rng(seed)
    if kind == "blank":
        return np.full((120, 160, 3), int(rng.integers(0, 256)), np.uint8)
    if kind == "mask":
        img = np.zeros((120, 160, 3), np.uint8)
        cv2.ellipse(img, (80, 60), (int(rng.integers(5, 60)), int(rng.integers(5, 50))), 0, 0, 360, (255, 255, 255), -1)
        return img
    if kind == "tiny":
        return rng.integers(0, 256, (4, 4, 3), dtype=np.uint8)
    if kind == "stripes":
        img = np.zeros((120, 160, 3), np.uint8)
        img[:, ::int(rng.integers(2, 9))] = 255
        return img
    img = np.zeros((120, 160, 3), np.uint8)
    idx = rng.integers(0, 120 * 160, 30)
    img.reshape(-1, 3)[idx] = 255
    return img


def degenerate_points(kind: str, n: int, seed: int) -> np.ndarray:
    """(n, 2) float64 pixel points of `kind`: random, collinear, all one point, duplicated pairs or with NaN."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 640, (n, 2))
    if kind == "collinear":
        t = rng.uniform(0, 1, n)
        p = np.stack([100 + 400 * t, 50 + 300 * t], axis=1)
    elif kind == "coincident":
        p = np.tile(p[:1], (n, 1))
    elif kind == "duplicated":
        p = np.repeat(p[: (n + 1) // 2], 2, axis=0)[:n]
    elif kind == "nan" and n:
        p[rng.integers(0, n, max(1, n // 3))] = np.nan
    return p


POINT_KINDS = st.sampled_from(["random", "collinear", "coincident", "duplicated", "nan"])
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(kind=st.sampled_from(KINDS), seed=st.integers(0, 10_000), texture=st.booleans())
def test_extract_features_gives_features_or_a_reason(tmp_path, kind, seed, texture):
    path = tmp_path / f"{kind}-{seed}.png"
    cv2.imwrite(str(path), degenerate_image(kind, seed))
    out = extract_features(ViewInput(path.name, str(path), None), None, SiftConfig(),
                           TextureFilterConfig() if texture else None)
    assert isinstance(out, ImageFeatures)
    assert (out.features is None) == isinstance(out.reason, str)
    if out.features is not None:
        assert isinstance(out.features, Features)


@SETTINGS
@given(kind=POINT_KINDS, n=st.integers(0, 60), seed=st.integers(0, 10_000))
def test_pair_fundamental_gives_f_or_none(kind, n, seed):
    p1 = degenerate_points(kind, n, seed)
    p2 = degenerate_points(kind, n, seed + 1) if kind != "duplicated" else p1 + 3.0
    F, inliers = pair_fundamental(p1, p2, 1.0, seed)
    assert isinstance(inliers, int) and inliers >= 0
    assert F is None or (F.shape == (3, 3) and np.isfinite(F).all())


class _Source:
    """The pair tasks' read side over in-memory features (`reconstruct.tasks.PairSource`)."""

    def __init__(self, feats, intr):
        self._feats, self._intr = feats, intr

    def features(self, i):
        return self._feats[i]

    def undistorted_px(self, i):
        return undistorted_pixels(self._feats[i].points_px, self._intr[i].K, self._intr[i].dist)


def _features(points: np.ndarray, seed: int, duplicate_descriptors: bool) -> Features:
    rng = np.random.default_rng(seed)
    n = len(points)
    desc = rng.random((n, 128)).astype(np.float32)
    if duplicate_descriptors and n:
        desc[:] = desc[0]
    return Features(points, desc, np.zeros((n, 3), np.uint8))


@SETTINGS
@given(kind=POINT_KINDS, n=st.integers(0, 60), seed=st.integers(0, 10_000), same_desc=st.booleans())
def test_match_and_verify_give_typed_pair_products(kind, n, seed, same_desc):
    p1, p2 = degenerate_points(kind, n, seed), degenerate_points(kind, n, seed + 7)
    feats = [_features(p1, seed, same_desc), _features(p2, seed + 1, same_desc)]
    intr = [guess_intrinsics(640, 480)] * 2
    source = _Source(feats, intr)
    matches = match_pair(source, 0, 1, PipelineConfig().ratio_test)
    assert isinstance(matches, PairMatches)
    m = min(len(p1), len(p2))
    forced = PairMatches(0, 1, np.stack([np.arange(m), np.arange(m)], axis=1).astype(np.int64),
                         np.zeros((0, 2), np.int64))
    for pm in (matches, forced):
        result = verify_pair(source, pm, intr[0].K, intr[1].K, TwoSetRansacConfig(seed=seed), None)
        assert isinstance(result, TwoViewResult)
        assert result.valid() or isinstance(result.report.reason, str)
        F, inl = fit_pair_fundamental(source, pm, 1.0, seed)
        assert F is None or F.shape == (3, 3)


@SETTINGS
@given(kind=POINT_KINDS, n=st.integers(0, 40), seed=st.integers(0, 10_000))
def test_incremental_estimators_give_a_pose_or_a_reason(kind, n, seed):
    x = degenerate_points(kind, n, seed) / 640.0
    pose = _essential_pose(x, degenerate_points(kind, n, seed + 3) / 640.0)
    assert pose is None or (pose.shape == (4, 4) and np.isfinite(pose).all())
    rng = np.random.default_rng(seed)
    Xw = np.column_stack([x, rng.uniform(1, 2, n)]) if n else np.zeros((0, 3))
    T, n_in, reason = _register(degenerate_points(kind, n, seed + 5), Xw, guess_intrinsics(640, 480), IncrementalConfig())
    assert (T is None) == isinstance(reason, str) and isinstance(n_in, int)


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kinds=st.lists(st.sampled_from(KINDS), min_size=1, max_size=4), seed=st.integers(0, 1000), dup=st.booleans())
def test_pipeline_on_degenerate_folders_reports_instead_of_raising(tmp_path_factory, kinds, seed, dup):
    folder = tmp_path_factory.mktemp("photos")
    for k, kind in enumerate(kinds):
        img = degenerate_image("mask" if kind == "tiny" else kind, seed + k)  # one image size per folder
        cv2.imwrite(str(folder / f"{k:02d}.png"), img)
        if dup:  # the same picture twice: zero baseline
            cv2.imwrite(str(folder / f"{k:02d}b.png"), img)
    result = reconstruct(load_dataset(folder), PipelineConfig(workers=1))
    assert isinstance(result, ReconstructionResult)
    assert result.report["registration"]["num_registered"] <= len(result.model.image_names)
    for item in result.report["registration"]["unregistered"]:
        assert isinstance(item["reason"], str) and item["reason"]


def test_rig_reconstruct_on_rgb_and_mask_channels_ends_without_a_traceback(tmp_path):
    """The issue's ROMI virtual-scanner case through the console script: almost textureless
    channels side by side; the run ends with a status and the reasons, never a traceback."""
    from click.testing import CliRunner

    from rig.cli import main

    folder = tmp_path / "scan"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"{k:05d}_mask.png"), degenerate_image("mask", k))
        cv2.imwrite(str(folder / f"{k:05d}_background.png"), degenerate_image("blank", k))
    r = CliRunner().invoke(main, ["reconstruct", str(folder), "--out", str(tmp_path / "out"), "--workers", "1"])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert "rig: error: no image registered of 6" in r.output
    assert "image 00000_mask.png not registered:" in r.output
