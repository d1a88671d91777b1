"""QGroundControl .plan, QGC WPL 110 and KML: what is written, what is read back, what is refused;
and MAVSDK's own .plan importer (an independent implementation) against the items rig uploads."""

import json
import math
import time
from importlib import resources

import numpy as np
import pytest

from missions import items as it
from missions.convert import import_mission
from missions.errors import MissionFileError, PlanningError
from missions.kml import parse_kml_polygon
from missions.mission_file import load_mission
from missions.planner import plan_mission
from missions.qgc_plan import parse_plan, plan_document, plan_json
from missions.wpl import parse_wpl, wpl_text
from rig.core.atomic import atomic_write_text

GRASS = resources.files("missions").joinpath("grass.yaml")


@pytest.fixture(scope="module")
def grass_plan():
    return plan_mission(load_mission(GRASS))


def same_item(a, b):
    """Field by field equality of two MissionItems, NaN (yaw "unchanged") equal to NaN."""
    for name in ("seq", "command", "frame", "current", "autocontinue", "param1", "param2", "param3", "param4",
                 "x", "y", "z", "mission_type"):
        va, vb = getattr(a, name), getattr(b, name)
        if not (va == vb or (isinstance(va, float) and isinstance(vb, float) and math.isnan(va) and math.isnan(vb))):
            return False
    return True


def test_plan_document_is_shaped_as_qgroundcontrol_saves_it(grass_plan):
    doc = plan_document(grass_plan)
    assert (doc["fileType"], doc["version"], doc["groundStation"]) == ("Plan", 1, "QGroundControl")
    mission = doc["mission"]
    assert (mission["version"], mission["firmwareType"], mission["vehicleType"], mission["hoverSpeed"]) == (2, 3, 2, 0.5)
    assert mission["plannedHomePosition"] == [1.3482638, 103.6830641, 15.0]
    kinds = [(i["type"], i.get("command", i.get("complexItemType"))) for i in mission["items"]]
    assert kinds == [("SimpleItem", 22), ("SimpleItem", 178), ("ComplexItem", "survey"), ("SimpleItem", 20)]
    survey = mission["items"][2]
    assert (survey["version"], survey["angle"], survey["entryLocation"], len(survey["polygon"])) == (5, 1.0, 0, 4)
    tsci = survey["TransectStyleComplexItem"]
    assert (tsci["version"], tsci["TurnAroundDistance"], tsci["CameraShots"], tsci["CameraTriggerInTurnAround"]) == (2, 1.0, 193, False)
    calc = tsci["CameraCalc"]
    assert calc == {"AdjustedFootprintFrontal": 0.5, "AdjustedFootprintSide": 3.0, "CameraName": "Manual (no camera specs)",
                    "DistanceMode": 1, "DistanceToSurface": 3.0, "version": 2}
    assert len(tsci["Items"]) == 48 and len(tsci["VisualTransectPoints"]) == 32
    first = tsci["Items"][0]
    assert (first["command"], first["frame"], first["doJumpId"], first["params"][3]) == (16, 3, 3, None)
    assert [i["doJumpId"] for i in tsci["Items"]] == list(range(3, 51))
    assert len(doc["geoFence"]["polygons"][0]["polygon"]) == 4 and doc["rallyPoints"] == {"points": [], "version": 2}
    json.loads(plan_json(grass_plan))  # no NaN literals


def test_plan_round_trip_gives_the_same_mission(tmp_path, grass_plan):
    p = tmp_path / "grass.plan"
    atomic_write_text(p, plan_json(grass_plan))
    imported = import_mission(p)
    assert imported.skipped == ()
    out = tmp_path / "back.yaml"
    atomic_write_text(out, imported.yaml_text)
    again = plan_mission(load_mission(out))
    assert len(again.items) == len(grass_plan.items)
    assert all(same_item(a, b) for a, b in zip(again.items, grass_plan.items))


def test_wpl_round_trip_is_bit_exact(grass_plan):
    text = wpl_text(grass_plan.items)
    assert text.splitlines()[0] == "QGC WPL 110"
    assert text.splitlines()[2].split("\t")[:4] == ["1", "1", "3", "22"]
    back = parse_wpl(text, "x.waypoints")
    assert len(back) == len(grass_plan.items) and all(same_item(a, b) for a, b in zip(back, grass_plan.items))


