"""`rig mission upload | verify | download | clear` on grass.yaml against the simulated vehicle (started
by the test), on a clean link and with 20% random loss in both directions."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from missions.items import MAV_MISSION_TYPE_FENCE
from missions.mission_source import load_items, load_uploads
from missions.sim_vehicle import LinkFaults
from missions.transfer import MissionResult
from missions.verify import compare_items
from missions.wpl import read_wpl
from rig.cli import main

GRASS = Path(__file__).resolve().parents[2] / "missions" / "grass.yaml"


def rig(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.mark.parametrize("loss", [0.0, 0.2], ids=["loopback", "loss20"])
def test_upload_and_verify_grass(start_sim, loss, tmp_path):
    sim = start_sim(faults=LinkFaults(loss, loss))
    link = ["--connect", f"udpout:127.0.0.1:{sim.port}", "--item-timeout", "0.05", "--retries", "20"]
    items, fence = load_uploads(GRASS)
    assert len(fence) >= 3 and all(f.mission_type == MAV_MISSION_TYPE_FENCE for f in fence)
    result = rig("mission", "upload", str(GRASS), *link)
    assert result.exit_code == 0, result.output
    assert f"uploaded {len(items)} items" in result.output and f"geofence of {len(fence)} vertices uploaded" in result.output
    assert compare_items(items, sim.sim_mission).ok
    assert compare_items(fence, sim.sim_fence).ok  # the planned geofence is on the vehicle, not only in the plan
    result = rig("mission", "verify", str(GRASS), *link)
    assert result.exit_code == 0, result.output
    assert f"verified: all {len(items)} items match" in result.output
    assert f"; geofence: all {len(fence)} items match" in result.output
    out = tmp_path / "down.waypoints"
    assert rig("mission", "download", "-o", str(out), *link).exit_code == 0
    down = read_wpl(out)
    assert compare_items(items, down, home_set_by_vehicle=True).ok


def test_verify_reports_a_different_mission_and_clear(start_sim, tmp_path):
    sim = start_sim()
    link = ["--connect", f"udpout:127.0.0.1:{sim.port}", "--item-timeout", "0.05"]
    assert rig("mission", "upload", str(GRASS), *link).exit_code == 0
    assert sim.sim_fence
    result = rig("mission", "clear", *link)
    assert result.exit_code == 0 and "mission cleared; geofence cleared" in result.output, result.output
    assert sim.sim_mission == () and sim.sim_fence == ()
    result = rig("mission", "verify", str(GRASS), *link)
    assert result.exit_code == 2 and "differs" in result.output and "item count" in result.output


def test_a_mission_without_a_geofence_and_a_wpl_file_leave_the_vehicles(start_sim, tmp_path):
    """Only `rig mission clear` removes a geofence: clearing it for a fence-less upload would, on
    ArduPilot before 4.0 (whose MISSION_CLEAR_ALL ignores the mission type), clear the mission just
    uploaded. The fence downloads as ArduPilot's does (count and position only) and still verifies."""
    from missions.planner import plan_mission
    from missions.mission_file import load_mission
    from missions.wpl import wpl_text

    sim = start_sim()
    link = ["--connect", f"udpout:127.0.0.1:{sim.port}", "--item-timeout", "0.05"]
    assert rig("mission", "upload", str(GRASS), *link).exit_code == 0
    fence = sim.sim_fence
    (tmp_path / "grass.waypoints").write_text(wpl_text(plan_mission(load_mission(GRASS)).items))
    result = rig("mission", "upload", str(tmp_path / "grass.waypoints"), *link)
    assert result.exit_code == 0 and "geofence" not in result.output and sim.sim_fence == fence, result.output
    unfenced = tmp_path / "nofence.yaml"
    unfenced.write_text("\n".join(line for line in GRASS.read_text().splitlines()
                                  if not line.startswith(("geofence", "  margin_m"))))
    result = rig("mission", "upload", str(unfenced), *link)
    assert result.exit_code == 0 and "the vehicle's geofence is left as it is (the mission has none)" in result.output, \
        result.output
    assert sim.sim_fence == fence and sim.sim_mission
    assert rig("mission", "verify", str(unfenced), *link).exit_code == 0


def test_a_geofence_the_vehicle_refuses_is_an_error_saying_the_mission_is_up_without_it(start_sim):
    sim = start_sim()
    sim.server.sim_reject, sim.server.sim_reject_type = {2: MissionResult.INVALID_PARAM1}, MAV_MISSION_TYPE_FENCE
    link = ["--connect", f"udpout:127.0.0.1:{sim.port}", "--item-timeout", "0.05"]
    result = rig("mission", "upload", str(GRASS), *link)
    assert result.exit_code == 2, result.output
    assert "geofence upload" in result.output and "INVALID_PARAM1" in result.output
    assert "the mission is on the vehicle but the geofence it was planned with is not" in result.output
    assert compare_items(load_items(GRASS), sim.sim_mission).ok and sim.sim_fence == ()


