"""Exports read back: PLY by plyfile, the COLMAP text model by pycolmap, cameras.json, the plot."""

import json
from dataclasses import replace

import numpy as np
import pytest
from plyfile import PlyData

from reconstruct.export import (SparseModel, _points3d, colmap_camera_params, export_model, write_colmap_text,
                               write_ply)
from rig.core.geometry import invert_transform, project_pinhole as project_points
from rig.core.camera import Intrinsics
from reconstruct.types import Landmarks, Track, stack_observations
from tests.reconstruct.sfm_scene import make_scene


def scene_model(seed=3, dist=None):
    sc = make_scene(seed, num_cameras=6, num_points=60, dist=dist)
    n = len(sc.world_T_cams)
    # tracks: the true point of every feature
    obs = {}
    for i, fp in enumerate(sc.feature_point):
        for f, p in enumerate(fp):
            obs.setdefault(int(p), []).append((i, f))
    pids = sorted(p for p, o in obs.items() if len(o) >= 2)
    tracks = tuple(Track(np.array(obs[p], np.int64)) for p in pids)
    lm = Landmarks(sc.points_world[pids].copy(), sc.colors_rgb[pids].copy(), tracks)
    poses = list(sc.world_T_cams)
    poses[5] = None  # one unregistered image
    intr = [sc.intrinsics] * n
    errors = np.linspace(0.1, 0.9, len(pids))
    return SparseModel(tuple(f"im{i}.png" for i in range(n)), tuple(intr), tuple(poses),
                       tuple(f.points_px for f in sc.features), lm, errors, tuple(sc.world_T_cams),
                       sc.points_world), sc


