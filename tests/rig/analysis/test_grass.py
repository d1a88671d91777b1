"""Grass: the paper's RGB filter and the HSV variant on a synthetic lawn with a known mown
fraction (points, not a rendered field: the simulated vehicle's field is the missions branch's),
the highlighted PLY, the map, and profile errors naming file, key and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData
from synthetic import grass_field, write_recon

from rig.analysis.analyze import analyze_reconstruction
from rig.analysis.grass import rgb_cut_mask
from rig.analysis.grass_fit import fit_rgb_filter
from rig.analysis.settings import RgbFilter, grass_profile
from rig.core.errors import ConfigError


def _fitted_profiles(tmp_path) -> Path:
    """A profiles file whose `synthetic` rgb range is fitted (`fit_rgb_filter`, coverage 0.99) on a
    labelled sample of the synthetic lawn's generator (an all-mown and an all-long lawn of their
    own seed), the procedure a user follows with `rig analyze grass-profile`; hsv as the default."""
    _, cut, _ = grass_field(np.random.default_rng(101), 1.0, n=4000)
    _, long, _ = grass_field(np.random.default_rng(102), 0.0, n=4000)
    fit = fit_rgb_filter(cut, (72, 111, 56), 0.99, long)
    hsv = grass_profile()[1].hsv
    path = tmp_path / "fitted.yaml"
    path.write_text("profiles:\n" + fit.yaml("synthetic") + f"    hsv: {{hue_deg: {list(hsv.hue_deg)}, "
                    f"saturation: {list(hsv.saturation)}, value: {list(hsv.value)}}}\n")
    return path


@pytest.mark.parametrize("method", ["rgb", "hsv"])
@pytest.mark.parametrize("fraction", [0.3, 0.72])
def test_cut_percentage_within_3_points_of_the_truth(tmp_path, method, fraction):
    pts, cols, truth = grass_field(np.random.default_rng(11), fraction)
    soil = np.random.default_rng(12)  # a path of bare soil, left out of the denominator
    path = np.column_stack([soil.uniform(0, 10, (1500, 2)), np.zeros(1500)])
    pts = np.vstack([pts, path])
    cols = np.vstack([cols, np.clip(np.array([150, 120, 100]) + soil.normal(0, 8, (1500, 3)), 0, 255)]).astype(np.uint8)
    recon = write_recon(tmp_path / "survey", pts, cols, plant_id=None, priors=False)
    result = analyze_reconstruction(recon, grass_method=method, grass_profile_name="synthetic",
                                    profiles_file=_fitted_profiles(tmp_path))
    g = result.grass
    assert g.reason is None and g.num_vegetation == pytest.approx(20000, abs=200)
    assert abs(g.percent_cut - 100 * truth) < 3.0, (g.percent_cut, truth)
    assert g.percent_cut_of_all < g.percent_cut  # the paper's figure counts the path too
    ply = PlyData.read(str(recon / "analysis" / "grass_cut.ply"))["vertex"].data
    red = (ply["red"] == 255) & (ply["green"] == 0) & (ply["blue"] == 0)
    assert int(red.sum()) == g.num_cut
    assert (recon / "analysis" / "grass_map.png").stat().st_size > 5000


def test_brightness_moves_the_literal_rgb_box_not_chromaticity_or_hsv(tmp_path):
    """The paper's conclusion: brightness is not accounted for in RGB. Under strong lighting
    changes (+-45 %) the HSV variant and the RGB filter in chromaticity stay within 3 points (per
    area and per point), the paper's literal per-channel box does not (it counts too few points)."""
    pts, cols, truth = grass_field(np.random.default_rng(4), 0.5, lighting=0.45)
    recon = write_recon(tmp_path / "survey", pts, cols, plant_id=None, priors=False)
    profiles = tmp_path / "grass.yaml"
    profiles.write_text("profiles:\n  box:\n    rgb: {reference: [72, 111, 56], space: rgb, tolerance: [30, 30, 30]}\n")
    fitted = _fitted_profiles(tmp_path)
    hsv = analyze_reconstruction(recon, grass_method="hsv").grass
    rgb = analyze_reconstruction(recon, grass_method="rgb", grass_profile_name="synthetic", profiles_file=fitted).grass
    box = analyze_reconstruction(recon, grass_method="rgb", grass_profile_name="box", profiles_file=profiles).grass
    assert abs(hsv.percent_cut - 100 * truth) < 3.0
    assert abs(rgb.percent_cut - 100 * truth) < 3.0
    assert abs(hsv.percent_cut_of_points - 100 * truth) < 3.0
    assert abs(rgb.percent_cut_of_points - 100 * truth) < 3.0
    assert abs(box.percent_cut_of_points - 100 * truth) > 5.0  # the box misses the lit and shaded mown grass


def test_ral6010_filter_bounds():
    f = RgbFilter((72, 111, 56), "rgb", tolerance=(30, 30, 30))
    cols = np.array([[72, 111, 56], [102, 141, 86], [103, 111, 56], [42, 81, 26], [41, 111, 56]], np.uint8)
    assert rgb_cut_mask(cols, f).tolist() == [True, True, False, True, False]
    # in chromaticity a darker or brighter RAL 6010 is the same colour; a shift of one channel is not
    f = RgbFilter((72, 111, 56), "chromaticity", (0.03, 0.03))
    cols = np.array([[36, 55, 28], [144, 222, 112], [72, 111, 56], [85, 111, 56], [63, 111, 56], [0, 0, 0]], np.uint8)
    assert rgb_cut_mask(cols, f).tolist() == [True, True, True, False, True, False]