def test_unsupported_items_are_named_not_dropped(tmp_path, grass_plan):
    doc = plan_document(grass_plan)
    jump = {"autoContinue": True, "command": 177, "doJumpId": 60, "frame": 2, "params": [1, 2, 0, 0, 0, 0, 0], "type": "SimpleItem"}
    doc["mission"]["items"].insert(3, jump)
    doc["mission"]["items"].insert(1, {"type": "ComplexItem", "complexItemType": "CorridorScan", "version": 3})
    p = tmp_path / "odd.plan"
    p.write_text(json.dumps(doc))
    with pytest.raises(MissionFileError, match=r"(?s)2 item\(s\) have no place.*mission.items\[1\]: complex item 'CorridorScan'.*"
                                               r"mission.items\[4\]: MAV_CMD_DO_JUMP \(177\)"):
        import_mission(p)
    result = import_mission(p, skip_unsupported=True)
    assert len(result.skipped) == 2 and "MAV_CMD_DO_JUMP" in result.yaml_text.splitlines()[2 + 1]


@pytest.mark.parametrize("path, value, message", [
    (("version",), 2, r"<top level>.version: .plan file version 2 is not supported \(this rig reads 1\)"),
    (("mission", "version"), 1, r"mission.version: mission version 1 is not supported"),
    (("mission", "items", 2, "version"), 3, r"mission.items\[2\].version: Survey complex item version 3 is not supported \(this rig reads 4, 5\)"),
    (("mission", "items", 2, "TransectStyleComplexItem", "CameraCalc", "version"), 7, r"mission.items\[2\].TransectStyleComplexItem.CameraCalc.version: CameraCalc version 7"),
    (("fileType",), "Fence", r"fileType: expected 'Plan', got 'Fence'"),
])
def test_wrong_versions_are_refused(grass_plan, path, value, message):
    doc = plan_document(grass_plan)
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(MissionFileError, match=r"g\.plan: " + message):
        parse_plan(json.dumps(doc), "g.plan")


def test_wpl_header_and_field_errors():
    with pytest.raises(MissionFileError, match=r"w.txt: line 1: unsupported waypoint file version 'QGC WPL 100'"):
        parse_wpl("QGC WPL 100\n", "w.txt")
    with pytest.raises(MissionFileError, match=r"w.txt: line 2: expected 12 fields"):
        parse_wpl("QGC WPL 110\n0\t0\t0\t16\t0\n", "w.txt")


WPL_WAYPOINT = "1\t0\t3\t16\t0\t0\t0\tnan\t{lat}\t{lon}\t{alt}\t1\n"


@pytest.mark.parametrize("lat, lon, alt, message", [
    ("nan", "103.68", "3", r"line 3: latitude nan / longitude 103.68 out of range"),
    ("inf", "103.68", "3", r"line 3: latitude inf / longitude 103.68 out of range"),
    ("200", "103.68", "3", r"line 3: latitude 200.0 / longitude 103.68 out of range"),
    ("1.35", "-181", "3", r"line 3: latitude 1.35 / longitude -181.0 out of range"),
    ("1.35", "103.68", "nan", r"line 3: altitude nan of navigation command 16 must be a finite number"),
])
def test_wpl_positions_that_cannot_be_flown_are_refused_by_line(lat, lon, alt, message):
    home = "0\t1\t0\t16\t0\t0\t0\t0\t1.348\t103.683\t15\t1\n"
    with pytest.raises(MissionFileError, match=r"w.txt: " + message):
        parse_wpl("QGC WPL 110\n" + home + WPL_WAYPOINT.format(lat=lat, lon=lon, alt=alt), "w.txt")
    assert parse_wpl("QGC WPL 110\n" + home + WPL_WAYPOINT.format(lat=1.35, lon=103.68, alt=3), "w.txt")[1].z == 3.0


def test_plan_values_json_has_not_and_malformed_sections_are_errors(grass_plan):
    text = plan_json(grass_plan)
    doc = json.loads(text)
    waypoint = next(k for k, item in enumerate(doc["mission"]["items"]) if item["type"] == "SimpleItem" and item["frame"] != 2)
    cases = []
    d = json.loads(text); d["mission"]["items"][waypoint]["params"][0] = 1e400  # json.dumps writes Infinity
    cases.append((json.dumps(d), r"not a JSON .plan file: Infinity is not a JSON number"))
    d = json.loads(text); d["mission"]["items"][waypoint]["params"][4] = 1e30
    cases.append((json.dumps(d), rf"mission.items\[{waypoint}\].params: latitude 1e\+30 / longitude .* out of range"))
    d = json.loads(text); d["geoFence"]["polygons"] = [[1, 2, 3]]
    cases.append((json.dumps(d), r"geoFence.polygons\[0\]: expected a polygon object, got \[1, 2, 3\]"))
    d = json.loads(text); d["geoFence"]["polygons"] = [{"inclusion": True, "polygon": [[1, 2, 3]], "version": 1}]
    cases.append((json.dumps(d), r"geoFence.polygons\[0\].polygon: expected \[lat, lon\] pairs"))
    d = json.loads(text); d["mission"]["items"][waypoint]["command"] = "x"
    cases.append((json.dumps(d), rf"mission.items\[{waypoint}\].command: expected int, got 'x'$"))  # prefixed once
    d = json.loads(text); d["geoFence"]["circles"] = 5
    cases.append((json.dumps(d), r"geoFence.circles: expected list, got 5"))
    d = json.loads(text); d["rallyPoints"]["points"] = 5
    cases.append((json.dumps(d), r"rallyPoints.points: expected list, got 5"))
    for bad, message in cases:
        with pytest.raises(MissionFileError, match=r"g\.plan: " + message):
            parse_plan(bad, "g.plan")


