"""QGroundControl `.plan` files: a planned mission written the way QGroundControl saves one (the
survey as a "survey" ComplexItem with its polygon, CameraCalc and generated Items, so QGroundControl
re-opens and edits it), and .plan files read back into mission-file keys.

Versions written and read, as in QGroundControl's source: plan 1, mission 2, Survey 5 (4 read),
TransectStyleComplexItem 2 (1 read), CameraCalc 2 (1 read), geoFence 2, rallyPoints 2. Frames are
QGroundControl's non-INT ones (3 relative, 0 absolute, 2 mission): MAVLink's *_INT frame numbers of
the uploaded items map onto them one to one. NaN params are JSON null.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from missions import items as it
from missions.camera_calc import coverage
from missions.errors import MissionFileError
from missions.files import read_text
from missions.item_import import ImportedMission
from missions.items import MissionItem
from missions.mission_file import ENTRY_LOCATIONS
from missions.planner import MissionPlan
from rig.core.jsonfile import is_one_of

PLAN_VERSION, MISSION_VERSION, SURVEY_VERSION, TRANSECT_VERSION, CAMERA_CALC_VERSION = 1, 2, 5, 2, 2
FENCE_VERSION, RALLY_VERSION = 2, 2
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_QUADROTOR = 3, 2
ALTITUDE_MODE_RELATIVE = 1  # QGroundControlQmlGlobal::AltitudeModeRelative
MANUAL_CAMERA, CUSTOM_CAMERA = "Manual (no camera specs)", "Custom Camera"
_TO_PLAN_FRAME = {it.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: it.MAV_FRAME_GLOBAL_RELATIVE_ALT, it.MAV_FRAME_GLOBAL_INT: it.MAV_FRAME_GLOBAL}
FROM_PLAN_FRAME = {v: k for k, v in _TO_PLAN_FRAME.items()}


def _num(v: float) -> float | None:
    return None if isinstance(v, float) and math.isnan(v) else v


def _item_json(item: MissionItem, simple: bool) -> dict[str, Any]:
    """MissionItem::save (plus SimpleMissionItem's altitude keys for top-level position items)."""
    frame = _TO_PLAN_FRAME.get(item.frame, item.frame)
    has_position = item.frame != it.MAV_FRAME_MISSION
    lat, lon = (item.lat_deg, item.lon_deg) if has_position else (0, 0)
    out: dict[str, Any] = {}
    if simple and has_position:
        out.update({"AMSLAltAboveTerrain": None, "Altitude": item.z, "AltitudeMode": ALTITUDE_MODE_RELATIVE})
    out.update({
        "autoContinue": bool(item.autocontinue), "command": item.command, "doJumpId": item.seq, "frame": frame,
        "params": [_num(item.param1), _num(item.param2), _num(item.param3), _num(item.param4), lat, lon, _num(item.z)],
        "type": "SimpleItem",
    })
    return out


def _camera_calc(plan: MissionPlan) -> dict[str, Any]:
    s = plan.mission.survey
    calc: dict[str, Any] = {
        "AdjustedFootprintFrontal": s.trigger_distance_m, "AdjustedFootprintSide": s.spacing_m,
        "CameraName": MANUAL_CAMERA if s.camera is None else CUSTOM_CAMERA,
        "DistanceMode": ALTITUDE_MODE_RELATIVE, "DistanceToSurface": s.altitude_m, "version": CAMERA_CALC_VERSION,
    }
    if s.camera is not None:
        c = s.camera
        cov = coverage(c, s.altitude_m, s.front_overlap, s.side_overlap)
        calc.update({
            "FixedOrientation": False, "FocalLength": c.focal_length_mm, "FrontalOverlap": s.front_overlap * 100.0,
            "ImageDensity": cov.gsd_cm_px, "ImageHeight": c.image_height_px, "ImageWidth": c.image_width_px,
            "Landscape": c.landscape, "MinTriggerInterval": 0, "SensorHeight": c.sensor_height_mm,
            "SensorWidth": c.sensor_width_mm, "SideOverlap": s.side_overlap * 100.0, "ValueSetIsDistance": True,
        })
    return calc


def _survey_json(plan: MissionPlan) -> dict[str, Any]:
    s = plan.mission.survey
    survey_items = plan.items[plan.survey_slice]
    visual = [[i.lat_deg, i.lon_deg] for i in survey_items if i.command == it.MAV_CMD_NAV_WAYPOINT]
    return {
        "TransectStyleComplexItem": {
            "CameraCalc": _camera_calc(plan), "CameraShots": plan.photo_count,
            "CameraTriggerInTurnAround": s.photos_in_turnarounds, "HoverAndCapture": False,
            "Items": [_item_json(i, simple=False) for i in survey_items], "Refly90Degrees": False,
            "TurnAroundDistance": s.turnaround_m, "VisualTransectPoints": visual, "version": TRANSECT_VERSION,
        },
        "angle": s.angle_deg, "complexItemType": "survey", "entryLocation": s.entry_location,
        "flyAlternateTransects": False, "polygon": [list(p) for p in s.polygon_latlon],
        "splitConcavePolygons": False, "type": "ComplexItem", "version": SURVEY_VERSION,
    }


def plan_document(plan: MissionPlan) -> dict[str, Any]:
    """The .plan JSON document of a planned mission (item 0, the home placeholder, becomes
    plannedHomePosition, as QGroundControl keeps it)."""
    m = plan.mission
    items: list[dict[str, Any]] = []
    for k, item in enumerate(plan.items[1:], start=1):
        if k == plan.survey_slice.start and plan.mission.survey is not None:
            items.append(_survey_json(plan))
        if not plan.survey_slice.start <= k < plan.survey_slice.stop:
            items.append(_item_json(item, simple=True))
    fence = [] if m.geofence_latlon is None else [{"inclusion": True, "polygon": [list(p) for p in m.geofence_latlon], "version": 1}]
    home = plan.items[0]
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": fence, "version": FENCE_VERSION},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 15, "firmwareType": MAV_AUTOPILOT_ARDUPILOTMEGA, "globalPlanAltitudeMode": ALTITUDE_MODE_RELATIVE,
            "hoverSpeed": m.speed_m_s, "items": items, "plannedHomePosition": [home.lat_deg, home.lon_deg, home.z],
            "vehicleType": MAV_TYPE_QUADROTOR, "version": MISSION_VERSION,
        },
        "rallyPoints": {"points": [], "version": RALLY_VERSION},
        "version": PLAN_VERSION,
    }


