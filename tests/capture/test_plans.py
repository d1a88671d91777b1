"""Plans are data: presets, coverage, ordering, reachability and plan-file errors."""

import numpy as np
import pytest

from capture.dryrun import dry_run, format_summary, move_time_s, write_viewpoints_png
from capture.errors import PlanError
from capture.patterns import largest_step_m
from capture.plans import load_plan_params, make_bed_plan, make_plan, preset_names
from rig.devices.config import default_rig_config
from rig.devices.model import RigModel

PLANT = np.array([1.2, 0.7, 0.0])


def test_presets_listed():
    assert {"circle15deg", "zigzag"} <= set(preset_names())


def test_circle15deg_covers_360_in_15deg_sectors():
    plan = make_plan(load_plan_params("circle15deg"), "plant1", PLANT)
    sectors = sorted({s.sector_deg for s in plan.shots})
    assert sectors == pytest.approx([15.0 * k for k in range(24)])
    az = sorted(
        np.degrees(np.arctan2(s.camera_centre_m[1] - PLANT[1], s.camera_centre_m[0] - PLANT[0])) % 360 for s in plan.shots
    )
    assert np.max(np.diff(az)) <= 15.0 + 1e-9 and (360 - az[-1] + az[0]) <= 15.0 + 1e-9
    per_stack = [sum(1 for s in plan.shots if s.stack == k) for k in range(24)]
    assert per_stack == [5] * 24 and len(plan.shots) == 120
    # several heights and several tilts per stack
    stack0 = [s for s in plan.shots if s.stack == 0]
    assert len({round(float(s.camera_centre_m[2]), 3) for s in stack0}) == 5
    tilts = {round(float(np.degrees(np.arctan2(s.camera_centre_m[2] - s.target_m[2], 0.3))), 1) for s in stack0}
    assert len(tilts) == 5
    assert [s.index for s in plan.shots] == list(range(120))


def test_zigzag_same_coverage_without_large_jumps():
    circle = make_plan(load_plan_params("circle15deg"), "p", PLANT)
    zig = make_plan(load_plan_params("zigzag"), "p", PLANT)
    key = lambda s: (s.stack, s.shot_in_stack)  # noqa: E731
    assert sorted(map(key, circle.shots)) == sorted(map(key, zig.shots))
    # circle jumps from the top of a stack to the bottom of the next; zigzag never does
    assert largest_step_m(zig.shots) < 0.5 * largest_step_m(circle.shots)
    assert largest_step_m(zig.shots) < 0.09


def test_bed_plan_one_plan_per_plant():
    cfg = default_rig_config()
    plans = make_bed_plan(load_plan_params("circle15deg"), cfg.plants)
    assert [p.plant_id for p in plans] == ["plant1", "plant2", "plant3"]


def test_dry_run_all_reachable_on_sim_rig_and_png(tmp_path):
    cfg = default_rig_config()
    model = RigModel.from_sections(cfg.cable, cfg.arm)
    plan = make_plan(load_plan_params("circle15deg"), "plant1", cfg.plant("plant1").xyz_m)
    s = dry_run(plan, model, 0.1, 0.2, 1.5, 6.0, 0.2)
    assert s.n_reachable == 120
    assert 5.0 < s.base_path_m < 20.0
    assert s.duration_s > 120 * 0.3
    text = format_summary(s)
    assert "120 shots" in text and "reachable: 120/120" in text
    png = write_viewpoints_png([s], tmp_path / "v.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unreachable_shots_reported_with_reason(tmp_path):
    cfg = default_rig_config()
    model = RigModel.from_sections(cfg.cable, cfg.arm)
    p = tmp_path / "far.yaml"
    p.write_text("name: far\nradius_m: 0.9\n")
    plan = make_plan(load_plan_params(str(p)), "plant1", cfg.plant("plant1").xyz_m)
    s = dry_run(plan, model, 0.1, 0.2, 1.5, 6.0, 0.2)
    bad = [c for c in s.checks if not c.reachable]
    assert bad and all("needs the base at" in c.reason for c in bad)


def test_move_time():
    assert move_time_s(0.0, 0.1, 0.2) == 0.0
    assert move_time_s(1.0, 0.1, 0.2) == pytest.approx(10.5)
    assert move_time_s(0.01, 0.1, 0.2) == pytest.approx(2 * np.sqrt(0.05))


def test_plan_file_errors(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\nsector_degs: 15\n")
    with pytest.raises(PlanError, match=r"bad.yaml: sector_degs \(line 2\): unknown key"):
        load_plan_params(str(p))
    p.write_text("name: bad\nshots: [[0.1]]\n")
    with pytest.raises(PlanError, match=r"shots\[0\].*expected a list of 2 items"):
        load_plan_params(str(p))
    p.write_text("name: bad\nsector_deg: 0\n")
    with pytest.raises(PlanError, match="sector_deg must be in"):
        load_plan_params(str(p))
    with pytest.raises(PlanError, match="unknown plan 'circle16deg'.*presets: circle15deg"):
        load_plan_params("circle16deg")
    # a typo'd sector planned (and checked) millions of shots without a word; a huge radius was a traceback
    p.write_text("name: bad\nsector_deg: 0.0001\n")
    with pytest.raises(PlanError, match=r"bad.yaml: sector_deg \(line 2\): sector_deg 0.0001 over arc_deg 360 with 5 "
                                         r"shots per stack makes about 18000000 shots, more than 10000"):
        load_plan_params(str(p))
    p.write_text("name: bad\nradius_m: 1.0e308\n")
    with pytest.raises(PlanError, match=r"radius_m \(line 2\): radius_m must be in \(0, 100\] m, got 1e\+308"):
        load_plan_params(str(p))
