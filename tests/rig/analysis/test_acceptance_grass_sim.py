"""Acceptance: a simulated survey over the simulated vehicle's grass field (hidden mown/long tiles),
flown in-process, geotagged, reconstructed and analysed; the properly cut share of the grass area
by the RGB and the HSV filter is within 3 percentage points of the field's truth.

The truth is the mown share of the ground the analysis covers: every grass cell of the analysis
is put on the field (the reconstruction aligned to the vehicle's true exposure positions by a
similarity) and the field says whether the tile under its centre is mown. The share of points
on mown tiles (what a per-point count would be compared with) and the mown share of the mission
polygon are logged beside it: mown grass yields far fewer feature points than long grass, so the
per-point share is a fraction of the area share. The mission polygon's mown share, which does not
depend on where the analysis found points, must be within the band too.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from capture.stack import read_stack
from missions.sim_field import make_grass_field
from reconstruct.config import PipelineConfig
from reconstruct.inputs import load_dataset
from reconstruct.pipeline import reconstruct
from rig.analysis.analyze import analyze_reconstruction
from rig.analysis.cloud import load_reconstruction
from rig.analysis.ground_cells import LONG
from rig.core.geometry import umeyama_similarity
from sim_survey import fly_survey, survey_plan

SURVEY_EN_M = (0.0, 0.0, 6.0, 8.0)   # the surveyed rectangle, east-north metres from home
FIELD_EN_M = (-6.0, -6.0, 12.0, 14.0)  # the grass field around it (2 m tiles)
logger = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    """(reconstruction dir, field, (scale, R, t) similarity from the reconstruction onto the true
    exposure positions, number of photos) of a short survey, every photo registered."""
    tmp = tmp_path_factory.mktemp("grass_sim")
    plan = survey_plan(tmp, SURVEY_EN_M)
    field = make_grass_field(FIELD_EN_M, np.random.default_rng(13), cut_probability=0.5)
    stack, _, shots = fly_survey(tmp, plan, field, np.random.default_rng(3))
    result = reconstruct(load_dataset(stack), PipelineConfig(plot=False), tmp / "recon")
    assert result.num_registered == len(shots), result.report["registration"]
    truth = {s.img_idx: s.world_T_cam[:3, 3] for s in shots}
    images = {Path(im.file).name: im for im in read_stack(stack).images}
    reg = [k for k, T in enumerate(result.model.world_T_cams) if T is not None]
    est = np.array([result.model.world_T_cams[k][:3, 3] for k in reg])
    true = np.array([truth[images[result.model.image_names[k]].record["camera_feedback"]["img_idx"]] for k in reg])
    return tmp / "recon", field, umeyama_similarity(est, true), len(shots)


def _on_field(world_xyz: np.ndarray, field, alignment) -> np.ndarray:
    """(N,) bool: the field's tile under each (N, 3) reconstruction-frame position (mapped by the
    similarity onto the vehicle's true exposure positions) is mown."""
    scale, R, t = alignment
    ground = scale * world_xyz @ R.T + t
    assert (field.tile_index_at(ground[:, :2]) >= 0).all()  # everything on the field
    return field.mown_at(ground[:, :2])


def _polygon_truth(field) -> float:
    """Mown share of the mission polygon's area, on a 1 cm grid."""
    x0, y0, x1, y1 = SURVEY_EN_M
    xs, ys = np.meshgrid(np.arange(x0 + 0.005, x1, 0.01), np.arange(y0 + 0.005, y1, 0.01))
    return 100.0 * float(field.mown_at(np.column_stack([xs.ravel(), ys.ravel()])).mean())


@pytest.mark.slow
@pytest.mark.parametrize("method", ["hsv", "rgb"])
def test_grass_percentage_within_3_points_of_the_field(survey, method):
    recon_dir, field, alignment, num_photos = survey
    g = analyze_reconstruction(recon_dir, ("grass",), grass_method=method, grass_profile_name="sim_field",
                               write=False).grass
    assert g.reason is None and g.num_vegetation > 0.9 * g.num_points  # the whole field is grass
    assert g.basis == "ground area"
    truth_pct = 100.0 * float(_on_field(g.cells.centres_world(g.cells.state >= LONG), field, alignment).mean())
    mown_points = _on_field(load_reconstruction(recon_dir).cloud.points, field, alignment)
    logger.info("sim grass field, %s: %.1f %% of the grass area properly cut against %.1f %% mown (%.1f m2 of "
                "grass cells); per point %.1f %% against %.1f %% of the points on mown tiles (%d points, %d "
                "photos); mission polygon %.1f %% mown, whole field %.1f %%", method, g.percent_cut, truth_pct,
                g.cells.grass_area, g.percent_cut_of_points, 100.0 * float(mown_points[g.vegetation].mean()),
                g.num_points, num_photos, _polygon_truth(field), 100.0 * field.cut_fraction)
    assert 0.0 < truth_pct < 100.0
    assert abs(g.percent_cut - truth_pct) <= 3.0, (g.percent_cut, truth_pct)
    # the covered ground does not leave out the sparsely featured mown grass: the mission
    # polygon's own mown share (independent of the analysis's cells) is within the band too
    assert abs(g.percent_cut - _polygon_truth(field)) <= 3.0, (g.percent_cut, _polygon_truth(field))
