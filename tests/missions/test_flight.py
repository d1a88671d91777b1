"""A simulated flight end to end: upload, fly, CAMERA_FEEDBACK for every shot, photos of the grass
field, and the geotagged stack, whose tags are checked against the sim's hidden truth (the true
exposure positions), not against what the tags were computed from."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import piexif
import pymap3d
import pytest
from click.testing import CliRunner
from mission_testkit import FAST, fence_items, survey_items

from capture.stack import read_stack
from missions.flight import FlightConfig, fly
from missions.geotag import write_geotagged_stack
from missions.link import MavLink
from missions.session import put_fence, upload
from missions.sim_autopilot import MODE_AUTO, MODE_RTL, SimVehicleParams
from missions.sim_field import make_grass_field
from missions.sim_vehicle import LinkFaults
from missions.transfer import TransferConfig

PARAMS = SimVehicleParams()
GRASS = Path(__file__).resolve().parents[2] / "missions" / "grass.yaml"


def tag_errors_m(stack, shots, params: SimVehicleParams) -> dict[int, float]:
    """Per photo: distance between its tag (lat/lon/alt, through ENU at the TRUE home) and the truth."""
    truth = {s.img_idx: s.position_enu_m for s in shots}
    out = {}
    for image in stack.images:
        g, idx = image.record["gps"], image.record["camera_feedback"]["img_idx"]
        e, n, u = pymap3d.geodetic2enu(g["lat_deg"], g["lon_deg"], g["alt_msl_m"], params.home_lat_deg,
                                       params.home_lon_deg, params.home_alt_msl_m)
        out[idx] = float(np.linalg.norm(np.array([e, n, u]) - truth[idx]))
    return out


def exif_latlon(path: Path) -> tuple[float, float]:
    gps = piexif.load(str(path))["GPS"]

    def deg(v):
        return sum(num / den / 60 ** k for k, (num, den) in enumerate(v))

    return deg(gps[piexif.GPSIFD.GPSLatitude]), deg(gps[piexif.GPSIFD.GPSLongitude])


def test_flight_yields_a_geotagged_stack(start_sim, tmp_path):
    field = make_grass_field((-3.0, -3.0, 9.0, 7.0), np.random.default_rng(3))
    assert 0.0 < field.cut_fraction < 1.0
    card = tmp_path / "card"
    card.mkdir()
    sim = start_sim(time_scale=100.0, field=field, photo_dir=card)
    items = survey_items(PARAMS, [(1.0, 1.0), (6.0, 1.0), (6.0, 4.0)])
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        upload(link, items, TransferConfig(**FAST))
        events = []
        log = fly(link, progress=lambda e, v: events.append((e, v)))
    shots = sim.sim_shots
    assert len(shots) == 17 and len(log.feedback) == 17            # 8 m at 0.5 m, plus the shot at the start
    assert sorted(p.name for p in card.iterdir()) == [f"IMG_{i:04d}.JPG" for i in range(1, 18)]
    assert log.ended_with == "rtl" and ("reached", 5) in events and log.gps_accuracy_m == (0.02, 0.03)
    assert log.camera is not None and log.camera.width_px == 640

    matching = write_geotagged_stack(tmp_path / "stack", log, sorted(card.iterdir()), "t-flight")
    assert len(matching.matches) == 17 and all(m.by == "index" for m in matching.matches)
    stack = read_stack(tmp_path / "stack")
    assert stack.complete and len(stack.images) == 17
    errors = tag_errors_m(stack, shots, PARAMS)
    assert max(errors.values()) < 0.1 and len(errors) == 17
    assert min(errors.values()) > 0.001  # the sim's bias/noise/latency are real: tags are not the truth
    assert stack.manifest["pose_prior_sigmas"] == {"position_m": 0.03, "rotation_deg": 2.0}
    assert stack.manifest["camera"]["K"][0][0] == pytest.approx(3.6 / 5.04 * 640, rel=1e-6)
    # world_T_cam in ENU at the vehicle's home: camera looks down, its centre at the tag
    first = stack.images[0]
    assert first.world_T_cam[:3, 2] == pytest.approx([0, 0, -1], abs=1e-9)
    assert first.world_T_cam[2, 3] == pytest.approx(3.0, abs=0.1)
    lat, lon = exif_latlon(stack.image_path(first))
    assert lat == pytest.approx(first.record["gps"]["lat_deg"], abs=1e-8)
    assert lon == pytest.approx(first.record["gps"]["lon_deg"], abs=1e-8)
    geo = (tmp_path / "stack" / "geo.txt").read_text().splitlines()
    assert geo[0] == "EPSG:4326" and len(geo) == 18
    name, x, y, z = geo[1].split()
    assert name == "0000.jpg" and float(x) == pytest.approx(lon, abs=1e-8) and float(y) == pytest.approx(lat, abs=1e-8)


def test_photos_without_numbers_match_by_time(start_sim, tmp_path):
    """A camera that names its files by time: the feedback is matched by EXIF capture time, the
    camera clock's offset (hidden in the sim) estimated from the data."""
    field = make_grass_field((-2.0, -2.0, 6.0, 4.0), np.random.default_rng(4))
    card = tmp_path / "card"
    card.mkdir()
    sim = start_sim(time_scale=100.0, field=field, photo_dir=card)
    items = survey_items(PARAMS, [(1.0, 1.0), (4.0, 1.0)])
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        upload(link, items, TransferConfig(**FAST))
        log = fly(link)
    renamed = []
    for k, photo in enumerate(sorted(card.iterdir())):
        target = card / f"DCIM-{'abcdefghijklmnop'[k]}.jpg"
        photo.rename(target)
        renamed.append(target)
    matching = write_geotagged_stack(tmp_path / "stack", log, renamed, "t-time")
    assert len(matching.matches) == len(log.feedback) == len(renamed) >= 6
    assert all(m.by == "time" for m in matching.matches)
    stack = read_stack(tmp_path / "stack")
    assert stack.complete
    assert [im.record["source_file"] for im in stack.images] == [p.name for p in renamed]
    assert max(tag_errors_m(stack, sim.sim_shots, PARAMS).values()) < 0.1


