"""The model over all dataset views assembled from a back end's result over the loaded ones."""

from dataclasses import replace

import numpy as np

from reconstruct.backend import assemble_model, failed_back_end
from reconstruct.types import Features, Landmarks, Track
from rig.core.camera import Intrinsics

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
INTR = Intrinsics(K, np.zeros(5), 640, 480)


def _features(n: int) -> Features:
    pts = np.column_stack([np.arange(n, dtype=np.float64) * 10 + 100, np.full(n, 200.0)])
    return Features(pts, np.zeros((n, 0), np.float32), np.zeros((n, 3), np.uint8))


def _back_end(num_loaded: int, tracks: list[list[tuple[int, int]]]):
    points = np.column_stack([np.zeros(len(tracks)), np.zeros(len(tracks)), np.full(len(tracks), 2.0)])
    lm = Landmarks(points, np.zeros((len(tracks), 3), np.uint8), tuple(Track(np.array(t, np.int64)) for t in tracks))
    poses = tuple(np.eye(4) for _ in range(num_loaded))
    return replace(failed_back_end(num_loaded, [INTR] * num_loaded, "x"), world_T_cams=poses,
                   initial_world_T_cams=poses, landmarks=lm, unregistered={})


def test_tracks_are_mapped_to_dataset_indices_when_an_image_failed():
    tracks = [[(0, 1), (1, 0)], [(1, 2)], [(0, 0), (1, 1)]]
    back = _back_end(2, tracks)
    model = assemble_model(["a", "b", "c"], [INTR, None, INTR], (0, 2), [_features(3), _features(3)], back)
    assert [t.observations.tolist() for t in model.landmarks.tracks] == [[[0, 1], [2, 0]], [[2, 2]], [[0, 0], [2, 1]]]
    assert model.registered == [0, 2] and model.features_px[1].shape == (0, 2)
    # every point is on the optical axis, so it projects to the principal point; feature f is at (100 + 10 f, 200)
    err = [np.hypot(319.5 - (100 + 10 * f), 39.5) for f in range(3)]
    np.testing.assert_allclose(model.point_errors_px, [(err[1] + err[0]) / 2, err[2], (err[0] + err[1]) / 2])
    assert [t.observations.tolist() for t in back.landmarks.tracks] == [[list(o) for o in t] for t in tracks]


def test_tracks_are_kept_as_they_are_when_every_image_loaded():
    back = _back_end(2, [[(0, 1), (1, 0)], [(1, 2)]])
    model = assemble_model(["a", "b"], [INTR, INTR], (0, 1), [_features(3), _features(3)], back)
    assert all(a.observations is b.observations for a, b in zip(model.landmarks.tracks, back.landmarks.tracks))
    assert [t.observations.tolist() for t in model.landmarks.tracks] == [[[0, 1], [1, 0]], [[1, 2]]]
    empty = assemble_model(["a", "b", "c"], [INTR] * 3, (0, 2), [_features(3), _features(3)], _back_end(2, []))
    assert empty.landmarks.tracks == () and empty.point_errors_px.shape == (0,)
