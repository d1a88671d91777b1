"""Acceptance: the ROMI real-plant scan (60 photos, approximate robot poses as priors, no
intrinsics): every image registered and reprojection RMSE under 1.5 px, with focal and radial
distortion calibrated by the pipeline (self-calibration, then in the bundle adjustment)."""

from __future__ import annotations

import logging

import pytest

from reconstruct.inputs import load_dataset
from reconstruct.pipeline import PipelineConfig, reconstruct
from reconstruct.romi import import_romi_scan

logger = logging.getLogger(__name__)


@pytest.mark.slow
@pytest.mark.realdata
def test_romi_real_plant_all_registered(tmp_path, shared_data):
    stack = import_romi_scan(shared_data("romi_real_plant"), tmp_path / "romi")
    ds = load_dataset(stack)
    assert ds.intrinsics_estimated and len(ds.views) == 60
    result = reconstruct(ds, PipelineConfig(workers=2, plot=False), tmp_path / "out")
    rep = result.report
    assert rep["registration"]["num_registered"] == 60, rep["registration"]["unregistered"]
    last = rep["reconstruction"]["bundle_rounds"][-1]
    assert last["rmse_after_all_px"] < 1.5, last
    assert rep["landmarks"]["mean_reprojection_error_px"] < 1.5
    focal = last["focal_px"]
    # 1440 px wide images: a plausible focal length, away from the 1.2 * width start guess
    assert 0.5 * 1440 < focal < 3.0 * 1440, focal
    logger.info("ROMI: focal %.1f px (guess %.1f), k1 %.4f, rmse %.3f px, %d points", focal,
                rep["self_calibration"]["focal_guess_px"], last["k1"], last["rmse_after_all_px"],
                rep["landmarks"]["num_points"])
