"""The feature store: SIFT's descriptors round-trip exactly through uint8, entries come back as
written and are keyed by what produced them, a damaged entry or file is reported and recomputed,
and a re-run of the pipeline with unchanged front-end settings reuses every image and pair and
gives the same model."""

from __future__ import annotations

import logging
import sqlite3
from dataclasses import dataclass, field

import cv2
import numpy as np
import pytest

from reconstruct.config import ImagesConfig, PipelineConfig
from reconstruct.feature_store import FeatureStore, StoreConfig, descriptors_uint8, image_key, pack, settings_hash
from reconstruct.features import SiftConfig, detect_sift
from reconstruct.inputs import load_dataset
from reconstruct.pipeline import reconstruct
from reconstruct.store_tasks import result_from_record, result_record
from reconstruct.two_view import TwoSetRansacConfig
from reconstruct.types import Features, TwoViewReport, TwoViewResult, ViewInput
from rig.core.camera import Intrinsics

from tests.reconstruct.test_pipeline import SUBSET, write_fountain_stack

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((480, 640)) * 255).astype(np.uint8), (0, 0), 2.0)


def test_sift_descriptors_are_integers_so_uint8_is_exact():
    feats = detect_sift(_texture(1), SiftConfig(max_features=2000, contrast_threshold=0.02))
    assert len(feats) > 500
    stored = descriptors_uint8(feats.descriptors)
    assert stored.dtype == np.uint8
    np.testing.assert_array_equal(stored.astype(np.float32), feats.descriptors)
    root = detect_sift(_texture(1), SiftConfig(max_features=500, root_sift=True)).descriptors
    assert descriptors_uint8(root).dtype == np.float32  # RootSIFT's are not integers: kept as they are


def _features(rng, n):
    return Features(rng.uniform(0, 640, (n, 2)).astype(np.float32).astype(np.float64),
                    rng.integers(0, 200, (n, 128)).astype(np.float32), rng.integers(0, 255, (n, 3), dtype=np.uint8))


def test_entries_round_trip_and_keys_follow_their_inputs(tmp_path):
    rng = np.random.default_rng(2)
    f = _features(rng, 300)
    intr = Intrinsics(K, np.array([0.01, 0, 0, 0, 0]), 640, 480)
    with FeatureStore(tmp_path / "features.db") as store:
        store.put_image("a", "a.png", f, intr, 310, 4)
        got, desc = store.image("a"), store.descriptors("a")
        np.testing.assert_array_equal(got.features.points_px, f.points_px)
        np.testing.assert_array_equal(got.features.colors_rgb, f.colors_rgb)
        np.testing.assert_array_equal(desc, f.descriptors)
        assert got.features.descriptors.shape == (300, 0)  # the main process holds no descriptors
        np.testing.assert_array_equal(got.intrinsics.K, K)
        assert (got.num_detected, got.num_clusters) == (310, 4) and store.image("b") is None
        result = TwoViewResult(0, 1, np.eye(3), np.array([1.0, 0, 0]), np.array([[1, 2], [3, 4]], np.int64),
                               TwoViewReport(10, 20, 5, 6, 7))
        failed = TwoViewResult(0, 1, None, None, np.zeros((0, 2), np.int64), TwoViewReport(3, 4, 0, 0, 9, "too few"))
        for r in (result, failed):
            store.put("pairs", "p", "pair", result_record(r))
            back = result_from_record(0, 1, store.get("pairs", "p"))
            assert back.report == r.report and back.valid() == r.valid()
            np.testing.assert_array_equal(back.inliers, r.inliers)
    img = tmp_path / "x.png"
    cv2.imwrite(str(img), _texture(3))
    view = ViewInput("x.png", str(img), None)
    key = image_key(view, 640, SiftConfig(), None)
    assert key == image_key(view, 640, SiftConfig(), None)
    assert key != image_key(view, 320, SiftConfig(), None) != image_key(view, 640, SiftConfig(sigma=1.5), None)
    cv2.imwrite(str(img), _texture(4))
    assert image_key(view, 640, SiftConfig(), None) != key  # the file's content, not its name
    assert settings_hash(TwoSetRansacConfig(seed=1)) != settings_hash(TwoSetRansacConfig(seed=2))