def test_a_trigger_distance_that_would_fill_the_memory_is_refused(tmp_path):
    text = GRASS.read_text().replace("trigger_distance_m: 0.5", "trigger_distance_m: 0.00001")
    atomic_write_text(tmp_path / "m.yaml", text)
    with pytest.raises(PlanningError, match=r"a trigger distance of 1e-05 m fires the camera more than 1000000 times"):
        plan_mission(load_mission(tmp_path / "m.yaml"))


def test_kml_import_takes_the_template_parameters(tmp_path):
    kml = tmp_path / "f.kml"
    kml.write_text('<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><Polygon><outerBoundaryIs><LinearRing><coordinates>'
                   "103.68310,1.34830 103.68330,1.34831 103.68329,1.34843 103.68309,1.34842 103.68310,1.34830"
                   "</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark></kml>")
    with pytest.raises(MissionFileError, match="give --template"):
        import_mission(kml)
    result = import_mission(kml, template=GRASS)
    assert result.spec.polygon_latlon == ((1.3483, 103.6831), (1.34831, 103.6833), (1.34843, 103.68329), (1.34842, 103.68309))
    assert (result.spec.spacing_m, result.spec.altitude_m) == (3.0, 3.0)
    # a field in Germany with the Singapore template's home: a 13 000 km survey was imported with exit 0
    far = tmp_path / "far.kml"
    far.write_text(kml.read_text().replace("103.683", "8.683").replace("1.348", "50.348"))
    with pytest.raises(MissionFileError, match=r"far.kml: the polygon is \d+\.\d km from the home_latlon \[1.3482638, "
                                               r"103.6830641\] of the template .*grass.yaml \(more than 10 km\)"):
        import_mission(far, template=GRASS)
    homeless = tmp_path / "homeless.yaml"  # home is then the polygon's first vertex: nothing to measure
    homeless.write_text("\n".join(ln for ln in GRASS.read_text().splitlines() if not ln.startswith("home_latlon")))
    assert import_mission(far, template=homeless).spec.home_latlon is None


@pytest.mark.parametrize("token", ["nan,1.348", "103.68,inf", "200,1.348", "103.68,-91"])
def test_kml_coordinates_out_of_range_are_refused_by_index(token):
    ring = f"103.68310,1.34830 {token} 103.68329,1.34843 103.68309,1.34842"
    text = (f'<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><Polygon><outerBoundaryIs><LinearRing>'
            f"<coordinates>{ring}</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark></kml>")
    with pytest.raises(MissionFileError, match=rf"f.kml: polygon coordinate 1 \({token}\) is out of range"):
        parse_kml_polygon(text, "f.kml")


