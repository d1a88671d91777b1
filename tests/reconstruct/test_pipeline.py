"""End to end on real Strecha fountain-P11 images (downscaled): an image folder without priors
(with a corrupt image) and a rig stack with pose priors; report.json and the written outputs."""

import json

import cv2
import numpy as np
import pytest

from capture.stack import StackWriter
from reconstruct.errors import InputError
from rig.core.geometry import umeyama_similarity
from reconstruct.inputs import load_dataset, read_strecha_camera
from reconstruct.focal import focal_from_fundamentals
from reconstruct.bundle import BundleConfig
from reconstruct.config import ImagesConfig, PipelineConfig
from reconstruct.image_size import DEFAULT_MAX_IMAGE_PX, parse_max_image_px
from reconstruct.focal import SelfCalibrationConfig
from reconstruct.pairs import PairingConfig
from reconstruct.pipeline import reconstruct, run_reconstruct
from reconstruct.prior_backend import PriorBackEndConfig, landmark_subset, round_schedule

pytestmark = pytest.mark.realdata
SUBSET = ["0003.jpg", "0004.jpg", "0005.jpg", "0006.jpg"]
MAX_PX = 640


@pytest.fixture
def fountain(shared_data):
    return shared_data("strecha_fountain_p11")


def gt_centres(fountain, names):
    return np.array([read_strecha_camera(fountain / "gt_dense_cameras" / f"{n}.camera")[1][:3, 3] for n in names])


def test_folder_no_priors_with_corrupt_image(tmp_path, fountain):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for n in SUBSET:
        (folder / n).symlink_to(fountain / "images" / n)
    (folder / "0099.jpg").write_bytes(b"\xff\xd8\xff\xe0 this is not a jpeg" * 50)
    out = tmp_path / "out"
    result = run_reconstruct(folder, out, fountain / "images" / "K.txt", max_image_px=MAX_PX, workers=2)
    rep = json.loads((out / "report.json").read_text())
    assert rep["images"]["num_loaded"] == 4 and rep["images"]["num_failed"] == 1
    assert "0099.jpg: cannot decode" in rep["images"]["failed"][0]["reason"]
    assert rep["registration"]["num_registered"] == 4
    assert rep["registration"]["unregistered"][0]["name"] == "0099.jpg"
    assert rep["pairs"]["num_pairs"] == 6 and rep["pairs"]["selection"] == "exhaustive"
    assert rep["pairs"]["num_verified"] >= 5
    assert rep["landmarks"]["num_points"] > 300 and rep["landmarks"]["mean_reprojection_error_px"] < 1.0
    assert rep["reconstruction"]["mode"] == "incremental"
    assert set(rep["laps_s"]) >= {"features", "matching", "tracks", "incremental", "export"}  # verification: in matching
    per = rep["images"]["per_image"][0]
    # photos without priors skip the DBSCAN filter (ImagesConfig.texture_filter_without_priors)
    assert rep["input"]["texture_filter"] is False
    assert per["features_detected"] == per["features_kept"] > 0 and not per["dbscan_rejected"]
    assert rep["reconstruction"]["reverified_tracks"] > 300
    for f in ("points.ply", "cameras.json", "cameras.png", "sparse/images.txt", "sparse/points3D.txt"):
        assert (out / f).is_file(), f
    # poses against the ground truth, up to a similarity
    reg = result.model.registered
    est = np.array([result.model.world_T_cams[i][:3, 3] for i in reg])
    gt = gt_centres(fountain, [result.model.image_names[i] for i in reg])
    s, R, t = umeyama_similarity(est, gt)
    err = np.linalg.norm(s * est @ R.T + t - gt, axis=1)
    assert np.median(err) < 0.05  # metres, over a ~4 m baseline span


def write_fountain_stack(path, fountain, names, camera=True):
    header = {"stack_id": "fountain", "plant_id": "none",
              "plan": {"name": "t", "params": {}, "shots": [{"index": i} for i in range(len(names))]},
              "pose_prior_sigmas": {"position_m": 0.01, "rotation_deg": 0.5}}
    intr0, _ = read_strecha_camera(fountain / "gt_dense_cameras" / f"{names[0]}.camera")
    scale = MAX_PX / max(intr0.width_px, intr0.height_px)
    small = intr0.scaled(scale)
    if camera:
        header["camera"] = {"K": small.K.tolist(), "dist": [0.0] * 5, "width_px": small.width_px,
                            "height_px": small.height_px}
    w = StackWriter.create(path, header, image_format="jpg")
    gts = []
    for i, n in enumerate(names):
        _, T = read_strecha_camera(fountain / "gt_dense_cameras" / f"{n}.camera")
        gts.append(T)
        img = cv2.resize(cv2.imread(str(fountain / "images" / n)), (small.width_px, small.height_px),
                         interpolation=cv2.INTER_AREA)
        w.add_image(i, img, {"world_T_cam": T.tolist(), "world_T_cam_source": "ground truth"})
    w.mark_complete()
    return gts, small