@dataclass(frozen=True)
class _Inner:
    sigma: float = 1.6
    sizes: tuple = (3, 5)


@dataclass(frozen=True)
class _Settings:
    name: str = "x"
    inner: _Inner = _Inner()
    table: dict = field(default_factory=lambda: {"b": [1, 2.5], "a": None})
    mask: np.ndarray = field(default_factory=lambda: np.arange(4, dtype=np.int32))
    flag: bool = True
    scale: np.float64 = np.float64(0.1)


def test_a_closed_store_holds_every_entry_in_its_file_while_a_worker_still_reads_it(tmp_path):
    import shutil

    path, copy = tmp_path / "features.db", tmp_path / "copy" / "features.db"
    store = FeatureStore(path)
    reader = FeatureStore(path, readonly=True)  # a worker's connection, which its process never closes
    reader.get("pairs", "none")
    for k in range(50):
        store.put("pairs", f"p{k}", f"pair {k}", {"inliers": np.full((100, 2), k, np.int64)})
    store.close()
    copy.parent.mkdir()
    shutil.copyfile(path, copy)  # the file alone, as a user copies features.db
    with FeatureStore(copy, readonly=True) as alone:
        assert [int(alone.get("pairs", f"p{k}")["inliers"][0, 0]) for k in range(50)] == list(range(50))
    assert path.with_name("features.db-wal").stat().st_size == 0  # folded in, though the reader stays open
    reader.close()


def test_settings_hash_is_stable():
    """The key of fixed settings (nested dataclasses, a dict, arrays, numpy scalars, None) is the
    one earlier versions computed, so a store they wrote is still read."""
    key = settings_hash("verification", "ab" * 20, Intrinsics(K, np.zeros(5), 640, 480), _Settings(), (_Inner(2.0),),
                        np.eye(4), None, 7)
    assert key == "272d3c166d4a67d3bc43e688f6f7adcd4aea7755"  # main 1a760c9's code

def test_damaged_entry_and_damaged_file_are_reported_and_recomputed(tmp_path, caplog):
    rng = np.random.default_rng(3)
    path = tmp_path / "features.db"
    with FeatureStore(path) as store:
        store.put_image("a", "a.png", _features(rng, 50), Intrinsics(K, np.zeros(5), 640, 480), 50, None)
        store.put("pairs", "p", "pair (a, b)", {"x": np.arange(3)})
    with sqlite3.connect(path) as conn:  # flip the bytes of one descriptor blob
        blob = conn.execute("SELECT data FROM descriptors WHERE key = 'a'").fetchone()[0]
        conn.execute("UPDATE descriptors SET data = ? WHERE key = 'a'", (blob[:-40] + bytes(40),))
        conn.execute("UPDATE pairs SET data = ?, digest = ? WHERE key = 'p'", (b"junk", b"junk"))
    conn.close()
    with caplog.at_level(logging.WARNING), FeatureStore(path) as store:
        assert store.descriptors("a") is None and store.get("pairs", "p") is None
        assert store.corrupt_entries == 2
        assert "a.png is damaged (digest mismatch): recomputing it" in caplog.text
        assert store.descriptors("a") is None and store.image("a") is not None  # the damaged row is gone
    path.write_bytes(b"not a database at all" * 100)
    caplog.clear()
    with caplog.at_level(logging.WARNING), FeatureStore(path) as store:
        assert store.image("a") is None
        store.put("pairs", "q", "pair", pack({"x": np.arange(2)}))
        assert store.get("pairs", "q")["x"].tolist() == [0, 1]
    assert "is damaged" in caplog.text and (tmp_path / "features.db.corrupt").exists()


