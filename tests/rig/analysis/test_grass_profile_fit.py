"""Fitting a grass profile's RGB range from labelled photos (`rig analyze grass-profile`), and the
shipped `sim_field` profile being exactly that fit: calibration flights by the simulated vehicle
over an all-mown and an all-long field (their own seeds, not the acceptance survey's field)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from click.testing import CliRunner

from missions.sim_field import make_grass_field
from rig.analysis.errors import AnalysisError
from rig.analysis.grass_fit import fit_rgb_filter, keypoint_colours
from rig.analysis.settings import grass_profile
from rig.cli.root import main
from sim_survey import fly_survey, survey_plan

CALIBRATION_EN_M = (0.0, 0.0, 2.0, 4.0)   # one short transect pair over each calibration field
FIELD_EN_M = (-6.0, -6.0, 8.0, 10.0)
logger = logging.getLogger(__name__)


def test_fit_holds_the_coverage_and_measures_the_long_sample():
    rng = np.random.default_rng(2)
    ref = np.array([72, 111, 56])
    cut = np.clip(ref * rng.uniform(0.6, 1.4, (4000, 1)) + rng.normal(0, 4, (4000, 3)), 0, 255).astype(np.uint8)
    long = np.clip(np.array([118, 140, 66]) * rng.uniform(0.6, 1.4, (4000, 1)) + rng.normal(0, 4, (4000, 3)),
                   0, 255).astype(np.uint8)
    fit = fit_rgb_filter(cut, (72, 111, 56), 0.95, long)
    assert fit.rgb.reference == (72, 111, 56) and fit.rgb.space == "chromaticity"
    assert 0.90 <= fit.cut_inside <= 0.96  # each axis holds 95 %, both together a little less
    assert fit.long_inside < 0.01 and fit.num_long == 4000
    assert "chromaticity_tolerance: [" in fit.yaml("fescue")
    with pytest.raises(AnalysisError, match="at least 20"):
        fit_rgb_filter(cut[:5], (72, 111, 56))
    with pytest.raises(AnalysisError, match="coverage"):
        fit_rgb_filter(cut, (72, 111, 56), 1.0)


def _calibration_photos(tmp_path_factory, name: str, cut_probability: float, seed: int):
    tmp = tmp_path_factory.mktemp(name)
    field = make_grass_field(FIELD_EN_M, np.random.default_rng(seed), cut_probability=cut_probability)
    fly_survey(tmp, survey_plan(tmp, CALIBRATION_EN_M), field, np.random.default_rng(seed + 1))
    return sorted((tmp / "card").iterdir())


@pytest.mark.slow
def test_shipped_sim_field_profile_is_the_fit_of_calibration_flights(tmp_path_factory):
    """The procedure behind profiles/grass.yaml's `sim_field` rgb range: photograph turf known
    to be mown and turf known to be long, fit at 0.99 coverage. Run with `-o log_cli=true
    --log-cli-level=INFO` to print the block."""
    cut = _calibration_photos(tmp_path_factory, "mown", 1.0, 101)
    long = _calibration_photos(tmp_path_factory, "long", 0.0, 201)
    args = ["analyze", "grass-profile", "--name", "sim_field", "--coverage", "0.99"]
    args += [a for p in cut for a in ("--cut", str(p))] + [a for p in long for a in ("--long", str(p))]
    out = CliRunner().invoke(main, args)
    assert out.exit_code == 0, out.output
    logger.info("fitted sim_field profile:\n%s", out.output)
    fit = fit_rgb_filter(keypoint_colours(cut), (72, 111, 56), 0.99, keypoint_colours(long))
    assert fit.long_inside < 0.01  # the range separates the two greens of the sample
    shipped = grass_profile("sim_field")[1].rgb
    assert shipped.space == "chromaticity" and shipped.reference == fit.rgb.reference
    assert shipped.chromaticity_tolerance == pytest.approx(fit.rgb.chromaticity_tolerance, abs=6e-5)


def test_grass_profile_command_names_a_bad_reference_and_an_unreadable_photo(tmp_path):
    photo = tmp_path / "cut.jpg"
    photo.write_bytes(b"not a jpeg")
    out = CliRunner().invoke(main, ["analyze", "grass-profile", "--cut", str(photo), "--reference", "72,111"])
    assert out.exit_code != 0 and "expected R,G,B" in out.output
    out = CliRunner().invoke(main, ["analyze", "grass-profile", "--cut", str(photo)])
    assert out.exit_code != 0 and "cut.jpg: not a readable image" in out.output