def test_stack_with_priors(tmp_path, fountain):
    gts, small = write_fountain_stack(tmp_path / "stack", fountain, SUBSET)
    ds = load_dataset(tmp_path / "stack")
    result = reconstruct(ds, PipelineConfig(workers=1, images=ImagesConfig(max_image_px=None)), tmp_path / "out")
    rep = result.report
    assert rep["reconstruction"]["mode"] == "priors"
    assert rep["input"]["texture_filter"] is True
    assert rep["pairs"]["selection"].startswith("priors")
    assert rep["registration"]["num_registered"] == 4
    rounds = rep["reconstruction"]["bundle_rounds"]
    assert len(rounds) == 3 and rounds[-1]["priors"] == 4 and rounds[-1]["rmse_after_px"] < 1.0
    assert [r["round"] for r in rounds] == ["coarse", "gated", "polish"]
    for r in rounds:  # each round's iterations and their time
        assert r["iterations"] >= 1 and r["seconds_per_iteration"] == pytest.approx(r["optimize_s"] / r["iterations"])
        assert set(r["lap_times_s"]) == {"build", "optimize", "filter"}
    assert result.mount_offset is None and "hand_eye_tag_T_cam" not in rep["reconstruction"]
    # the full round's filter at 3 robust sigmas, the polish on exactly what it kept
    full, polish = rounds[1], rounds[2]
    assert 0 < full["inlier_gate_px"] < 3.0
    assert full["inlier_gate_px"] == pytest.approx(3 * full["robust_sigma_px"])
    assert polish["inlier_gate_px"] == 3.0
    assert polish["observations"] == full["observations"] - full["observations_removed"] > 0
    assert rep["landmarks"]["num_points"] > 300
    for i, T in enumerate(gts):  # exact priors stay put
        np.testing.assert_allclose(result.model.world_T_cams[i][:3, 3], T[:3, 3], atol=0.03)
    cams = json.loads((tmp_path / "out" / "cameras.json").read_text())["cameras"]
    np.testing.assert_allclose(cams[0]["prior_world_T_cam"], gts[0])


def test_stack_without_camera_self_calibrates(tmp_path, fountain):
    gts, small = write_fountain_stack(tmp_path / "stack", fountain, SUBSET, camera=False)
    ds = load_dataset(tmp_path / "stack")
    assert ds.intrinsics_estimated
    result = reconstruct(ds, PipelineConfig(workers=1, images=ImagesConfig(max_image_px=None), plot=False))
    sc = result.report["self_calibration"]
    # four views with small rotations constrain the singular-value cost weakly: a start value
    assert sc["used"] and sc["focal_px"] == pytest.approx(small.K[0, 0], rel=0.25)
    # one pair among the first two images is too few for an early estimate: every pair's F, then
    # every pair's verification
    pairs, computed = result.report["pairs"]["num_pairs"], result.report["front_end"]["pairs_computed"]
    assert sc["first_images"] is None and sc["pairs"] == pairs and computed == 2 * pairs
    assert abs(sc["focal_px"] - small.K[0, 0]) < abs(sc["focal_guess_px"] - small.K[0, 0])
    f_final = result.report["reconstruction"]["bundle_rounds"][-1]["focal_px"]
    assert f_final == pytest.approx(small.K[0, 0], rel=0.02)
    assert result.num_registered == 4 and result.files == {}


def test_early_self_calibration_verifies_pairs_as_they_come_and_a_rerun_computes_nothing(tmp_path, fountain):
    write_fountain_stack(tmp_path / "stack", fountain, [f"{i:04d}.jpg" for i in range(2, 10)], camera=False)
    ds = load_dataset(tmp_path / "stack")
    config = PipelineConfig(workers=1, images=ImagesConfig(max_image_px=None), plot=False, pairing=PairingConfig(
        mode="exhaustive"), self_calibration=SelfCalibrationConfig(early_min_pairs=1))
    first = reconstruct(ds, config, tmp_path / "out")
    sc, front = first.report["self_calibration"], first.report["front_end"]
    pairs = first.report["pairs"]["num_pairs"]
    # from the six pairs of the first four images; with one worker most of the others came after it
    assert sc["first_images"] == 4 and sc["pairs"] == 6
    assert pairs < front["pairs_computed"] < 2 * pairs and front["pairs_from_store"] == 0, (pairs, front)
    assert first.num_registered == 8
    again = reconstruct(ds, config, tmp_path / "out")  # the early set's pairs go first, so none is only fitted
    front = again.report["front_end"]
    assert front["images_from_store"] == 8 and front["pairs_computed"] == 0 and front["pairs_from_store"] == pairs
    assert again.report["self_calibration"] == sc
    assert again.report["landmarks"]["num_points"] == first.report["landmarks"]["num_points"]


def test_focal_cost_unit():
    # fundamental matrices of a known f = 700 camera: the cost has its minimum there
    rng = np.random.default_rng(0)
    K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
    Fs = []
    for _ in range(5):
        R = cv2.Rodrigues(rng.normal(0, 0.2, 3))[0]
        t = rng.normal(size=3)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        Fs.append(np.linalg.inv(K).T @ tx @ R @ np.linalg.inv(K))
    f, cost = focal_from_fundamentals(Fs, [1] * 5, K[:2, 2], 640, (0.3, 3.0))
    assert f == pytest.approx(700, rel=0.005) and cost < 1e-3


