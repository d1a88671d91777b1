"""Real mown lawns (odm_brighton_beach, 18 DJI photos with EXIF GPS positions, so the engine
georeferences the model in metres): reconstructed by the engine, analysed for the share of properly cut grass with both filters. The images carry no
ground truth for the cut share; the test checks that the analysis runs end to end on a real
survey, finds the lawn (a good share of the points are grass: the scene also has paths, trees
and rocks), gives a percentage and writes the map."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rig.analysis.analyze import analyze_reconstruction

# as tests/reconstruct/conftest.py: ../shared/data beside the repository, or $RIG_SHARED_DATA
SHARED = Path(os.environ.get("RIG_SHARED_DATA") or Path(__file__).resolve().parents[3].parent / "shared" / "data")
DATA = SHARED / "odm_brighton_beach" / "images"


@pytest.mark.slow
@pytest.mark.realdata
def test_brighton_lawn_gets_a_percentage_and_a_map(tmp_path):
    if not DATA.is_dir():
        pytest.skip(f"real data set odm_brighton_beach not found at {DATA} (set RIG_SHARED_DATA)")
    from reconstruct.pipeline import run_reconstruct

    run_reconstruct(DATA, tmp_path / "recon", None, False, 1000, 2, None)
    for method in ("rgb", "hsv"):
        result = analyze_reconstruction(tmp_path / "recon", ("grass",), grass_method=method, out_dir=tmp_path / method)
        g = result.grass
        assert result.scale == "metric" and g.reason is None and g.basis == "ground area"
        assert g.num_vegetation > 0.25 * g.num_points and 1.0 < g.percent_cut < 99.0
        assert 1000.0 < g.cells.grass_area < 50000.0  # square metres: a park's lawns, not a garden or a city
        assert (tmp_path / method / "grass_map.png").stat().st_size > 10000
