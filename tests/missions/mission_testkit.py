"""Helpers of the missions tests: hand-made mission items around the simulated vehicle's home and the
transfer timeouts for loopback (a uniquely named module: tests import it by name, conftest.py they cannot)."""

from __future__ import annotations

import pymap3d

from missions.items import (MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_DO_SET_CAM_TRIGG_DIST,
                            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT,
                            MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT, MAV_FRAME_MISSION, MAV_MISSION_TYPE_FENCE,
                            MissionItem, deg_to_e7)
from missions.sim_autopilot import SimVehicleParams

FAST = dict(item_timeout_s=0.05, retries=20)  # TransferConfig for loopback tests


def latlon_e7(params: SimVehicleParams, east_m: float, north_m: float) -> tuple[int, int]:
    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, params.home_lat_deg, params.home_lon_deg, 0.0)
    return deg_to_e7(float(lat)), deg_to_e7(float(lon))


def survey_items(params: SimVehicleParams, corners_en_m, altitude_m: float = 3.0, speed_m_s: float = 0.5,
                 trigger_m: float = 0.5) -> list[MissionItem]:
    """Home, take-off, speed, then the corners as waypoints with the camera on from the first to the last."""
    hx, hy = latlon_e7(params, 0.0, 0.0)
    items = [MissionItem(seq=0, command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_INT, x=hx, y=hy,
                         z=params.home_alt_msl_m),
             MissionItem(seq=1, command=MAV_CMD_NAV_TAKEOFF, x=hx, y=hy, z=altitude_m, param4=float("nan"), current=1),
             MissionItem(seq=2, command=MAV_CMD_DO_CHANGE_SPEED, frame=MAV_FRAME_MISSION, param1=1.0, param2=speed_m_s,
                         param3=-1.0)]
    for k, (e, n) in enumerate(corners_en_m):
        x, y = latlon_e7(params, e, n)
        items.append(MissionItem(seq=len(items), command=MAV_CMD_NAV_WAYPOINT, x=x, y=y, z=altitude_m))
        if k == 0:
            items.append(MissionItem(seq=len(items), command=MAV_CMD_DO_SET_CAM_TRIGG_DIST, frame=MAV_FRAME_MISSION,
                                     param1=trigger_m, param3=1.0))
    items.append(MissionItem(seq=len(items), command=MAV_CMD_DO_SET_CAM_TRIGG_DIST, frame=MAV_FRAME_MISSION, param1=0.0))
    return items


def fence_items(params: SimVehicleParams, corners_en_m) -> list[MissionItem]:
    """An inclusion polygon through the corners (east, north metres from home), as the planner writes one."""
    n = len(corners_en_m)
    return [MissionItem(seq=i, command=MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, frame=MAV_FRAME_GLOBAL,
                        current=int(i == 0), param1=float(n), x=latlon_e7(params, e, north)[0],
                        y=latlon_e7(params, e, north)[1], mission_type=MAV_MISSION_TYPE_FENCE)
            for i, (e, north) in enumerate(corners_en_m)]


def many_items(params: SimVehicleParams, n: int) -> list[MissionItem]:
    """`n` items: home, take-off, then waypoints on a 1 m grid with varied params."""
    corners = [((k % 20) * 1.0, (k // 20) * 1.0) for k in range(n - 5)]
    items = survey_items(params, corners)
    assert len(items) == n
    return items