def test_landmark_subset_keeps_the_longest_tracks_and_every_image():
    from reconstruct.types import Landmarks, Track

    rng = np.random.default_rng(2)
    tracks = []
    for p in range(400):  # images 0-8 see long tracks; image 9 only short ones
        cams = rng.choice(9, size=int(rng.integers(2, 6)), replace=False) if p < 380 else np.array([8, 9])
        tracks.append(Track(np.column_stack([np.sort(cams), np.full(len(cams), p)]).astype(np.int64)))
    lm = Landmarks(rng.normal(size=(400, 3)), np.zeros((400, 3), np.uint8), tuple(tracks))
    sub = landmark_subset(lm, 10, 100)
    lengths = sorted((len(t.observations) for t in lm.tracks), reverse=True)
    assert 100 <= len(sub.tracks) < 140
    for point, track in zip(sub.points_world, sub.tracks):  # points stay with their tracks
        np.testing.assert_array_equal(point, lm.points_world[track.observations[0, 1]])
    assert sum(len(t.observations) for t in sub.tracks) >= sum(lengths[:100])  # the 100 longest are in
    seen = np.bincount(np.concatenate([t.observations[:, 0] for t in sub.tracks]), minlength=10)
    assert seen[9] >= 2 * 100 // 10  # the short-track image keeps its share
    assert landmark_subset(lm, 10, 0) is lm and landmark_subset(lm, 10, 1000) is lm
    capped = landmark_subset(lm, 10, 100, max_track_length=3)  # long tracks keep 3 observations, spread
    assert max(len(t.observations) for t in capped.tracks) == 3 and len(capped.tracks) >= 100
    for track in capped.tracks:
        whole = lm.tracks[track.observations[0, 1]].observations
        assert set(map(tuple, track.observations)) <= set(map(tuple, whole))
        if len(whole) > 3:  # the first and last of its images are kept
            assert {whole[:, 0].min(), whole[:, 0].max()} <= set(track.observations[:, 0])
    seen = np.bincount(np.concatenate([t.observations[:, 0] for t in capped.tracks]), minlength=10)
    assert seen.min() >= 2 * 100 // 10  # every image keeps its share


def test_round_schedule_is_coarse_gated_polish():
    coarse, gated, polish = round_schedule(PriorBackEndConfig(), BundleConfig())
    assert (coarse.landmarks, coarse.estimate_mount, coarse.max_iterations, coarse.retriangulate_after) == \
        ("subset", True, 15, True)
    assert (gated.landmarks, gated.estimate_mount, gated.inlier_gate_sigmas, gated.max_iterations) == \
        ("all", False, 3.0, 5)
    assert coarse.lambda_initial == gated.lambda_initial == BundleConfig().lambda_initial == 1e-5  # GTSAM's
    assert (polish.inlier_gate_sigmas, polish.max_iterations, polish.retriangulate_after, polish.lambda_initial) == \
        (0.0, 100, False, 1e-8)
    # no gate: one full round after the coarse one; caps never above the bundle's own
    rounds = round_schedule(PriorBackEndConfig(final_gate_sigmas=0.0), BundleConfig(max_iterations=10))
    assert [r.name for r in rounds] == ["coarse", "full"] and [r.max_iterations for r in rounds] == [10, 10]
    rounds = round_schedule(PriorBackEndConfig(final_gate_sigmas=0.0), BundleConfig(lambda_initial=1e-3))
    assert [r.lambda_initial for r in rounds] == [1e-3, 1e-3]
    with pytest.raises(InputError, match="initial_bundle_max_track_length must be 0 .* got 1"):
        PriorBackEndConfig(initial_bundle_max_track_length=1)
    with pytest.raises(InputError, match="polish_lambda_initial must be > 0, got 0"):
        PriorBackEndConfig(polish_lambda_initial=0.0)
    with pytest.raises(InputError, match="lambda_initial must be > 0, got -1"):
        BundleConfig(lambda_initial=-1.0)


def test_max_image_px_defaults_to_the_library_value():
    assert parse_max_image_px(None) == DEFAULT_MAX_IMAGE_PX == ImagesConfig().max_image_px == 2000
    assert parse_max_image_px("0") is None and parse_max_image_px("full") is None and parse_max_image_px(0) is None
    assert parse_max_image_px("1200") == 1200
    for bad in ("-5", "big"):
        with pytest.raises(InputError, match="max-image-px"):
            parse_max_image_px(bad)


@pytest.mark.parametrize("cls, field, value", [
    (PipelineConfig, "workers", 0), (ImagesConfig, "max_image_px", 0),
    (PriorBackEndConfig, "final_gate_sigmas", -1.0), (PriorBackEndConfig, "gated_bundle_max_iterations", 0),
    (SelfCalibrationConfig, "search_range", (2.0, 1.0))])
def test_config_validation_names_the_field(cls, field, value):
    with pytest.raises(InputError, match=field):
        cls(**{field: value})
