"""The simulated vehicle's geofence, as ArduPilot keeps it (pure: no sockets, no wall clock).

`Fence` follows AC_Fence: the fences configured in FENCE_TYPE (bit 1 the maximum altitude
FENCE_ALT_MAX above home, bit 2 the circle of FENCE_RADIUS around home, bit 4 the uploaded
inclusion and exclusion polygons, bit 8 the minimum altitude, not modelled) are checked while the
fence is enabled (FENCE_ENABLE, or MAV_CMD_DO_FENCE_ENABLE). A fence is breached once when the
vehicle's position estimate leaves it: the breach count goes up and the breach time is set when no
other fence was breached already. A polygon breach lasts until the vehicle is back inside; the
altitude and circle fences are re-breached 20 m further out (ArduPilot's backup fences), so a
vehicle that keeps going after the first response gets a second one.

`copter_response` is ArduCopter's answer to a new breach per FENCE_ACTION (0 report only, 1 RTL or
else LAND, 2 LAND, 3 SmartRTL or RTL or LAND, 4 BRAKE or LAND, 5 SmartRTL or LAND): the flight modes
to try in order, LAND whatever the action once more than 100 m outside, and a disarm when the
vehicle is on the ground. `fence_names` words a breach as ArduPilot's STATUSTEXT does
("Polygon fence breached", "Max Alt and Polygon fences breached").
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Point, Polygon

from missions.items import MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, MissionItem
from missions.link import mavlink

logger = logging.getLogger(__name__)

FENCE_TYPE_ALT_MAX, FENCE_TYPE_CIRCLE, FENCE_TYPE_POLYGON, FENCE_TYPE_ALT_MIN = 1, 2, 4, 8
_NAMES = ((FENCE_TYPE_ALT_MAX, "Max Alt"), (FENCE_TYPE_CIRCLE, "Circle"), (FENCE_TYPE_POLYGON, "Polygon"),
          (FENCE_TYPE_ALT_MIN, "Min Alt"))
# ArduCopter's defaults of the fence parameters it reads (FENCE_ENABLE 0: a fence is kept, not enforced)
FENCE_PARAMS = {"FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0, "FENCE_ALT_MAX": 100.0,
                "FENCE_RADIUS": 300.0, "FENCE_MARGIN": 2.0}
ACTION_REPORT_ONLY, ACTION_RTL_OR_LAND, ACTION_LAND, ACTION_SMART_RTL_OR_RTL, ACTION_BRAKE, ACTION_SMART_RTL_OR_LAND = \
    range(6)
GIVE_UP_DISTANCE_M = 100.0  # further outside than this, ArduCopter lands where it is
BACKUP_DISTANCE_M = 20.0    # after a breach the altitude and circle fences move this much further out
CHECK_PERIOD_S = 0.04       # ArduCopter checks its fences at 25 Hz


def fence_names(mask: int) -> str:
    """The fences in `mask` as ArduPilot names them: "Polygon fence", "Max Alt and Circle fences"."""
    names = [name for bit, name in _NAMES if mask & bit]
    if not names:
        return "no fence"
    text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


def mavlink_breach_type(mask: int) -> int:
    """FENCE_STATUS.breach_type of the breached fences `mask` (a boundary outranks an altitude)."""
    if mask & (FENCE_TYPE_CIRCLE | FENCE_TYPE_POLYGON):
        return mavlink.FENCE_BREACH_BOUNDARY
    if mask & FENCE_TYPE_ALT_MAX:
        return mavlink.FENCE_BREACH_MAXALT
    return mavlink.FENCE_BREACH_MINALT if mask & FENCE_TYPE_ALT_MIN else mavlink.FENCE_BREACH_NONE


@dataclass(frozen=True, slots=True)
class FencePolygon:
    """One uploaded polygon in east-north metres at home: (N, 2) vertices, inclusion or exclusion."""

    vertices_en_m: np.ndarray
    inclusion: bool


def polygons_from_items(items: tuple[MissionItem, ...], to_en_m: Callable[[float, float], np.ndarray]
                        ) -> tuple[FencePolygon, ...]:
    """The polygons of a fence upload: consecutive vertices of one kind, each polygon as many as its
    first vertex's param1 says (the mission server has checked the counts)."""
    out, k = [], 0
    while k < len(items):
        n = int(items[k].param1)
        group = items[k:k + n]
        if n < 3 or len(group) < n or any(it.command != group[0].command for it in group):
            raise ValueError(f"fence item {k}: a polygon of {n} vertices does not fit the upload of {len(items)}")
        vertices = np.array([to_en_m(it.lat_deg, it.lon_deg)[:2] for it in group], np.float64)
        out.append(FencePolygon(vertices, group[0].command == MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION))
        k += n
    return tuple(out)