@pytest.mark.realdata
def test_rerun_reuses_the_store_and_gives_the_same_model(tmp_path, shared_data, caplog):
    write_fountain_stack(tmp_path / "stack", shared_data("strecha_fountain_p11"), SUBSET)
    ds = load_dataset(tmp_path / "stack")
    config = PipelineConfig(workers=2, images=ImagesConfig(max_image_px=None), plot=False)
    out = tmp_path / "out"
    first = reconstruct(ds, config, out)
    fe = first.report["front_end"]
    pairs = first.report["pairs"]["num_pairs"]
    assert (fe["images_extracted"], fe["images_from_store"], fe["pairs_computed"]) == (4, 0, pairs)
    assert (out / "features.db").exists()
    with caplog.at_level(logging.INFO):
        second = reconstruct(ds, config, out)
    fe = second.report["front_end"]
    assert (fe["images_extracted"], fe["images_from_store"], fe["pairs_computed"], fe["pairs_from_store"]) == \
        (0, 4, 0, pairs)
    assert "4 images from the store, 0 extracted" in caplog.text
    for a, b in zip(first.model.world_T_cams, second.model.world_T_cams):
        np.testing.assert_array_equal(a, b)
    assert first.report["pairs"] == second.report["pairs"]
    assert first.report["landmarks"] == second.report["landmarks"]
    # a changed RANSAC setting re-verifies from the stored matches; a fresh run redoes everything
    third = reconstruct(ds, PipelineConfig(workers=1, images=config.images, plot=False,
                                           ransac=TwoSetRansacConfig(seed=7)), out)
    fe = third.report["front_end"]
    assert (fe["images_extracted"], fe["pairs_computed"], fe["matches_from_store"]) == (0, pairs, pairs)
    caplog.clear()
    with caplog.at_level(logging.INFO):  # a budget below one extraction: one at a time, same results
        fresh = reconstruct(ds, PipelineConfig(workers=2, images=config.images, plot=False,
                                               store=StoreConfig(reuse=False, memory_budget_mb=1)), out)
    assert "memory budget 1 MB: 1 extraction(s) at once" in caplog.text
    fe = fresh.report["front_end"]
    assert (fe["images_extracted"], fe["images_from_store"], fe["pairs_from_store"]) == (4, 0, 0)
    assert fresh.report["landmarks"] == first.report["landmarks"]
    serial = reconstruct(ds, PipelineConfig(workers=1, images=config.images, plot=False,
                                            store=StoreConfig(reuse=False)), out)
    assert serial.report["landmarks"] == first.report["landmarks"]  # workers 1 or 2: the same results


def test_a_store_with_damaged_pages_is_set_aside(tmp_path, caplog):
    rng = np.random.default_rng(6)
    path = tmp_path / "features.db"
    with FeatureStore(path) as store:
        for i in range(20):
            store.put_image(f"k{i}", f"{i}.png", _features(rng, 200), Intrinsics(K, np.zeros(5), 640, 480), 200, None)
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 4096] = bytes(4096)  # a page of zeros in the middle of the file
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING), FeatureStore(path) as store:
        assert store.image("k3") is None  # a new store: the damaged one was not trusted
    assert "is damaged" in caplog.text and (tmp_path / "features.db.corrupt").exists()


@pytest.mark.realdata
def test_a_damaged_stored_image_is_extracted_again(tmp_path, shared_data, caplog):
    write_fountain_stack(tmp_path / "stack", shared_data("strecha_fountain_p11"), SUBSET)
    ds = load_dataset(tmp_path / "stack")
    out = tmp_path / "out"
    config = PipelineConfig(workers=1, images=ImagesConfig(max_image_px=None), plot=False)
    reference = reconstruct(ds, config, out)
    with sqlite3.connect(out / "features.db") as conn:  # one image's descriptors lose their tail
        key, blob = conn.execute("SELECT key, data FROM descriptors LIMIT 1").fetchone()
        conn.execute("UPDATE descriptors SET data = ? WHERE key = ?", (blob[:len(blob) // 2], key))
        conn.execute("DELETE FROM pairs")  # every pair must be matched again, from the stored descriptors
    conn.close()
    with caplog.at_level(logging.WARNING):
        again = reconstruct(ds, config, out)
    fe = again.report["front_end"]
    assert fe["images_extracted"] == 1 and fe["images_from_store"] == 4 and fe["store_entries_damaged"] >= 1
    assert "extracting" in caplog.text and "again" in caplog.text
    assert again.report["pairs"] == reference.report["pairs"]
    assert again.report["landmarks"] == reference.report["landmarks"]
