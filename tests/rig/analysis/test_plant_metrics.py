"""Plant segmentation and metrics on synthetic clouds of known size (a filled cylinder on a
tilted tray), and bad input: empty, tiny, plant-less clouds and a missing points.ply."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from synthetic import tray_and_cylinder, write_recon

from rig.analysis.analyze import analyze_reconstruction
from rig.analysis.cloud import load_reconstruction
from rig.analysis.errors import AnalysisError
from rig.analysis.metrics import MetricsConfig
from rig.analysis.plane import PlaneConfig, fit_plane
from rig.analysis.segment import SegmentConfig, segment_plant

BASE = (1.2, 0.7, 0.0)
RADIUS_M, HEIGHT_M = 0.08, 0.10
# The synthetic cylinder's samples reach its outline exactly (a third on the mantle, a third on the
# top disc), unlike a reconstruction's feature centres, so its size is that of the bare points.
BARE = MetricsConfig(surface_radius_spacings=0.0)


@pytest.fixture
def cylinder_recon(tmp_path):
    rng = np.random.default_rng(3)
    pts, cols = tray_and_cylinder(rng, BASE, RADIUS_M, HEIGHT_M)
    # two stray points far above the plant (mismatches) must not set the height
    pts = np.vstack([pts, [[1.2, 0.7, 0.25], [1.21, 0.7, 0.26]]])
    cols = np.vstack([cols, [[70, 140, 55], [70, 140, 55]]]).astype(np.uint8)
    return write_recon(tmp_path / "stack", pts, cols)


def test_plane_fit_finds_the_tilted_tray():
    rng = np.random.default_rng(0)
    pts, _ = tray_and_cylinder(rng, BASE, RADIUS_M, HEIGHT_M, tilt_deg=3.0)
    plane = fit_plane(pts, np.array([1.2, 0.7, 1.0]), True, PlaneConfig())
    assert plane.tilt_deg() == pytest.approx(3.0, abs=0.1)
    assert plane.inliers[:6000].mean() > 0.98 and plane.inliers[6000:].mean() < 0.1
    assert plane.normal[2] > 0  # towards the cameras


def test_cylinder_metrics_match_its_dimensions(cylinder_recon):
    result = analyze_reconstruction(cylinder_recon, metrics=BARE)
    m = result.plant.metrics
    assert result.plant.reason is None and result.scale == "metric"
    assert m.height.unit == "m" and m.hull_volume.unit == "m^3" and m.projected_area.unit == "m^2"
    assert m.height.value == pytest.approx(HEIGHT_M, rel=0.02)
    assert m.canopy_diameter.value == pytest.approx(2 * RADIUS_M, rel=0.02)
    assert m.hull_volume.value == pytest.approx(math.pi * RADIUS_M ** 2 * HEIGHT_M, rel=0.03)
    assert m.voxel_volume.value == pytest.approx(math.pi * RADIUS_M ** 2 * HEIGHT_M, rel=0.15)
    assert m.projected_area.value == pytest.approx(math.pi * RADIUS_M ** 2, rel=0.15)
    assert m.colour["mean_rgb"][1] == pytest.approx(140, abs=3)
    assert 3900 <= m.num_points <= 4002 and m.height.num_points > 3500
    saved = json.loads((cylinder_recon / "analysis" / "analysis.json").read_text())
    assert saved["plant"]["metrics"]["height"]["value"] == pytest.approx(m.height.value)
    assert (cylinder_recon / "analysis" / "plant_views.png").stat().st_size > 1000


def test_grown_extents_reach_out_by_the_point_spacing(cylinder_recon):
    bare = analyze_reconstruction(cylinder_recon, metrics=BARE).plant.metrics
    grown = analyze_reconstruction(cylinder_recon).plant.metrics
    rho = grown.height.value - bare.height.value
    assert 0.001 < rho < 0.005 and f"points grown by {rho:.4g} m" in grown.hull_volume.note
    assert grown.canopy_diameter.value == pytest.approx(bare.canopy_diameter.value + 2 * rho, abs=1e-9)
    r, h = RADIUS_M + rho, HEIGHT_M
    # a cylinder grown by a ball and cut at the tray: the wider cylinder plus its rounded cap
    cap = math.pi * RADIUS_M ** 2 * rho + math.pi ** 2 * RADIUS_M * rho ** 2 / 2 + 2 * math.pi * rho ** 3 / 3
    assert grown.hull_volume.value == pytest.approx(math.pi * r ** 2 * h + cap, rel=0.01)
    assert grown.voxel_volume.value == bare.voxel_volume.value  # the voxels are not grown


def test_hsv_segmentation_agrees_with_exg(cylinder_recon):
    recon = load_reconstruction(cylinder_recon)
    exg = segment_plant(recon)
    hsv = segment_plant(recon, SegmentConfig(colour="hsv"))
    assert abs(exg.counts["plant"] - hsv.counts["plant"]) < 50


def test_neighbouring_plant_is_cropped_away(tmp_path):
    rng = np.random.default_rng(5)
    a, ca = tray_and_cylinder(rng, BASE, RADIUS_M, HEIGHT_M)
    b, cb = tray_and_cylinder(rng, (0.75, 0.7, 0.0), 0.12, 0.2, n_tray=10)
    recon = write_recon(tmp_path / "s", np.vstack([a, b]), np.vstack([ca, cb]))
    m = analyze_reconstruction(recon, metrics=BARE).plant.metrics
    assert m.height.value == pytest.approx(HEIGHT_M, rel=0.02)


def test_without_priors_lengths_are_unitless(tmp_path):
    rng = np.random.default_rng(2)
    pts, cols = tray_and_cylinder(rng, (0, 0, 0), 1.0, 1.25, tilt_deg=20.0, noise_m=0.005, tray_half_m=3.0)
    recon = write_recon(tmp_path / "folder", pts * 3.0, cols, plant_id=None, priors=False)
    result = analyze_reconstruction(recon, ("plant",))
    m = result.plant.metrics
    assert result.scale == "arbitrary" and m.height.unit == "unitless" and m.hull_volume.unit == "unitless^3"
    assert m.height.value == pytest.approx(3.75, rel=0.03)  # in the cloud's own (scaled) units
    assert "unitless" in json.loads((recon / "analysis" / "analysis.json").read_text())["scale_note"]


@pytest.mark.parametrize("case", ["empty", "tiny", "no_plant", "no_ply"])
def test_bad_input_is_reported_not_raised(tmp_path, case):
    rng = np.random.default_rng(1)
    pts, cols = tray_and_cylinder(rng, BASE, RADIUS_M, HEIGHT_M)
    if case == "empty":
        pts, cols = pts[:0], cols[:0]
    elif case == "tiny":
        pts, cols = pts[-5:], cols[-5:]
    elif case == "no_plant":
        pts, cols = pts[:6000], cols[:6000]
    recon = write_recon(tmp_path / "stack", pts, cols)
    if case == "no_ply":
        (recon / "points.ply").unlink()
    result = analyze_reconstruction(recon)
    assert result.plant.metrics is None and not result.ok
    expected = {"empty": "0 points", "tiny": "5 points", "no_plant": "no plant", "no_ply": "0 points"}[case]
    assert expected in result.plant.reason
    saved = json.loads((recon / "analysis" / "analysis.json").read_text())
    assert saved["plant"]["reason"] == result.plant.reason
    if case == "no_ply":
        assert "no points.ply" in saved["problems"][0]


def test_corrupt_ply_names_the_file(tmp_path):
    recon = write_recon(tmp_path / "stack", np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    (recon / "points.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n")
    with pytest.raises(AnalysisError, match="points.ply"):
        analyze_reconstruction(recon)
    with pytest.raises(AnalysisError, match="not a reconstruction directory"):
        analyze_reconstruction(tmp_path / "missing")


def test_analyze_cli(cylinder_recon, tmp_path):
    from click.testing import CliRunner

    from rig.cli import main

    r = CliRunner().invoke(main, ["analyze", "plant", str(cylinder_recon)])
    assert r.exit_code == 0, r.output
    assert "height" in r.output and " m " in r.output and "hull volume" in r.output and "m^3" in r.output
    r = CliRunner().invoke(main, ["analyze", "plant", str(cylinder_recon), "--json"])
    assert json.loads(r.output)["plant"]["metrics"]["height"]["unit"] == "m"
    empty = write_recon(tmp_path / "empty", np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    r = CliRunner().invoke(main, ["analyze", "plant", str(empty)])
    assert r.exit_code == 2 and "no metrics: the cloud has 0 points" in r.output  # nothing measured: an error
    assert f"rig: error: no plant metrics for {empty}: the cloud has 0 points" in r.output
    r = CliRunner().invoke(main, ["analyze", "grass", str(empty), "--method", "hsv"])
    assert r.exit_code == 2 and "rig: error: no percentage" in r.output and "empty" in r.output
    r = CliRunner().invoke(main, ["analyze", "grass", str(empty), "--profile", "nosuch"])
    assert r.exit_code == 2 and "no grass profile 'nosuch'" in r.output


def test_a_cloud_in_millimetres_says_that_no_point_is_near_the_plant(tmp_path):
    """It said 'no tray plane: a plane needs at least 3 points, the cloud has 0'."""
    pts, cols = tray_and_cylinder(np.random.default_rng(1), BASE, RADIUS_M, HEIGHT_M)
    result = analyze_reconstruction(write_recon(tmp_path / "stack", pts * 1000.0, cols), write=False)
    assert result.plant.metrics is None
    assert result.plant.reason.startswith(f"0 of the {len(pts)} points lie within 0.225 m of the plant's base (1.2, 0.7) m")
    assert "the cloud spans x 980.1..1420, y 480.1..919.9: is it in metres, in the robot's world frame?" in result.plant.reason


def test_a_metric_tray_faces_up_whatever_the_cameras_say(tmp_path):
    """cameras.json of another model (the cameras below the tray) turned the tray's normal down:
    'no plant: 0 green points above the tray'."""
    pts, cols = tray_and_cylinder(np.random.default_rng(3), BASE, RADIUS_M, HEIGHT_M)
    recon = write_recon(tmp_path / "stack", pts, cols)
    cameras = json.loads((recon / "cameras.json").read_text())
    for cam in cameras["cameras"]:
        cam["world_T_cam"][2][3] = -0.5
    (recon / "cameras.json").write_text(json.dumps(cameras))
    plant = analyze_reconstruction(recon, write=False, metrics=BARE).plant
    assert plant.reason is None and plant.segmentation.plane.normal[2] > 0.99
    assert plant.metrics.height.value == pytest.approx(HEIGHT_M, abs=0.004)


def test_a_heap_of_duplicates_with_a_few_far_points_keeps_the_grid_small():
    """98.5 % of the points at one spot gave a robust extent of 0, a 1e-14 cell and a ValueError
    ('array is too big') building the grid."""
    from rig.analysis.metrics import plant_metrics

    pts = np.zeros((1000, 3))
    pts[:, 2] = 0.1
    pts[-15:] = np.random.default_rng(0).uniform(0, 1, (15, 3))
    m = plant_metrics(pts, np.full((1000, 3), 100, np.uint8), "unitless")
    assert m.height.value == pytest.approx(0.1, abs=0.01) and 0 < m.projected_area.value < 1e-5