def test_missing_photo_leaves_the_stack_incomplete(tmp_path, start_sim):
    field = make_grass_field((-2.0, -2.0, 6.0, 4.0), np.random.default_rng(5))
    card = tmp_path / "card"
    card.mkdir()
    sim = start_sim(time_scale=100.0, field=field, photo_dir=card)
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        upload(link, survey_items(PARAMS, [(1.0, 1.0), (4.0, 1.0)]), TransferConfig(**FAST))
        log = fly(link)
    (card / "IMG_0003.JPG").unlink()
    old = card / "old"  # a photo from an earlier flight, numbered like this flight's image 5
    old.mkdir()
    stale = piexif.load(str(card / "IMG_0005.JPG"))
    stale["Exif"][piexif.ExifIFD.DateTimeOriginal] = b"2026:01:02 10:00:00"
    (card / "IMG_0005.JPG").rename(old / "IMG_0005.JPG")
    piexif.insert(piexif.dump(stale), str(card / "IMG_0001.JPG"), str(old / "stale.jpg"))
    (old / "stale.jpg").rename(card / "IMG_0005.JPG")
    matching = write_geotagged_stack(tmp_path / "stack", log, sorted(card.glob("*.JPG")), "t-missing")
    assert [f.img_idx for f in matching.feedback_without_photo] == [3, 5]
    assert [p.name for p in matching.photos_without_feedback] == ["IMG_0005.JPG"]
    stack = read_stack(tmp_path / "stack")
    assert not stack.complete and "image 3, 5" in stack.manifest["incomplete_reason"]
    assert "IMG_0005.JPG" in stack.manifest["incomplete_reason"]