def plan_json(plan: MissionPlan) -> str:
    """The .plan text (4-space indented JSON like QGroundControl's, no NaN literals)."""
    return json.dumps(plan_document(plan), indent=4, allow_nan=False) + "\n"


# ---- reading ----------------------------------------------------------------------------------


def _get(obj: Any, key: str, kind: type | tuple[type, ...], where: str, source: str, default: Any = ...) -> Any:
    if not isinstance(obj, dict) or key not in obj:
        if default is not ...:
            return default
        raise MissionFileError(f"{source}: {where}: missing key {key!r}")
    value = obj[key]
    if not is_one_of(value, kind):
        raise MissionFileError(f"{source}: {where}.{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _version(obj: Any, where: str, source: str, supported: tuple[int, ...], name: str) -> int:
    v = _get(obj, "version", (int, float), where, source)
    if int(v) not in supported:
        raise MissionFileError(f"{source}: {where}.version: {name} version {v} is not supported (this rig reads {', '.join(map(str, supported))})")
    return int(v)


def _simple_item(obj: dict, where: str, source: str) -> MissionItem:
    params = _get(obj, "params", list, where, source)
    if len(params) != 7 or not all(p is None or isinstance(p, (int, float)) for p in params):
        raise MissionFileError(f"{source}: {where}.params: expected 7 numbers (null for NaN), got {params!r}")
    p = [float("nan") if v is None else float(v) for v in params]
    frame = int(_get(obj, "frame", int, where, source))
    positional = frame != it.MAV_FRAME_MISSION
    lat, lon = (0.0 if math.isnan(v) or not positional else v for v in p[4:6])
    if not it.valid_latlon_deg(lat, lon):
        raise MissionFileError(f"{source}: {where}.params: latitude {lat!r} / longitude {lon!r} out of range "
                               "(-90..90 and -180..180 degrees)")
    command = int(_get(obj, "command", int, where, source))
    autocontinue = int(bool(_get(obj, "autoContinue", bool, where, source, True)))
    try:
        return MissionItem(
            seq=0, command=command, frame=FROM_PLAN_FRAME.get(frame, frame), autocontinue=autocontinue,
            param1=p[0], param2=p[1], param3=p[2], param4=p[3],
            x=it.deg_to_e7(lat), y=it.deg_to_e7(lon), z=0.0 if math.isnan(p[6]) else p[6],
        )
    except it.MissionError as exc:
        raise MissionFileError(f"{source}: {where}: {exc}") from None


def _latlon_pairs(value: Any, where: str, source: str) -> list[list[float]]:
    """A polygon's [[lat, lon], ...] as floats (the mission file checks their ranges and shape)."""
    try:
        return [[float(a), float(b)] for a, b in value]
    except (TypeError, ValueError):
        raise MissionFileError(f"{source}: {where}: expected [lat, lon] pairs, got {value!r}") from None


def _survey_fields(obj: dict, where: str, source: str, imported: ImportedMission) -> dict[str, Any] | None:
    _version(obj, where, source, (4, 5), "Survey complex item")
    polygon = _get(obj, "polygon", list, where, source)
    inner_where = f"{where}.TransectStyleComplexItem"
    inner = _get(obj, "TransectStyleComplexItem", dict, where, source)
    _version(inner, inner_where, source, (1, 2), "TransectStyleComplexItem")
    calc = _get(inner, "CameraCalc", dict, inner_where, source)
    calc_where = f"{inner_where}.CameraCalc"
    calc_version = _version(calc, calc_where, source, (1, 2), "CameraCalc")
    refusals = [
        (inner.get("HoverAndCapture"), "HoverAndCapture (hover and capture) is on"),
        (inner.get("Refly90Degrees"), "Refly90Degrees (a crosshatch pattern) is on"),
        (inner.get("FollowTerrain"), "terrain following is on"),
        (obj.get("flyAlternateTransects"), "flyAlternateTransects is on"),
    ]
    mode = calc.get("DistanceMode", ALTITUDE_MODE_RELATIVE) if calc_version == 2 else (ALTITUDE_MODE_RELATIVE if calc.get("DistanceToSurfaceRelative", True) else 0)
    refusals.append((mode != ALTITUDE_MODE_RELATIVE, f"altitude mode {mode} (rig's surveys fly relative to home)"))
    bad = [text for flag, text in refusals if flag]
    if bad:
        imported.unsupported.append(f"{where}: survey with " + "; ".join(bad))
        return None
    entry = _get(obj, "entryLocation", (int, float), where, source)
    names = {v: k for k, v in ENTRY_LOCATIONS.items()}
    if entry not in names:
        raise MissionFileError(f"{source}: {where}.entryLocation: {entry} is not 0..3")
    poly = _latlon_pairs(polygon, f"{where}.polygon", source)
    fields: dict[str, Any] = {
        "polygon_latlon": poly, "altitude_m": float(_get(calc, "DistanceToSurface", (int, float), calc_where, source)),
        "turnaround_m": float(_get(inner, "TurnAroundDistance", (int, float), inner_where, source)),
        "angle_deg": float(_get(obj, "angle", (int, float), where, source)), "entry": names[int(entry)],
        "photos_in_turnarounds": bool(_get(inner, "CameraTriggerInTurnAround", bool, inner_where, source)),
    }
    if _get(calc, "CameraName", str, calc_where, source) == MANUAL_CAMERA:
        fields["spacing_m"] = float(_get(calc, "AdjustedFootprintSide", (int, float), calc_where, source))
        fields["trigger_distance_m"] = float(_get(calc, "AdjustedFootprintFrontal", (int, float), calc_where, source))
    else:
        g = lambda key, kind=(int, float): _get(calc, key, kind, calc_where, source)  # noqa: E731
        if not g("ValueSetIsDistance", bool):
            imported.unsupported.append(f"{calc_where}: the altitude follows from a set ground resolution (ValueSetIsDistance false)")
            return None
        fields["camera"] = {
            "sensor_width_mm": float(g("SensorWidth")), "sensor_height_mm": float(g("SensorHeight")),
            "focal_length_mm": float(g("FocalLength")), "image_width_px": int(g("ImageWidth")),
            "image_height_px": int(g("ImageHeight")), "landscape": bool(g("Landscape", bool)),
        }
        fields["front_overlap"] = float(g("FrontalOverlap")) / 100.0
        fields["side_overlap"] = float(g("SideOverlap")) / 100.0
    return fields


def _not_json(constant: str) -> None:
    """Python's json reads NaN and Infinity, which JSON has not (QGroundControl writes NaN as null)."""
    raise MissionFileError(f"{constant} is not a JSON number (QGroundControl writes a NaN parameter as null)")


def parse_plan(text: str, source: str) -> ImportedMission:
    """A .plan's mission, geofence and rally points -> mission-file keys (`ImportedMission`)."""
    try:
        doc = json.loads(text, parse_constant=_not_json)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{source}: line {exc.lineno}, column {exc.colno}: not a JSON .plan file: {exc.msg}") from None
    except MissionFileError as exc:
        raise MissionFileError(f"{source}: not a JSON .plan file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f"{source}: fileType: expected 'Plan', got {doc.get('fileType') if isinstance(doc, dict) else doc!r}")
    _version(doc, "<top level>", source, (PLAN_VERSION,), ".plan file")
    mission = _get(doc, "mission", dict, "<top level>", source)
    _version(mission, "mission", source, (MISSION_VERSION,), "mission")
    home = _get(mission, "plannedHomePosition", list, "mission", source)
    if len(home) != 3 or not all(isinstance(v, (int, float)) for v in home):
        raise MissionFileError(f"{source}: mission.plannedHomePosition: expected [lat, lon, alt], got {home!r}")
    imported = ImportedMission(home_altitude_amsl_m=float(home[2]))
    imported.fields.update({"home_latlon": [float(home[0]), float(home[1])], "home_altitude_amsl_m": float(home[2])})
    for i, obj in enumerate(_get(mission, "items", list, "mission", source)):
        where = f"mission.items[{i}]"
        kind = _get(obj, "type", str, where, source)
        if kind == "SimpleItem":
            imported.add_item(where, _simple_item(obj, where, source))
        elif kind == "ComplexItem":
            complex_type = _get(obj, "complexItemType", str, where, source)
            if complex_type != "survey":
                imported.unsupported.append(f"{where}: complex item {complex_type!r} (rig reads Survey complex items)")
                continue
            fields = _survey_fields(obj, where, source, imported)
            if fields is not None:
                inner = obj["TransectStyleComplexItem"]
                stored = tuple(
                    _simple_item(i, f"{where}.TransectStyleComplexItem.Items[{k}]", source)
                    for k, i in enumerate(inner.get("Items", []) if isinstance(inner.get("Items"), list) else [])
                )
                imported.add_survey(where, fields, stored)
        else:
            raise MissionFileError(f"{source}: {where}.type: expected SimpleItem or ComplexItem, got {kind!r}")
    if "speed_m_s" not in imported.fields and isinstance(mission.get("hoverSpeed"), (int, float)) and mission["hoverSpeed"] > 0:
        imported.fields["speed_m_s"] = float(mission["hoverSpeed"])
    _read_fence(doc, source, imported)
    rally = doc.get("rallyPoints")
    if rally is not None:
        _version(rally, "rallyPoints", source, (RALLY_VERSION,), "rallyPoints")
        for i, _ in enumerate(_get(rally, "points", list, "rallyPoints", source, [])):
            imported.unsupported.append(f"rallyPoints.points[{i}]: a rally point (a mission file has none)")
    return imported


def _read_fence(doc: dict, source: str, imported: ImportedMission) -> None:
    fence = doc.get("geoFence")
    if fence is None:
        return
    _version(fence, "geoFence", source, (FENCE_VERSION,), "geoFence")
    for i, _ in enumerate(_get(fence, "circles", list, "geoFence", source, [])):
        imported.unsupported.append(f"geoFence.circles[{i}]: a circular fence (a mission file has one inclusion polygon)")
    for i, poly in enumerate(_get(fence, "polygons", list, "geoFence", source, [])):
        where = f"geoFence.polygons[{i}]"
        if not isinstance(poly, dict):
            raise MissionFileError(f"{source}: {where}: expected a polygon object, got {poly!r}")
        if not _get(poly, "inclusion", bool, where, source, True) or "geofence" in imported.fields:
            imported.unsupported.append(f"{where}: an exclusion or second fence polygon (a mission file has one inclusion polygon)")
            continue
        polygon = _get(poly, "polygon", list, where, source)
        imported.fields["geofence"] = {"polygon_latlon": _latlon_pairs(polygon, f"{where}.polygon", source)}


def read_plan(path: str | Path) -> ImportedMission:
    """Read a .plan file (see `parse_plan`)."""
    text = read_text(path)
    return parse_plan(text, str(path))