def test_ply_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3))
    cols = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    write_ply(tmp_path / "p.ply", pts, cols)
    ply = PlyData.read(str(tmp_path / "p.ply"))
    assert not ply.text and ply.byte_order == "<"
    v = ply["vertex"]
    np.testing.assert_allclose(np.column_stack([v["x"], v["y"], v["z"]]), pts, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(np.column_stack([v["red"], v["green"], v["blue"]]), cols)


def test_camera_models():
    K = np.array([[500.0, 0, 319.5], [0, 501.0, 239.5], [0, 0, 1]])
    assert colmap_camera_params(Intrinsics(K, np.zeros(5), 640, 480)) == ("PINHOLE", [500.0, 501.0, 320.0, 240.0])
    name, params = colmap_camera_params(Intrinsics(K, np.array([0.1, -0.02, 0.001, 0, 0]), 640, 480))
    assert name == "OPENCV" and params[4:] == [0.1, -0.02, 0.001, 0.0]
    assert colmap_camera_params(Intrinsics(K, np.array([0.1, 0, 0, 0, 0.01]), 640, 480))[0] == "FULL_OPENCV"


def test_colmap_model_read_by_pycolmap(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    model, sc = scene_model()
    files = export_model(model, tmp_path / "out", priors=tuple(sc.world_T_cams))
    rec = pycolmap.Reconstruction(files["colmap"])
    assert rec.num_reg_images() == 5 and rec.num_cameras() == 1
    assert rec.num_points3D() == model.landmarks.points_world.shape[0]
    cam = rec.cameras[1]
    assert cam.model.name == "PINHOLE"
    np.testing.assert_allclose(cam.params, [500, 500, 320, 240])
    for image_id, image in rec.images.items():
        i = image_id - 1
        assert image.name == f"im{i}.png"
        cam_T_world = invert_transform(sc.world_T_cams[i])
        np.testing.assert_allclose(image.cam_from_world().matrix(), cam_T_world[:3], atol=1e-12)
        assert len(image.points2D) == len(sc.features[i])
    # every observation reprojects (COLMAP's convention) to its 2D point: same numbers both ways
    for pid, p in rec.points3D.items():
        np.testing.assert_allclose(p.xyz, model.landmarks.points_world[pid - 1], atol=1e-12)
        assert p.error == pytest.approx(model.point_errors_px[pid - 1])
        np.testing.assert_array_equal(p.color, model.landmarks.colors_rgb[pid - 1])
        for el in p.track.elements:
            image = rec.images[el.image_id]
            uv = cam.img_from_cam(image.cam_from_world() * p.xyz)
            ours, _ = project_points(sc.intrinsics.K, invert_transform(sc.world_T_cams[el.image_id - 1]), p.xyz[None])
            np.testing.assert_allclose(uv, ours[0] + 0.5, atol=1e-9)
            assert np.linalg.norm(image.points2D[el.point2D_idx].xy - uv) < 3.0  # noise 0.5 px
    # tracks in unregistered image 5 are not exported
    assert all(el.image_id != 6 for p in rec.points3D.values() for el in p.track.elements)
    cams = json.loads((tmp_path / "out" / "cameras.json").read_text())["cameras"]
    assert [c["registered"] for c in cams] == [True] * 5 + [False]
    np.testing.assert_allclose(cams[2]["world_T_cam"], sc.world_T_cams[2])
    np.testing.assert_allclose(cams[5]["prior_world_T_cam"], sc.world_T_cams[5])
    png = (tmp_path / "out" / "cameras.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


def test_colmap_distortion_read_back(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    model, _ = scene_model(dist=np.array([0.05, -0.01, 0.0, 0.0, 0.0]))
    files = export_model(model, tmp_path / "o", plot=False)
    rec = pycolmap.Reconstruction(files["colmap"])
    cam = rec.cameras[1]
    assert cam.model.name == "OPENCV"
    np.testing.assert_allclose(cam.params, [500, 500, 320, 240, 0.05, -0.01, 0, 0])
    assert "plot" not in files


def test_colmap_text_fields_exact(tmp_path):
    """Every number of images.txt and points3D.txt is the shortest repr of the model's float64
    value (2D points shifted by +0.5), with the ids of the model; an image without features
    writes an empty POINTS2D line."""
    model, _ = scene_model()
    feats = list(model.features_px)
    feats[1] = feats[1] * np.float64(1.0 / 3.0)  # values with 17 significant digits
    feats[3] = np.zeros((0, 2))
    tracks = tuple(Track(t.observations[t.observations[:, 0] != 3]) for t in model.landmarks.tracks)
    model = replace(model, features_px=tuple(feats), landmarks=replace(model.landmarks, tracks=tracks))
    out = write_colmap_text(model, tmp_path / "sparse")
    lines = [ln for ln in (out / "images.txt").read_text().split("\n")[4:]]
    assert lines[-1] == "" and len(lines) == 2 * 5 + 1
    point_of = {(int(i), int(f)): p + 1 for p, t in enumerate(tracks) for i, f in t.observations}
    for k, i in enumerate(model.registered):
        head, points = lines[2 * k].split(" "), lines[2 * k + 1]
        assert head[0] == str(i + 1) and head[-1] == f"im{i}.png"
        expected = [v for f, (x, y) in enumerate(feats[i] + 0.5)
                    for v in (repr(float(x)), repr(float(y)), str(point_of.get((i, f), -1)))]
        assert points.split(" ") == expected if expected else points == ""
    rows = (out / "points3D.txt").read_text().split("\n")[3:-1]
    assert len(rows) == len(tracks)
    for p, row in enumerate(rows):
        X, c, err = model.landmarks.points_world[p], model.landmarks.colors_rgb[p], model.point_errors_px[p]
        track = [str(v) for i, f in tracks[p].observations if i != 5 for v in (i + 1, f)]
        assert row.split(" ") == [str(p + 1), *map(repr, X.tolist()), *map(str, c.tolist()), repr(float(err)), *track]
    obs, owner = stack_observations(tracks)  # the same lines when they are made a few points at a time
    keep = obs[:, 0] != 5
    chunks = list(_points3d(model.landmarks.points_world, model.landmarks.colors_rgb, model.point_errors_px, obs[keep],
                            owner[keep], lines_per_chunk=7))
    assert len(chunks) == -(-len(tracks) // 7) and "".join(chunks).split("\n")[:-1] == rows


def test_a_file_name_with_a_space_leaves_out_the_colmap_text_and_says_why(tmp_path, caplog):
    """COLMAP's images.txt ends NAME at the first space: 'photo one.JPG' was read back (by
    pycolmap) as 'photo', no longer the file."""
    from dataclasses import replace

    model, _ = scene_model()
    model = replace(model, image_names=("photo one.png",) + model.image_names[1:])
    files = export_model(model, tmp_path / "o", plot=False)
    assert "colmap" not in files and not (tmp_path / "o" / "sparse").exists()
    assert "COLMAP's images.txt cannot hold file names with spaces (photo one.png)" in caplog.text
    assert set(files) == {"ply", "cameras_json"}