def _fly_grass_cli(start_sim, tmp_path, parameters=None, during=None):
    """`rig mission fly grass.yaml` against the simulated vehicle: (click result, plan, sim, params).
    `parameters`: the vehicle's starting parameters; `during(sim)` runs in a thread meanwhile."""
    from missions.mission_file import load_mission
    from missions.planner import plan_mission
    from rig.cli import main

    plan = plan_mission(load_mission(GRASS))
    lat, lon = plan.mission.home_latlon
    params = SimVehicleParams(home_lat_deg=lat, home_lon_deg=lon, home_alt_msl_m=plan.mission.home_altitude_amsl_m)
    p = plan.path_enu_m
    field = make_grass_field((p[:, 0].min() - 3, p[:, 1].min() - 3, p[:, 0].max() + 3, p[:, 1].max() + 3),
                             np.random.default_rng(6))
    card = tmp_path / "card"
    card.mkdir()
    sim = start_sim(params=params, time_scale=200.0, field=field, photo_dir=card, parameters=parameters)
    if during is not None:
        threading.Thread(target=during, args=(sim,), daemon=True).start()
    result = CliRunner().invoke(main, ["mission", "fly", str(GRASS), "--connect", f"udpout:127.0.0.1:{sim.port}",
                                       "--out", str(tmp_path / "stack"), "--photos", str(card),
                                       "--item-timeout", "0.1"], catch_exceptions=False)
    return result, plan, sim, params


@pytest.mark.slow
def test_rig_mission_fly_grass(start_sim, tmp_path):
    """`rig mission fly grass.yaml --out STACK`: one photo per planned trigger, each within 0.1 m."""
    result, plan, sim, params = _fly_grass_cli(start_sim, tmp_path)
    lat, lon = plan.mission.home_latlon
    assert result.exit_code == 0, result.output
    assert f"next: rig reconstruct {tmp_path / 'stack'}" in result.output
    stack = read_stack(tmp_path / "stack")
    assert stack.complete and len(stack.images) == len(sim.sim_shots)
    assert abs(len(stack.images) - plan.photo_count) <= len(plan.transects)  # trigger-by-distance vs QGC's count
    assert max(tag_errors_m(stack, sim.sim_shots, params).values()) < 0.1
    manifest = json.loads((tmp_path / "stack" / "manifest.json").read_text())
    assert manifest["geo"]["home_lat_deg"] == pytest.approx(lat, abs=1e-7)


@pytest.mark.slow
def test_rig_mission_fly_with_a_photo_missing_exits_partial(start_sim, tmp_path, monkeypatch):
    """A card that lost one photo: the stack is written, exit status 3 names the trigger."""
    import missions.flight

    real_fly = missions.flight.fly

    def fly_then_lose_a_photo(*args, **kwargs):
        log = real_fly(*args, **kwargs)
        sorted((tmp_path / "card").iterdir())[2].unlink()
        return log

    monkeypatch.setattr(missions.flight, "fly", fly_then_lose_a_photo)
    result, *_ = _fly_grass_cli(start_sim, tmp_path)
    assert result.exit_code == 3, result.output
    assert f"rig: partial: stack {tmp_path / 'stack'} is incomplete: 0 photos without feedback, 1 triggers without a photo" \
        in result.output
    assert "  trigger image " in result.output and ": no photo on the card" in result.output


@pytest.mark.slow
def test_rig_mission_fly_reports_a_geofence_breach_and_keeps_the_photos(start_sim, tmp_path):
    """`rig mission fly grass.yaml` with the vehicle's fence enforced and a gust out of it after the
    fifth photo: exit status 3, the breach named (fence, place, RTL), the stack incomplete."""
    def gust_after_five(sim) -> None:
        while len(sim.sim_shots) < 5:
            time.sleep(0.001)
        sim.sim_gust(0.0, 5.0, 6.0)  # 30 m north: the fence is the field grown by 8 m

    result, plan, sim, _ = _fly_grass_cli(start_sim, tmp_path, {"FENCE_ENABLE": 1}, gust_after_five)
    assert result.exit_code == 3, result.output
    stack = read_stack(tmp_path / "stack")
    assert f"rig: partial: stack {tmp_path / 'stack'} is incomplete: the survey was cut short by a geofence breach; " \
           f"its {len(stack.images)} geotagged photos are kept" in result.output
    assert "geofence breach 1 reported by the vehicle: following its response" in result.output
    assert "  geofence breached: Polygon fence at " in result.output
    assert "the vehicle left its mission and switched to RTL" in result.output
    assert "(ended with fence breach, RTL)" in result.output and "next: rig reconstruct" not in result.output
    assert not stack.complete and 5 <= len(stack.images) == len(sim.sim_shots) < plan.photo_count
    assert stack.manifest["incomplete_reason"].startswith("geofence breached: Polygon fence")
    _, mode, landed = sim.sim_truth()
    assert mode == MODE_RTL and np.hypot(*landed[:2]) < 0.05 and not sim.autopilot.armed