def test_area_share_does_not_follow_the_point_density(tmp_path):
    """Mown stripes with a sixth of the long grass's point density: half the area is mown, a
    seventh of the points are; the headline percentage is the area's."""
    rng = np.random.default_rng(8)
    long_xy = rng.uniform(0, 10, (24000, 2))
    long_xy = long_xy[np.mod(long_xy[:, 0], 2.0) >= 1.0]
    mown_xy = rng.uniform(0, 10, (4000, 2))
    mown_xy = mown_xy[np.mod(mown_xy[:, 0], 2.0) < 1.0]
    xy = np.vstack([mown_xy, long_xy])
    base = np.vstack([np.tile([72, 111, 56], (len(mown_xy), 1)), np.tile([135, 150, 45], (len(long_xy), 1))])
    cols = np.clip(base * rng.uniform(0.85, 1.15, (len(xy), 1)) + rng.normal(0, 4, (len(xy), 3)), 0, 255)
    recon = write_recon(tmp_path / "survey", np.column_stack([xy, np.zeros(len(xy))]), cols.astype(np.uint8),
                        plant_id=None, priors=False)
    fitted = _fitted_profiles(tmp_path)
    for method in ("rgb", "hsv"):
        g = analyze_reconstruction(recon, grass_method=method, grass_profile_name="synthetic", profiles_file=fitted).grass
        assert g.basis == "ground area"
        assert abs(g.percent_cut_of_points - 100 * len(mown_xy) / len(xy)) < 2.0
        assert abs(g.percent_cut - 50.0) < 3.0, (method, g.percent_cut)


def test_empty_cloud_gives_a_reason(tmp_path):
    recon = write_recon(tmp_path / "survey", np.zeros((0, 3)), np.zeros((0, 3), np.uint8), plant_id=None)
    g = analyze_reconstruction(recon).grass
    assert g.percent_cut is None and "empty" in g.reason


def test_profiles_file_errors_name_file_key_and_line(tmp_path):
    bad = tmp_path / "grass.yaml"
    bad.write_text("profiles:\n  fescue:\n    rgb:\n      reference: [72, 111, 56]\n      tolerence: [20, 20, 20]\n")
    with pytest.raises(ConfigError, match=r"grass.yaml: profiles.fescue.rgb.tolerence \(line 5\): unknown key"):
        grass_profile("fescue", bad)
    bad.write_text("profiles:\n  fescue:\n    hsv: {hue_deg: [130, 90]}\n")
    with pytest.raises(ConfigError, match=r"line 3.*hue_deg must be \[low, high\]"):
        grass_profile("fescue", bad)
    with pytest.raises(ConfigError, match="no grass profile 'rye'.*default"):
        grass_profile("rye")
    name, profile = grass_profile()
    assert name == "default" and profile.rgb.reference == (72, 111, 56)


def test_a_pair_of_stray_points_far_off_the_lawn_leaves_the_area_share_alone(tmp_path):
    """Two neighbouring strays 10,000 km away stretched the grid until no cell was covered: the
    share fell back to the points' (36.6 % for 38.8 % of the area) and the map went blank."""
    pts, cols, _ = grass_field(np.random.default_rng(3), 0.5, n=6000)
    clean = analyze_reconstruction(write_recon(tmp_path / "clean", pts, cols, plant_id=None), write=False).grass
    strays = np.array([[1e7, 1e7, 0.0], [1e7 + 0.05, 1e7, 0.0]])
    recon = write_recon(tmp_path / "strays", np.vstack([pts, strays]), np.vstack([cols, [[72, 111, 56]] * 2]).astype(np.uint8),
                        plant_id=None)
    g = analyze_reconstruction(recon, write=False).grass
    assert clean.basis == g.basis == "ground area" and g.cells.points_left_out == clean.cells.points_left_out + 2
    assert g.percent_cut == pytest.approx(clean.percent_cut, abs=0.2) and g.cells.grass_area == pytest.approx(
        clean.cells.grass_area, rel=0.02)


@pytest.mark.parametrize("n", [1, 9])
def test_a_handful_of_points_gives_a_reason_not_a_share(tmp_path, n):
    """One point of a survey gave '0.0 % of the grass points' with exit 0."""
    pts, cols, _ = grass_field(np.random.default_rng(4), 0.5, n=n)
    g = analyze_reconstruction(write_recon(tmp_path / "survey", pts, cols, plant_id=None), write=False).grass
    assert (g.percent_cut, g.percent_cut_of_points, g.percent_cut_of_all) == (None, None, None)
    assert g.reason == f"the cloud has {n} points, too few for a share of properly cut grass (need 10)"
    pts, cols, _ = grass_field(np.random.default_rng(4), 0.5, n=10)
    assert analyze_reconstruction(write_recon(tmp_path / "ten", pts, cols, plant_id=None), write=False).grass.reason is None
