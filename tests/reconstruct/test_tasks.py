"""The pool's pair tasks over the feature store: the descriptors reach worker processes through
the store intact (the store handle pickles as its path), the results equal the in-process ones
in order, and matching, fits and verification read what the store holds."""

from __future__ import annotations

import pickle

import numpy as np

from reconstruct.feature_store import FeatureStore
from reconstruct.matching import RatioTestConfig, ratio_test_split
from reconstruct.store_tasks import PairJob, PairImages, matches_from_record, run_pair
from reconstruct.tasks import init_worker
from reconstruct.two_view import TwoSetRansacConfig
from reconstruct.types import Features
from reconstruct.workers import WorkerPool
from rig.core.camera import Intrinsics


def image_features(rng, base, n_own):
    """Noisy integer copies of the shared `base` descriptors (SIFT's are integers 0..255) plus
    `n_own` unique ones, at random pixels."""
    desc = np.vstack([base + rng.normal(0, 2.0, base.shape), rng.uniform(0, 200, (n_own, base.shape[1]))])
    desc = np.clip(np.rint(desc), 0, 255).astype(np.float32)
    n = len(desc)
    return Features(rng.uniform(0, 640, (n, 2)).astype(np.float32).astype(np.float64), desc,
                    np.zeros((n, 3), np.uint8))


def _store(tmp_path, feats, intr):
    store = FeatureStore(tmp_path / "features.db")
    for i, f in enumerate(feats):
        store.put_image(f"img{i}", f"{i}.png", f, intr[i], len(f), None)
    return store


def test_pair_tasks_in_workers_match_in_process_results(tmp_path):
    rng = np.random.default_rng(4)
    base = rng.uniform(0, 200, (150, 128))
    feats = [image_features(rng, base, n_own) for n_own in (30, 0, 55, 12)]
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    intr = [Intrinsics(K, np.array([0.05, 0, 0, 0, 0]), 640, 480)] * len(feats)
    pairs = [(0, 1), (0, 2), (1, 3), (2, 3)]
    config = RatioTestConfig()
    expected = [ratio_test_split(feats[a], feats[b], a, b, config) for a, b in pairs]
    jobs = [PairJob(k, a, b, (f"img{a}", f"img{b}"), (intr[a], intr[b]), f"m{k}", config,
                    verify=("v", K, K, TwoSetRansacConfig(seed=k), None)) for k, (a, b) in enumerate(pairs)]
    with _store(tmp_path, feats, intr) as store:
        assert len(pickle.dumps(store)) < 300  # the path crosses the process boundary, not the arrays
        for workers in (1, 2):
            with WorkerPool(workers, init_worker) as pool:
                got = [f.result() for f in [pool.run(run_pair, store, job) for job in jobs]]
            for out, e in zip(got, expected):
                m = matches_from_record(e.i1, e.i2, out.matches_record)
                np.testing.assert_array_equal(m.hypothesis, e.hypothesis)
                np.testing.assert_array_equal(m.validation, e.validation)
                assert out.num_hypothesis == len(e.hypothesis) > 100
                assert out.result.report.num_hypothesis == len(e.hypothesis)
        # stored matches are read instead of recomputed
        store.put("pairs", "m0", "pair 0", {"hypothesis": np.array([[1, 2]], np.int32),
                                            "validation": np.zeros((0, 2), np.int32)})
        out = run_pair(store, jobs[0])
        assert out.matches_record is None and out.num_hypothesis == 1


def test_pair_images_read_the_stored_arrays(tmp_path):
    rng = np.random.default_rng(5)
    feats = [image_features(rng, rng.uniform(0, 200, (20, 128)), k) for k in (0, 7)]
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    intr = [Intrinsics(K, np.zeros(5), 640, 480)] * 2
    with _store(tmp_path, feats, intr) as store:
        images = PairImages(store, PairJob(0, 0, 1, ("img0", "img1"), (intr[0], intr[1]), "m", RatioTestConfig()))
        for i, f in enumerate(feats):
            np.testing.assert_array_equal(images.features(i).descriptors, f.descriptors)
            np.testing.assert_array_equal(images.features(i).points_px, f.points_px)
            np.testing.assert_allclose(images.undistorted_px(i), f.points_px, atol=1e-9)  # no distortion