def test_link_lost_during_the_flight(start_sim, tmp_path):
    from missions.errors import LinkLost

    sim = start_sim(time_scale=20.0)
    with MavLink(f"udpout:127.0.0.1:{sim.port}", heartbeat_timeout_s=0.6) as link:
        upload(link, survey_items(PARAMS, [(1.0, 1.0), (30.0, 1.0)]), TransferConfig(**FAST))

        def drop(event: str, value: int) -> None:
            if event == "photo" and value == 3:
                sim.sim_link_up = False

        with pytest.raises(LinkLost, match="own failsafe") as err:
            fly(link, progress=drop)
    reported = int(str(err.value).split(" photos reported")[0].rsplit(" ", 1)[1])
    assert reported >= 3 and reported < len(sim.sim_shots) + 1


FENCED_FIELD = [(-3.0, -3.0), (15.0, -3.0), (15.0, 5.0), (-3.0, 5.0)]  # the survey runs along y = 1 m


def _track_truth(sim, stop: threading.Event, track: list) -> None:
    """Sample the sim's true position (and flight mode) until `stop`: the ground side never sees it."""
    while not stop.is_set():
        track.append(sim.sim_truth())
        time.sleep(0.002)


def test_a_gust_out_of_the_geofence_ends_in_rtl_and_rig_reports_it(start_sim, tmp_path):
    """FENCE_ENABLE 1: a gust blows the vehicle out of the uploaded polygon mid-survey; the vehicle
    switches to RTL and lands at home (the sim's truth), rig reports the breach (which fence, where,
    RTL) and the stack keeps the photos taken before, marked incomplete."""
    field = make_grass_field((-3.0, -3.0, 15.0, 5.0), np.random.default_rng(8))
    card = tmp_path / "card"
    card.mkdir()
    sim = start_sim(time_scale=20.0, field=field, photo_dir=card, parameters={"FENCE_ENABLE": 1})
    stop, track = threading.Event(), []
    watcher = threading.Thread(target=_track_truth, args=(sim, stop, track), daemon=True)
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        upload(link, survey_items(PARAMS, [(1.0, 1.0), (12.0, 1.0)]), TransferConfig(**FAST))
        put_fence(link, fence_items(PARAMS, FENCED_FIELD), TransferConfig(**FAST))

        def gust(event: str, value: int) -> None:
            if event == "photo" and value == 5:
                sim.sim_gust(0.0, 3.0, 3.0)  # 9 m north; the fence is 4 m north of the track

        watcher.start()
        try:
            log = fly(link, progress=gust)
        finally:
            stop.set()
            watcher.join()
    modes = [mode for _, mode, _ in track]
    first_rtl = modes.index(MODE_RTL)
    assert set(modes[first_rtl:]) == {MODE_RTL} and modes[first_rtl - 1] == MODE_AUTO
    north_est = [p[1] + PARAMS.gps_bias_enu_m[1] for _, _, p in track]  # what the vehicle fences by
    assert max(north_est[:first_rtl]) < 5.0 + 0.2 and north_est[first_rtl] > 5.0  # its flight took it out
    t_out = max(t for t, _, p in track if p[1] + PARAMS.gps_bias_enu_m[1] > 5.0)
    home_bound = [np.hypot(*p[:2]) for t, mode, p in track[first_rtl:] if p[2] > 1.0 and t > t_out]
    assert home_bound and home_bound[-1] < home_bound[0] - 3.0  # heading home once back inside
    _, mode, landed = sim.sim_truth()
    assert mode == MODE_RTL and np.hypot(*landed[:2]) < 0.05 and landed[2] < 0.01  # landed at home
    assert not sim.autopilot.armed

    (breach,) = log.fence_breaches
    assert breach.fences == "Polygon fence" and breach.modes == ("RTL",) and breach.breach_count == 1
    lat, lon = breach.where.lat_deg, breach.where.lon_deg
    e, n, _ = pymap3d.geodetic2enu(lat, lon, 0.0, PARAMS.home_lat_deg, PARAMS.home_lon_deg, 0.0)
    # where: the vehicle's last reported position when rig heard of it, a point of its true track
    assert min(np.hypot(p[0] - e, p[1] - n) for _, _, p in track[:first_rtl + 1]) < 0.2
    assert log.ended_with == "fence breach, RTL" and "switched to RTL" in log.incomplete_reason
    photos = len(log.feedback)
    assert 5 <= photos < 20 and len(sim.sim_shots) == photos  # 23 planned

    matching = write_geotagged_stack(tmp_path / "stack", log, sorted(card.iterdir()), "t-fence")
    stack = read_stack(tmp_path / "stack")
    assert len(matching.matches) == photos == len(stack.images) and not stack.complete
    assert stack.manifest["status"] == "incomplete"
    assert "geofence breached: Polygon fence" in stack.manifest["incomplete_reason"]
    assert "the survey was cut short" in stack.manifest["incomplete_reason"]


