"""What a vehicle says about its geofence during a flight, from standard MAVLink messages only, so
that it works with a real ArduPilot (and PX4) as with the simulated vehicle:

- FENCE_STATUS: breach_status 1 with a breach_count above the last one heard is a new breach (the
  count is since boot, so the first status heard is the baseline); ArduPilot sends one at once on a
  breach, and more with its extended status stream while the fence is enabled;
- STATUSTEXT: ArduPilot's "<fences> breached" ("Polygon fence breached") names the fences, and
  "Fence breach cleared" says the vehicle is back inside;
- SYS_STATUS: the geofence sensor bit present but not healthy means breached (heeded only from a
  vehicle that sends no FENCE_STATUS, which says more);
- HEARTBEAT: the flight modes it goes through after the breach are its response (RTL on ArduPilot's
  default FENCE_ACTION), named by pymavlink's ArduPilot mode tables for its MAV_TYPE.

Signals heard within `MERGE_S` of each other while breached are one breach: ArduPilot sends the
status and the text of a breach together, in either order over a radio.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink import mavutil

from missions.link import mavlink

logger = logging.getLogger(__name__)

MERGE_S = 2.0
MISSION_MODE = "AUTO"
_BREACH_TEXT = re.compile(r"^(?P<fences>.+ fences?) breached$")
_BREACH_TYPES = {mavlink.FENCE_BREACH_MINALT: "minimum altitude fence", mavlink.FENCE_BREACH_MAXALT:
                 "maximum altitude fence", mavlink.FENCE_BREACH_BOUNDARY: "boundary fence (polygon or circle)"}


@dataclass(frozen=True, slots=True)
class Whereabouts:
    """Where the flight was when a breach was heard: the vehicle's last reported position (degrees,
    metres above home; None before any GLOBAL_POSITION_INT), the current mission item and the photos so far."""

    lat_deg: float | None
    lon_deg: float | None
    alt_rel_m: float | None
    item: int
    photos: int


@dataclass(frozen=True, slots=True)
class FenceBreach:
    """One breach the vehicle reported. `fences`: which (ArduPilot's words, e.g. "Polygon fence", or
    the FENCE_STATUS breach type); `breach_count`: the vehicle's count since boot (0 when no
    FENCE_STATUS told it); `modes`: the flight modes the vehicle went through after it (its response;
    empty when it flew on); `heard_by`: the messages that reported it."""

    fences: str
    breach_count: int
    where: Whereabouts
    modes: tuple[str, ...]
    heard_by: tuple[str, ...]

    @property
    def left_the_mission(self) -> bool:
        return bool(self.modes) and self.modes[0] != MISSION_MODE

    def headline(self) -> str:
        """Which fence, where and when in the mission."""
        w = self.where
        place = (f"at {w.lat_deg:.7f}, {w.lon_deg:.7f}, {w.alt_rel_m:.1f} m above home" if w.lat_deg is not None
                 else "at a position the vehicle had not reported")
        return f"geofence breached: {self.fences} {place}, during mission item {w.item} after {w.photos} photos"

    def describe(self) -> str:
        """The headline, what the vehicle did about it and which messages said so."""
        if self.left_the_mission:
            did = "the vehicle left its mission and switched to " + ", then ".join(self.modes)
        else:
            did = "the vehicle only reported it and flew its mission on"
        return f"{self.headline()}; {did} (reported by {', '.join(self.heard_by)})"


@dataclass
class _Open:
    fences: str | None
    breach_count: int
    where: Whereabouts
    heard_at_s: float
    heard_by: list[str]
    modes: list[str] = field(default_factory=list)


class FenceWatch:
    """Feed every message of the flight to `absorb`; `breaches()` is what was reported. `mav_type`
    (the heartbeat's MAV_TYPE) names the modes; `clock` is the link's."""

    def __init__(self, mav_type: int | None, clock: Callable[[], float]) -> None:
        self.mode_names = mavutil.mode_mapping_bynumber(mav_type) if mav_type is not None else None
        self.clock = clock
        self.following = True   # False once rig itself commands the vehicle: modes after that are not its response
        self._open: list[_Open] = []
        self._count: int | None = None
        self._breached = False
        self._mode: str | None = None

    def breaches(self) -> tuple[FenceBreach, ...]:
        return tuple(FenceBreach(b.fences or "an unnamed fence", b.breach_count, b.where, tuple(b.modes),
                                 tuple(b.heard_by)) for b in self._open)

    def absorb(self, msg, where: Callable[[], Whereabouts]) -> FenceBreach | None:
        """Take one message; the breach it newly reports, if it does."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._heartbeat(msg)
        elif kind == "FENCE_STATUS":
            count = int(msg.breach_count)
            fresh = bool(msg.breach_status) and (self._count is None or count > self._count or not self._breached)
            self._count = count
            self._breached = bool(msg.breach_status)
            if fresh:
                return self._signal("FENCE_STATUS", where, _BREACH_TYPES.get(int(msg.breach_type)), count)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
            text = text.rstrip("\0").strip()
            if text == "Fence breach cleared":
                self._breached = False
            m = _BREACH_TEXT.match(text)
            if m:
                return self._signal("STATUSTEXT", where, m["fences"], None, named=True)
        elif kind == "SYS_STATUS" and self._count is None:
            bit = mavlink.MAV_SYS_STATUS_GEOFENCE
            if msg.onboard_control_sensors_present & bit:
                unhealthy = not msg.onboard_control_sensors_health & bit
                if unhealthy and not self._breached:
                    return self._signal("SYS_STATUS", where, None, None)
                if not unhealthy:
                    self._breached = False
        return None

    # -- internals -------------------------------------------------------------------------------
    def _heartbeat(self, msg) -> None:
        if (msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID
                or not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return  # a camera's or gimbal's heartbeat says nothing of the flight mode
        number = int(msg.custom_mode)
        name = (self.mode_names or {}).get(number, f"mode {number}")
        if name == self._mode:
            return
        self._mode = name
        if self.following and self._open and name not in self._open[-1].modes:
            if self._open[-1].modes or name != MISSION_MODE:
                self._open[-1].modes.append(name)

    def _signal(self, by: str, where: Callable[[], Whereabouts], fences: str | None, count: int | None,
                named: bool = False) -> FenceBreach | None:
        now = self.clock()
        last = self._open[-1] if self._open else None
        if last is not None and now - last.heard_at_s < MERGE_S and by not in last.heard_by:
            last.heard_by.append(by)
            if fences is not None and (named or last.fences is None):
                last.fences = fences
            if count is not None:
                last.breach_count = count
            self._breached = True
            return None
        self._breached = True
        opened = _Open(fences, count or 0, where(), now, [by])
        if self._mode is not None and self._mode != MISSION_MODE and self.following:
            opened.modes.append(self._mode)  # the mode change was heard first
        self._open.append(opened)
        breach = self.breaches()[-1]
        logger.warning("%s (by %s)", breach.headline(), by)
        return breach
