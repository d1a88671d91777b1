"""`FlightConfig.enforce_fence` and `rig mission fly`'s default: a geofence the vehicle keeps but
does not act on (ArduPilot's FENCE_ENABLE 0, its default) is enabled for the flight with
MAV_CMD_DO_FENCE_ENABLE before arming, and rig does not take off when the vehicle still reports it
disabled; the simulated vehicle's own fence check (`missions.sim_fence`) is the judge."""

from __future__ import annotations

import pytest
from click.testing import CliRunner
from mission_testkit import FAST, fence_items, survey_items

from missions.flight import FenceNotEnforced, FlightConfig, fly
from missions.link import MavLink
from missions.session import put_fence, upload
from missions.sim_autopilot import MODE_RTL, SimVehicleParams
from missions.transfer import TransferConfig
from test_flight import FENCED_FIELD, GRASS

PARAMS = SimVehicleParams()


def _upload(link) -> None:
    upload(link, survey_items(PARAMS, [(1.0, 1.0), (12.0, 1.0)]), TransferConfig(**FAST))
    put_fence(link, fence_items(PARAMS, FENCED_FIELD), TransferConfig(**FAST))


def test_a_fence_the_vehicle_does_not_enforce_is_enabled_for_the_flight_and_acts(start_sim):
    sim = start_sim(time_scale=40.0)  # FENCE_ENABLE 0, ArduCopter's default
    assert not sim.fence.enabled
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        _upload(link)

        def gust(event: str, value: int) -> None:
            if event == "photo" and value == 5:
                sim.sim_gust(0.0, 3.0, 3.0)

        log = fly(link, FlightConfig(enforce_fence=True), progress=gust)
    (breach,) = log.fence_breaches
    assert breach.modes == ("RTL",) and log.ended_with == "fence breach, RTL"
    assert sim.fence.enabled and sim.fence.params["FENCE_ENABLE"] == 0  # enabled for the flight, not stored
    _, mode, _ = sim.sim_truth()
    assert mode == MODE_RTL and not sim.autopilot.armed


def test_a_report_only_fence_is_refused_before_arming(start_sim):
    sim = start_sim(time_scale=40.0, parameters={"FENCE_ACTION": 0})  # enabled, but it only reports a breach
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        _upload(link)
        with pytest.raises(FenceNotEnforced, match=r"not flying: the vehicle holds the uploaded geofence but does not "
                                                    r"enforce it, and enabling it failed: SYS_STATUS still reports it "
                                                    r"disabled .* or fly it as it is with --fence-as-is"):
            fly(link, FlightConfig(enforce_fence=True))
    assert not sim.autopilot.armed and sim.sim_truth()[2][2] == pytest.approx(0.0, abs=1e-6)


def test_rig_mission_fly_does_not_take_off_without_an_enforced_fence(start_sim, tmp_path):
    from rig.cli import main

    card = tmp_path / "card"
    card.mkdir()
    sim = start_sim(time_scale=40.0, photo_dir=card, parameters={"FENCE_ACTION": 0},
                    params=_grass_home())
    args = ["mission", "fly", str(GRASS), "--connect", f"udpout:127.0.0.1:{sim.port}", "--out", str(tmp_path / "stack"),
            "--photos", str(card), "--item-timeout", "0.1"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "not flying: the vehicle holds the uploaded geofence" in result.output
    assert not sim.autopilot.armed and not (tmp_path / "stack").exists()


def _grass_home() -> SimVehicleParams:
    from missions.mission_file import load_mission
    from missions.planner import plan_mission

    mission = plan_mission(load_mission(GRASS)).mission
    lat, lon = mission.home_latlon
    return SimVehicleParams(home_lat_deg=lat, home_lon_deg=lon, home_alt_msl_m=mission.home_altitude_amsl_m)