def test_an_unenforced_geofence_is_no_breach(start_sim):
    """FENCE_ENABLE 0 (ArduPilot's default): the vehicle keeps the fence but does not act on it."""
    sim = start_sim(time_scale=40.0)
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        upload(link, survey_items(PARAMS, [(1.0, 1.0), (12.0, 1.0)]), TransferConfig(**FAST))
        put_fence(link, fence_items(PARAMS, FENCED_FIELD), TransferConfig(**FAST))

        def gust(event: str, value: int) -> None:
            if event == "photo" and value == 5:
                sim.sim_gust(0.0, 3.0, 3.0)

        log = fly(link, progress=gust)
    assert log.fence_breaches == () and log.incomplete_reason is None and log.ended_with == "rtl"


def test_a_breach_is_reported_over_a_lossy_link(start_sim):
    """20% of the datagrams lost each way: the breach's first FENCE_STATUS or its STATUSTEXT may be
    lost, the streamed FENCE_STATUS and the heartbeats still tell it (one breach, RTL). Commands are
    resent after 0.05 s: at 20 times real time a MISSION_START resent after a lost ACK would
    otherwise come after the breach and, as on ArduPilot, resume the mission."""
    sim = start_sim(time_scale=20.0, faults=LinkFaults(0.2, 0.2), parameters={"FENCE_ENABLE": 1})
    with MavLink(f"udpout:127.0.0.1:{sim.port}", heartbeat_timeout_s=5.0) as link:
        upload(link, survey_items(PARAMS, [(1.0, 1.0), (12.0, 1.0)]), TransferConfig(**FAST))
        put_fence(link, fence_items(PARAMS, FENCED_FIELD), TransferConfig(**FAST))

        def gust(event: str, value: int) -> None:
            if event == "photo" and value == 8:
                sim.sim_gust(0.0, 3.0, 3.0)

        log = fly(link, FlightConfig(command_timeout_s=0.05), progress=gust)
    (breach,) = log.fence_breaches
    assert breach.modes == ("RTL",) and breach.fences in ("Polygon fence", "boundary fence (polygon or circle)")
    assert log.ended_with == "fence breach, RTL" and sim.fence.breach_count == 1


def test_a_vehicle_outside_its_geofence_will_not_arm_and_says_why(start_sim):
    """Home outside the enforced fence: ArduPilot's pre-arm refusal and its STATUSTEXT reach the user."""
    from missions.flight import VehicleRefused

    sim = start_sim(time_scale=20.0, parameters={"FENCE_ENABLE": 1})
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        upload(link, survey_items(PARAMS, [(4.0, 4.0), (12.0, 4.0)]), TransferConfig(**FAST))
        put_fence(link, fence_items(PARAMS, [(2.0, 2.0), (15.0, 2.0), (15.0, 8.0), (2.0, 8.0)]), TransferConfig(**FAST))
        with pytest.raises(VehicleRefused, match=r"COMPONENT_ARM_DISARM: MAV_RESULT_DENIED \(the vehicle said: "
                                                 r"Arm: Vehicle breaching Polygon fence\)"):
            fly(link)
    assert not sim.autopilot.armed
