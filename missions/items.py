"""Mission items as the MAVLink mission protocol carries them (MISSION_ITEM_INT): the one type the
planner produces, the file formats read and write, and the link uploads and downloads.

Latitude and longitude are kept as MAVLink's int32 degrees x 1e7 (`x`, `y`), so an item survives a
round trip through the vehicle bit for bit; `z` is metres in the item's frame (relative altitude
for MAV_FRAME_GLOBAL_RELATIVE_ALT_INT). Unused params are 0.0, never NaN, except where a command
defines NaN as "unchanged" (then the item says so explicitly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from missions.errors import MissionError

# MAVLink enum values used by the project (common.xml); kept here so pure planning code needs no
# pymavlink import.
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_GLOBAL_INT = 5
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAST = 95  # MAV_CMD_NAV_* are 16..95 (common.xml's NAV_LAST)
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_SET_CAM_TRIGG_DIST = 206
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_MISSION_TYPE_MISSION = 0
MAV_MISSION_TYPE_FENCE = 1


def valid_latlon_deg(lat_deg: float, lon_deg: float) -> bool:
    """A latitude in [-90, 90] and a longitude in [-180, 180] degrees (NaN is neither)."""
    return -90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0


def deg_to_e7(value_deg: float) -> int:
    """Degrees to MAVLink's int32 degrees x 1e7 (rounded to nearest)."""
    return int(round(value_deg * 1e7))


def e7_to_deg(value_e7: int) -> float:
    """MAVLink's int32 degrees x 1e7 back to degrees."""
    return value_e7 / 1e7


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionItem:
    """One MISSION_ITEM_INT. `seq` counts from 0 (item 0 is the home position on ArduPilot's
    mission, which the planner writes as a placeholder and the vehicle overwrites)."""

    seq: int
    command: int
    frame: int = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude, degrees x 1e7 (or a local x for other frames)
    y: int = 0  # longitude, degrees x 1e7
    z: float = 0.0  # altitude, m in `frame`
    mission_type: int = MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        if self.seq < 0:
            raise MissionError(f"mission item seq must be >= 0, got {self.seq}")
        for name in ("param1", "param2", "param3", "param4", "z"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or (math.isinf(v)):
                raise MissionError(f"mission item {self.seq}: {name} must be a finite number, got {v!r}")
        if not (-(2**31) <= self.x < 2**31 and -(2**31) <= self.y < 2**31):
            raise MissionError(f"mission item {self.seq}: x/y must fit int32 (degrees x 1e7), got {self.x}, {self.y}")

    @property
    def lat_deg(self) -> float:
        return e7_to_deg(self.x)

    @property
    def lon_deg(self) -> float:
        return e7_to_deg(self.y)


def check_sequence(items: list[MissionItem] | tuple[MissionItem, ...]) -> None:
    """Raise MissionError unless `items` is uploadable: seq 0..N-1 in order, one mission type, at most
    one `current` item."""
    for i, item in enumerate(items):
        if item.seq != i:
            raise MissionError(f"mission items must have contiguous seq from 0: item {i} has seq {item.seq}")
    types = {item.mission_type for item in items}
    if len(types) > 1:
        raise MissionError(f"mission items mix mission types {sorted(types)}")
    if sum(1 for item in items if item.current) > 1:
        raise MissionError("more than one mission item is marked current")