def mavsdk_ardupilot_system():
    """A MAVSDK (4.x native binding) System that believes it talks to ArduPilot: a raw:// connection
    fed one ArduPilot heartbeat packed by pymavlink, so no socket or server is needed."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = mav.heartbeat_encode(common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                     common.MAV_STATE_STANDBY).pack(mav)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection("raw://")
    sdk.subscribe_raw_bytes_to_be_sent(lambda data: None)
    for _ in range(3):
        sdk.pass_received_raw_bytes(heartbeat)
        time.sleep(0.05)
    system = sdk.first_autopilot(5.0)
    assert system is not None and int(system.autopilot_type()) == 2  # Autopilot.ARDUPILOT
    return sdk, system


def test_mavsdk_imports_the_exported_plan_into_the_uploaded_items(tmp_path, grass_plan):
    from mavsdk.plugins.mission_raw import MissionRaw

    p = tmp_path / "grass.plan"
    atomic_write_text(p, plan_json(grass_plan))
    sdk, system = mavsdk_ardupilot_system()
    try:
        data = MissionRaw(system).import_qgroundcontrol_mission(str(p))
    finally:
        sdk.destroy()
    theirs, ours = data.mission_items, grass_plan.items
    assert len(theirs) == len(ours) == 52
    int_frame = {it.MAV_FRAME_GLOBAL_RELATIVE_ALT: it.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, it.MAV_FRAME_GLOBAL: it.MAV_FRAME_GLOBAL_INT}
    for t, o in zip(theirs, ours):
        # The .plan carries QGroundControl's frame numbers (3); the upload uses MISSION_ITEM_INT's (6).
        assert (t.seq, t.command, int_frame.get(t.frame, t.frame), t.current, t.autocontinue, t.x, t.y, t.mission_type) == \
               (o.seq, o.command, o.frame, o.current, o.autocontinue, o.x, o.y, o.mission_type), (t, o)
        ours_f32 = np.float32([o.param1, o.param2, o.param3, o.param4, o.z])  # MISSION_ITEM_INT's float fields
        np.testing.assert_array_equal(np.float32([t.param1, t.param2, t.param3, t.param4, t.z]), ours_f32)
    fence = data.geofence_items
    assert [(f.command, f.x, f.y, f.param1, f.current) for f in fence] == \
           [(f.command, f.x, f.y, f.param1, f.current) for f in grass_plan.fence_items]


def test_camera_survey_with_waypoints_and_landing_round_trips(tmp_path):
    text = GRASS.read_text().replace("spacing_m: 3.0              # between transects\n", "").replace(
        "trigger_distance_m: 0.5     # a photo every 0.5 m along each transect\n",
        "camera: {sensor_width_mm: 13.2, sensor_height_mm: 8.8, focal_length_mm: 8.8, image_width_px: 5472, image_height_px: 3648}\n"
        "front_overlap: 0.8\nside_overlap: 0.7\nwaypoints:\n  - {latlon: [1.3483100, 103.6830800], altitude_m: 4.0}\n",
    ).replace("return_mode: rtl ", "return_mode: land")
    src = tmp_path / "cam.yaml"
    src.write_text(text)
    plan = plan_mission(load_mission(src))
    assert plan.items[3].command == it.MAV_CMD_NAV_WAYPOINT and plan.items[3].z == 4.0
    assert plan.items[-1].command == it.MAV_CMD_NAV_LAND
    calc = plan_document(plan)["mission"]["items"][3]["TransectStyleComplexItem"]["CameraCalc"]
    assert (calc["CameraName"], calc["FrontalOverlap"], calc["SideOverlap"], calc["ValueSetIsDistance"]) == ("Custom Camera", 80.0, 70.0, True)
    assert calc["AdjustedFootprintSide"] == pytest.approx(1.35) and calc["ImageDensity"] == pytest.approx(0.0822368, rel=1e-6)
    p = tmp_path / "cam.plan"
    atomic_write_text(p, plan_json(plan))
    imported = import_mission(p)
    assert imported.spec.camera.focal_length_mm == 8.8 and imported.spec.front_overlap == pytest.approx(0.8)
    assert imported.spec.return_mode == "land" and imported.spec.waypoints[0].altitude_m == 4.0
    out = tmp_path / "back.yaml"
    atomic_write_text(out, imported.yaml_text)
    again = plan_mission(load_mission(out))
    assert len(again.items) == len(plan.items) and all(same_item(a, b) for a, b in zip(again.items, plan.items))


def test_waypoint_file_without_a_speed_needs_one(tmp_path):
    wpl = tmp_path / "wp.waypoints"
    wpl.write_text("QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t1.3482638\t103.6830641\t15.0\t1\n"
                   "1\t0\t3\t22\t0\t0\t0\t0\t1.3482638\t103.6830641\t5.0\t1\n"
                   "2\t0\t3\t16\t0\t0\t0\t0\t1.3483000\t103.6831000\t5.0\t1\n"
                   "3\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1\n")
    with pytest.raises(MissionFileError, match="give --speed-m-s"):
        import_mission(wpl)
    result = import_mission(wpl, speed_m_s=2.0)
    assert (result.spec.speed_m_s, result.spec.takeoff_altitude_m, result.spec.return_mode) == (2.0, 5.0, "rtl")
    assert result.spec.waypoints[0].latlon == (1.3483, 103.6831) and result.spec.polygon_latlon is None


def test_import_checks_the_stored_survey_items_against_the_regenerated_grid(tmp_path):
    text = GRASS.read_text().replace("photos_in_turnarounds: false", "photos_in_turnarounds: false\nqgc_sweep: diagonal")
    src = tmp_path / "diag.yaml"
    src.write_text(text)
    diagonal = plan_mission(load_mission(src))
    p = tmp_path / "diag.plan"
    atomic_write_text(p, plan_json(diagonal))
    result = import_mission(p)  # the stored items are only the diagonal sweep's grid: it is picked
    assert result.spec.qgc_sweep == "diagonal" and result.notes == ()
    doc = plan_document(diagonal)
    moved = doc["mission"]["items"][2]["TransectStyleComplexItem"]["Items"][1]
    moved["params"][4] += 1e-5  # ~1.1 m north
    p.write_text(json.dumps(doc))
    result = import_mission(p)
    assert len(result.notes) == 1 and "differ by up to 1.1" in result.notes[0] and "rig flies the regenerated grid" in result.notes[0]
    assert "Note: the file's stored survey items" in result.yaml_text