def test_upload_errors_are_one_line(start_sim, tmp_path):
    sim = start_sim()
    sim.server.sim_ignore_protocol = True
    result = rig("mission", "upload", str(GRASS), "--connect", f"udpout:127.0.0.1:{sim.port}",
                 "--item-timeout", "0.05", "--retries", "2")
    assert result.exit_code == 2 and "rig: error:" in result.output and "stopped answering" in result.output
    bad = tmp_path / "mission.kml.txt.json"
    bad.write_text("{}")
    result = rig("mission", "upload", str(bad), "--connect", f"udpout:127.0.0.1:{sim.port}")
    assert result.exit_code == 2 and "suffix '.json'" in result.output


def test_upload_plan_and_wpl_exports_of_grass(start_sim, tmp_path):
    """The same mission through QGroundControl's files: .plan (read back into a mission and planned)
    and WPL (items as written) upload the items grass.yaml does."""
    from missions.mission_file import load_mission
    from missions.planner import plan_mission
    from missions.qgc_plan import plan_json
    from missions.wpl import wpl_text

    plan = plan_mission(load_mission(GRASS))
    (tmp_path / "grass.plan").write_text(plan_json(plan))
    (tmp_path / "grass.waypoints").write_text(wpl_text(plan.items))
    sim = start_sim()
    link = ["--connect", f"udpout:127.0.0.1:{sim.port}", "--item-timeout", "0.05"]
    for name in ("grass.plan", "grass.waypoints"):
        result = rig("mission", "upload", str(tmp_path / name), *link)
        assert result.exit_code == 0, result.output
        assert compare_items(plan.items, sim.sim_mission).ok, name
        assert rig("mission", "verify", str(tmp_path / name), *link).exit_code == 0  # a WPL compares no geofence
        assert rig("mission", "clear", *link).exit_code == 0


def test_refusals_before_the_link_opens(tmp_path):
    """An empty waypoint file (its upload would clear the vehicle's mission) and a flight whose
    stack folder is taken are refused before any link is opened: nothing listens on the port."""
    empty = tmp_path / "empty.waypoints"
    empty.write_text("QGC WPL 110\n")
    result = rig("mission", "upload", str(empty), "--connect", "udpout:127.0.0.1:9", "--wait-heartbeat", "30")
    assert result.exit_code == 2 and "holds no mission items; `rig mission clear` removes" in result.output, result.output
    taken = tmp_path / "stack"
    taken.mkdir()
    (taken / "manifest.json").write_text("{}")
    result = rig("mission", "fly", str(GRASS), "--out", str(taken), "--photos", str(tmp_path),
                 "--connect", "udpout:127.0.0.1:9", "--wait-heartbeat", "30")
    assert result.exit_code == 2 and "already exists and is not empty: the flight's stack needs a new folder" \
        in result.output, result.output
    assert (taken / "manifest.json").read_text() == "{}"


def test_progress_is_lines_off_a_terminal_and_nothing_with_q(start_sim):
    """A tqdm bar of its own wrote its \\r frames into logs and ignored -q."""
    sim = start_sim()
    link = ["--connect", f"udpout:127.0.0.1:{sim.port}", "--item-timeout", "0.05"]
    loud = rig("mission", "upload", str(GRASS), *link)
    assert loud.exit_code == 0 and "\r" not in loud.output and "upload (53 items) ..." in loud.output, loud.output
    quiet = rig("-q", "mission", "upload", str(GRASS), *link)
    assert quiet.exit_code == 0 and "upload" in quiet.output and "items) ..." not in quiet.output, quiet.output


def test_link_options_and_the_download_target_are_checked_before_the_link_opens(tmp_path):
    (tmp_path / "afile").write_text("x")
    r = rig("mission", "download", "-o", str(tmp_path / "afile" / "m.waypoints"), "--connect", "udpout:127.0.0.1:9")
    assert r.exit_code == 2 and f"cannot write {tmp_path / 'afile' / 'm.waypoints'}: {tmp_path / 'afile'} is not a " \
        "writable folder" in r.output, r.output
    r = rig("mission", "clear", "--wait-heartbeat", "-1", "--connect", "udpout:127.0.0.1:9")
    assert r.exit_code == 2 and "'--wait-heartbeat': -1.0 is not in the range x>0" in r.output, r.output


@pytest.mark.parametrize("option", ["--item-timeout", "--wait-heartbeat", "--link-timeout"])
@pytest.mark.parametrize("value", ["nan", "inf"])
def test_a_time_that_is_not_a_finite_number_is_refused_by_its_option(option, value):
    """click's FloatRange compares, and NaN fails no comparison: --item-timeout nan was accepted."""
    r = rig("mission", "clear", option, value, "--connect", "udpout:127.0.0.1:9")
    assert r.exit_code == 2 and f"Invalid value for '{option}': '{value}' is not a finite number" in r.output, r.output


def test_the_link_timeout_option_sets_when_a_silent_vehicle_counts_as_lost(start_sim):
    """The vehicle stops answering at item 12 of 40: with --link-timeout 0.6 the upload ends after
    0.6 s of silence (the default limit is 3 s), naming how long the vehicle was silent."""
    sim = start_sim()
    sim.sim_drop_link_after_item = 12
    r = rig("mission", "upload", str(GRASS), "--connect", f"udpout:127.0.0.1:{sim.port}", "--item-timeout", "0.05",
            "--retries", "1000", "--link-timeout", "0.6")
    assert r.exit_code == 2, r.output
    silent_s = float(r.output.split("no message from it for ")[1].split(" s")[0])
    assert 0.6 <= silent_s < 3.0, r.output