class Fence:
    """AC_Fence over `params` (the vehicle's live parameter values, FENCE_* among them)."""

    def __init__(self, params: Mapping[str, float]) -> None:
        self.params = params
        self.enabled = bool(params["FENCE_ENABLE"])
        self.polygons: tuple[FencePolygon, ...] = ()
        self._shapes: tuple[tuple[Polygon, bool], ...] = ()
        self.breaches = 0          # bitmask of the fences breached now
        self.breach_count = 0      # breaches since boot
        self.breach_time_s = 0.0   # sim time of the last breach that started from no breach
        self.distance_m: dict[int, float] = {}  # per fence: how far outside (negative: inside)
        self._backup_m: dict[int, float] = {}

    def set_polygons(self, polygons: tuple[FencePolygon, ...]) -> None:
        self.polygons = polygons
        self._shapes = tuple((Polygon(p.vertices_en_m), p.inclusion) for p in polygons)
        if not polygons:
            self.breaches &= ~FENCE_TYPE_POLYGON

    def enable(self, on: bool) -> None:
        """FENCE_ENABLE set or MAV_CMD_DO_FENCE_ENABLE: disabling clears every breach."""
        self.enabled = bool(on)
        if not self.enabled:
            self.breaches = 0
            self._backup_m.clear()

    @property
    def action(self) -> int:
        return int(self.params["FENCE_ACTION"])

    def present(self) -> int:
        """The configured fences that exist (a polygon fence only once polygons are uploaded)."""
        mask = FENCE_TYPE_ALT_MAX | FENCE_TYPE_CIRCLE | (FENCE_TYPE_POLYGON if self._shapes else 0)
        return int(self.params["FENCE_TYPE"]) & mask

    def enabled_fences(self) -> int:
        return self.present() if self.enabled else 0

    def check(self, estimate_enu_m: np.ndarray, time_s: float) -> int:
        """Check the vehicle's position estimate (ENU metres at home); the fences newly breached."""
        fences = self.enabled_fences()
        self.breaches &= fences
        if not fences:
            return 0
        new = 0
        alt_m, home_m = float(estimate_enu_m[2]), float(np.hypot(estimate_enu_m[0], estimate_enu_m[1]))
        if fences & FENCE_TYPE_ALT_MAX:
            new |= self._check_outward(FENCE_TYPE_ALT_MAX, alt_m, float(self.params["FENCE_ALT_MAX"]), time_s)
        if fences & FENCE_TYPE_CIRCLE:
            new |= self._check_outward(FENCE_TYPE_CIRCLE, home_m, float(self.params["FENCE_RADIUS"]), time_s)
        if fences & FENCE_TYPE_POLYGON:
            new |= self._check_polygons(Point(float(estimate_enu_m[0]), float(estimate_enu_m[1])), time_s)
        return new

    def breach_distance(self, mask: int) -> float:
        """How far outside the fences in `mask` the vehicle was at the last check (metres)."""
        values = [d for bit, d in self.distance_m.items() if mask & bit]
        return max(values) if values else 0.0

    # -- internals -------------------------------------------------------------------------------
    def _record(self, fence: int, time_s: float) -> None:
        if not self.breaches:
            self.breach_time_s = time_s
        self.breach_count = min(self.breach_count + 1, 65500)
        self.breaches |= fence

    def _check_outward(self, fence: int, value: float, limit: float, time_s: float) -> int:
        """A fence breached by going over `limit` (altitude, distance from home), with its backup."""
        self.distance_m[fence] = value - limit
        if value >= limit:
            backup = self._backup_m.get(fence, 0.0)
            if not self.breaches & fence or (backup and value >= backup):
                self._record(fence, time_s)
                self._backup_m[fence] = value + BACKUP_DISTANCE_M
                return fence
            return 0
        self.breaches &= ~fence
        self._backup_m.pop(fence, None)
        return 0

    def _check_polygons(self, here: Point, time_s: float) -> int:
        """Outside an inclusion polygon or inside an exclusion one is a breach."""
        breached, worst_m = False, -float("inf")
        for shape, inclusion in self._shapes:
            wrong_side = shape.covers(here) != inclusion
            distance_m = shape.exterior.distance(here)
            breached |= wrong_side
            worst_m = max(worst_m, distance_m if wrong_side else -distance_m)
        self.distance_m[FENCE_TYPE_POLYGON] = worst_m
        if breached:
            if not self.breaches & FENCE_TYPE_POLYGON:
                self._record(FENCE_TYPE_POLYGON, time_s)
                return FENCE_TYPE_POLYGON
            return 0
        self.breaches &= ~FENCE_TYPE_POLYGON
        return 0


def copter_response(action: int, breach_distance_m: float, landed: bool) -> tuple[str, ...]:
    """What ArduCopter does on a new breach: the flight modes to try in order (the first the
    vehicle can enter wins), ("DISARM",) on the ground, () when it only reports."""
    if action == ACTION_REPORT_ONLY:
        return ()
    if landed:
        return ("DISARM",)
    if breach_distance_m > GIVE_UP_DISTANCE_M:
        return ("LAND",)
    modes = {ACTION_LAND: ("LAND",), ACTION_SMART_RTL_OR_RTL: ("SMART_RTL", "RTL", "LAND"),
             ACTION_BRAKE: ("BRAKE", "LAND"), ACTION_SMART_RTL_OR_LAND: ("SMART_RTL", "LAND")}
    return modes.get(action, ("RTL", "LAND"))  # ArduCopter's default, also for an action it does not know
