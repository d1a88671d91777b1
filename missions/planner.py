"""A checked Mission -> the mission items the vehicle flies (`list[MissionItem]`, MISSION_ITEM_INT
fields), with the figures a user checks before flying: path length, duration, expected photos.

Item layout (ArduPilot's mission, as QGroundControl uploads it): 0 home (placeholder the vehicle
overwrites), 1 take-off, 2 DO_CHANGE_SPEED, the waypoints, the survey (per transect: waypoints with
DO_SET_CAM_TRIGG_DIST on at the entry and off at the exit, as QGroundControl's
TransectStyleComplexItem builds them for a vehicle without CONDITION_GATE), then RTL or LAND.
Position items are MAV_FRAME_GLOBAL_RELATIVE_ALT_INT; commands without a position MAV_FRAME_MISSION.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Point, Polygon

from missions import items as it
from missions.errors import PlanningError
from missions.geodesy import LocalFrame
from missions.items import MissionItem
from missions.mission_file import Mission
from missions.survey import Transect, camera_shots, plan_transects

NAN = float("nan")  # MAV_CMD_NAV_* yaw: NaN means "unchanged" (the vehicle keeps its heading)
MAX_TRIGGER_POINTS = 1_000_000  # camera positions a plan may list (a survey of hours flies a few thousand)


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionPlan:
    """The planned mission. `items` are uploadable (seq 0..N-1); `survey_slice` are the items the
    survey generated (QGroundControl's ComplexItem); `transects` are in `survey_frame` (the
    polygon's first vertex); `path_enu_m` (P, 3) is the flown path in `home_frame` (x east, y north,
    z up relative to home), home to home; `trigger_points_en_m` (T, 2) where the camera fires."""

    mission: Mission
    items: tuple[MissionItem, ...]
    survey_slice: slice
    transects: tuple[Transect, ...]
    survey_frame: LocalFrame | None
    home_frame: LocalFrame
    path_enu_m: np.ndarray
    trigger_points_en_m: np.ndarray
    path_length_m: float
    duration_s: float
    photo_count: int
    fence_items: tuple[MissionItem, ...]


def plan_mission(mission: Mission) -> MissionPlan:
    """Plan every item of `mission` (PlanningError names the mission file's key on failure)."""
    home_lat, home_lon = mission.home_latlon
    home_x, home_y = it.deg_to_e7(home_lat), it.deg_to_e7(home_lon)
    rows: list[dict] = [
        dict(command=it.MAV_CMD_NAV_WAYPOINT, frame=it.MAV_FRAME_GLOBAL_INT, x=home_x, y=home_y, z=mission.home_altitude_amsl_m),
        dict(command=it.MAV_CMD_NAV_TAKEOFF, param4=NAN, x=home_x, y=home_y, z=mission.takeoff_altitude_m, current=1),
        dict(command=it.MAV_CMD_DO_CHANGE_SPEED, frame=it.MAV_FRAME_MISSION, param1=1.0, param2=mission.speed_m_s, param3=-1.0),
    ]
    for wp in mission.waypoints:
        rows.append(dict(command=it.MAV_CMD_NAV_WAYPOINT, param4=NAN, x=it.deg_to_e7(wp.latlon[0]), y=it.deg_to_e7(wp.latlon[1]), z=wp.altitude_m))
    transects: tuple[Transect, ...] = ()
    survey_frame = None
    start = len(rows)
    photos = 0
    if mission.survey is not None:
        s = mission.survey
        survey_frame = survey_frame_for(s.polygon_latlon[0], s.sweep)
        try:
            transects = plan_transects(
                survey_frame.to_local(np.array(s.polygon_latlon)), s.spacing_m, s.angle_deg, s.entry_location, s.turnaround_m,
                s.sweep,
            )
        except PlanningError as exc:
            raise PlanningError(f"{mission.where('spacing_m')}: {exc}") from None
        rows += _survey_rows(transects, survey_frame, s.altitude_m, s.trigger_distance_m, s.photos_in_turnarounds)
        photos = camera_shots(transects, s.trigger_distance_m, s.photos_in_turnarounds)
    survey_slice = slice(start, len(rows))
    if mission.return_mode == "rtl":
        rows.append(dict(command=it.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=it.MAV_FRAME_MISSION))
    else:
        rows.append(dict(command=it.MAV_CMD_NAV_LAND, param4=NAN, x=home_x, y=home_y, z=0.0))
    items = tuple(MissionItem(seq=i, **row) for i, row in enumerate(rows))
    it.check_sequence(items)

    home_frame = LocalFrame(home_lat, home_lon)
    path = _path_enu(items, home_frame)
    _check_fence(mission, path, home_frame)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    triggers = _trigger_points(items, home_frame)
    return MissionPlan(
        mission=mission, items=items, survey_slice=survey_slice, transects=transects, survey_frame=survey_frame,
        home_frame=home_frame, path_enu_m=path, trigger_points_en_m=triggers, path_length_m=length,
        duration_s=length / mission.speed_m_s, photo_count=photos, fence_items=fence_items(mission),
    )


def survey_frame_for(origin_latlon: tuple[float, float], sweep: str) -> LocalFrame:
    """The plane the survey grid is laid out in: QGroundControl's tangent origin (the polygon's first
    vertex) on 4.x's sphere for the "qgc4" sweep, on the WGS84 ellipsoid for the newer "diagonal"."""
    return LocalFrame(*origin_latlon, model="qgc4_sphere" if sweep == "qgc4" else "wgs84_enu")


def _survey_rows(transects, frame: LocalFrame, altitude_m: float, trigger_m: float, photos_in_turnarounds: bool) -> list[dict]:
    """QGroundControl's _buildAndAppendMissionItems for a relative-altitude survey."""
    points = [(p, kind) for t in transects for p, kind in t.points()]
    latlon = frame.to_latlon(np.array([p for p, _ in points]))
    has_turnarounds = any(t.turnaround_before_xy_m is not None for t in transects)
    rows: list[dict] = []
    for k, ((_, kind), (lat, lon)) in enumerate(zip(points, latlon)):
        rows.append(dict(command=it.MAV_CMD_NAV_WAYPOINT, param4=NAN, x=it.deg_to_e7(lat), y=it.deg_to_e7(lon), z=altitude_m))
        first, last = k == 0, k == len(points) - 1
        if kind == "turnaround":
            if photos_in_turnarounds and (first or last):
                rows.append(_trigger(trigger_m if first else 0.0))
        elif kind == "entry":
            rows.append(_trigger(trigger_m))  # always on at the entry, so a transect can be re-flown alone
        elif not photos_in_turnarounds or (not has_turnarounds and last):
            rows.append(_trigger(0.0))
    return rows


def _trigger(distance_m: float) -> dict:
    # param3 = 1: take one photo at once, at the entry and at the exit, as QGroundControl writes it.
    return dict(command=it.MAV_CMD_DO_SET_CAM_TRIGG_DIST, frame=it.MAV_FRAME_MISSION, param1=distance_m, param3=1.0)


def _position_enu(item: MissionItem, frame: LocalFrame) -> np.ndarray:
    en = frame.to_local(np.array([[item.lat_deg, item.lon_deg]]))[0]
    return np.array([en[0], en[1], item.z])


def _path_enu(items: tuple[MissionItem, ...], frame: LocalFrame) -> np.ndarray:
    """The flown path: up from home, through every position item, back to home and down (RTL at
    the last altitude; ArduPilot's RTL_ALT climb is the vehicle's setting and not modelled)."""
    path = [np.zeros(3)]
    for item in items[1:]:
        if item.command in (it.MAV_CMD_NAV_TAKEOFF, it.MAV_CMD_NAV_WAYPOINT, it.MAV_CMD_NAV_LAND):
            p = _position_enu(item, frame)
            if item.command == it.MAV_CMD_NAV_LAND:
                path.append(np.array([p[0], p[1], path[-1][2]]))
            path.append(p)
        elif item.command == it.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            path += [np.array([0.0, 0.0, path[-1][2]]), np.zeros(3)]
    return np.array(path)


def _trigger_points(items: tuple[MissionItem, ...], frame: LocalFrame) -> np.ndarray:
    """Where a distance-triggered camera fires: once when switched on, then every trigger distance
    along the path while on (the positions ArduPilot's DO_SET_CAM_TRIGG_DIST gives)."""
    out: list[np.ndarray] = []
    distance_m, travelled, last = 0.0, 0.0, None
    for item in items[1:]:
        if item.command == it.MAV_CMD_DO_SET_CAM_TRIGG_DIST:
            distance_m = item.param1
            if item.param3 == 1 and last is not None:  # "trigger once now", on and off alike
                out.append(last[:2])
            travelled = 0.0
        elif item.command == it.MAV_CMD_NAV_WAYPOINT and item.frame != it.MAV_FRAME_GLOBAL_INT:
            p = _position_enu(item, frame)
            if last is not None and distance_m > 0:
                seg = p[:2] - last[:2]
                length = float(np.linalg.norm(seg))
                n = math.floor((travelled + length) / distance_m + 1e-9)
                if len(out) + n > MAX_TRIGGER_POINTS:  # a typo'd distance would fill the board's memory
                    raise PlanningError(f"mission item {item.seq}: a trigger distance of {distance_m:g} m fires the "
                                        f"camera more than {MAX_TRIGGER_POINTS} times along the path")
                for k in range(1, n + 1):
                    out.append(last[:2] + seg * ((k * distance_m - travelled) / length))
                travelled = travelled + length - n * distance_m
            last = p
    return np.array(out).reshape(-1, 2)


def _check_fence(mission: Mission, path_enu_m: np.ndarray, frame: LocalFrame) -> None:
    if mission.geofence_latlon is None:
        return
    fence = Polygon(frame.to_local(np.array(mission.geofence_latlon))).buffer(1e-6)
    for p in path_enu_m:
        if not fence.covers(Point(p[0], p[1])):
            lat, lon = frame.to_latlon(p[None, :2])[0]
            raise PlanningError(
                f"{mission.where('geofence')}: the planned path leaves the geofence at [{lat:.7f}, {lon:.7f}] "
                f"({p[0]:.2f} m east, {p[1]:.2f} m north of home)"
            )


def fence_items(mission: Mission) -> tuple[MissionItem, ...]:
    """The geofence as MAV_MISSION_TYPE_FENCE items (polygon inclusion vertices, param1 = vertex count)."""
    if mission.geofence_latlon is None:
        return ()
    n = len(mission.geofence_latlon)
    return tuple(
        MissionItem(
            seq=i, command=it.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, frame=it.MAV_FRAME_GLOBAL, current=int(i == 0),
            param1=float(n), x=it.deg_to_e7(lat), y=it.deg_to_e7(lon), mission_type=it.MAV_MISSION_TYPE_FENCE,
        )
        for i, (lat, lon) in enumerate(mission.geofence_latlon)
    )
