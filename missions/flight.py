"""Fly the uploaded mission: read home and the camera's description, arm, start the mission, follow
MISSION_CURRENT / MISSION_ITEM_REACHED, collect every CAMERA_FEEDBACK (one per photo), then return
or land and wait until the vehicle is down and disarmed. The result is a `FlightLog`, which
`missions.geotag` turns into a geotagged stack.

Commands go as COMMAND_LONG, resent (confirmation counting up) until a COMMAND_ACK arrives.

A geofence breach the vehicle reports (`missions.fence_watch`) is followed, not fought: rig lets
the vehicle's own response (RTL, by ArduPilot's default) bring it down, keeps every photo reported
until then, and the log says the survey was cut short (`FlightLog.incomplete_reason`), so the
stack it becomes is marked incomplete rather than passed off as the planned survey.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from missions.errors import LinkLost, LinkTimeout, MissionError
from missions.fence_watch import FenceBreach, FenceWatch, Whereabouts
from missions.link import MavLink, mavlink
from rig.core.camera import Intrinsics

logger = logging.getLogger(__name__)


class VehicleRefused(RuntimeError, MissionError):
    """The vehicle answered a command with something other than MAV_RESULT_ACCEPTED."""


class FenceNotEnforced(MissionError):
    """The vehicle holds the uploaded geofence but would not act on it; raised before arming."""


@dataclass(frozen=True, slots=True)
class FeedbackRecord:
    """One CAMERA_FEEDBACK: the photo `img_idx`, its time (UTC microseconds), where the vehicle
    estimated itself then (degrees, metres MSL and relative to home) and its attitude (degrees)."""

    img_idx: int
    time_usec: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_rel_m: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """CAMERA_INFORMATION: lens and sensor in millimetres, image size in pixels."""

    focal_length_mm: float
    sensor_width_mm: float
    sensor_height_mm: float
    width_px: int
    height_px: int

    def intrinsics(self) -> Intrinsics:
        """Pinhole intrinsics from the lens and sensor (principal point at the centre, no distortion)."""
        fx = self.focal_length_mm / self.sensor_width_mm * self.width_px
        fy = self.focal_length_mm / self.sensor_height_mm * self.height_px
        K = np.array([[fx, 0.0, (self.width_px - 1) / 2], [0.0, fy, (self.height_px - 1) / 2], [0.0, 0.0, 1.0]])
        return Intrinsics(K, np.zeros(5), self.width_px, self.height_px)


@dataclass(frozen=True, slots=True)
class FlightLog:
    """What a flight produced: home (lat, lon degrees, alt MSL m), the feedback records in image
    order, the reached item seqs, the GPS accuracy the vehicle claimed ((horizontal, vertical) m, or
    None), the camera (or None when it does not describe itself), how the flight ended and the
    geofence breaches the vehicle reported."""

    home: tuple[float, float, float]
    feedback: tuple[FeedbackRecord, ...]
    reached: tuple[int, ...]
    gps_accuracy_m: tuple[float, float] | None
    camera: CameraInfo | None
    ended_with: str
    fence_breaches: tuple[FenceBreach, ...] = ()

    @property
    def cut_short(self) -> bool:
        """Whether a breach made the vehicle leave its mission (its response, not a report only)."""
        return any(b.left_the_mission for b in self.fence_breaches)

    @property
    def incomplete_reason(self) -> str | None:
        """Why this flight is not the planned survey (None when it is, as far as the vehicle said)."""
        if not self.fence_breaches:
            return None
        return ("; ".join(b.describe() for b in self.fence_breaches)
                + ("; the survey was cut short: only the photos taken before are here" if self.cut_short
                   else "; photos may lie outside the fence"))


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """`end`: what to do after the last item ("rtl" or "land"); `timeout_s`: the whole flight;
    `command_timeout_s` / `command_retries`: per COMMAND_LONG; `enforce_fence`: make sure before
    arming that the vehicle acts on its geofence (`Flight.enforce_fence`)."""

    end: Literal["rtl", "land"] = "rtl"
    timeout_s: float = 3600.0
    command_timeout_s: float = 1.0
    command_retries: int = 5
    enforce_fence: bool = False

    def __post_init__(self) -> None:
        if self.end not in ("rtl", "land"):
            raise MissionError(f"flight end must be 'rtl' or 'land', got {self.end!r}")


@dataclass
class _State:
    feedback: dict[int, FeedbackRecord] = field(default_factory=dict)
    reached: list[int] = field(default_factory=list)
    gps_accuracy_m: tuple[float, float] | None = None
    current: int = -1
    mission_state: int = 0
    armed: bool = False
    seen_active: bool = False
    seen_armed: bool = False
    landed_state: int = 0
    texts: list[tuple[float, str]] = field(default_factory=list)  # (link clock, STATUSTEXT) heard


class Flight:
    """One flight over `link`; `progress(event, value)` hears "current", "reached" and "photo"."""

    def __init__(self, link: MavLink, config: FlightConfig = FlightConfig(),
                 progress: Callable[[str, int], None] | None = None) -> None:
        self.link = link
        self.config = config
        self.progress = progress
        self.state = _State()
        self.latest: dict[str, object] = {}  # the last message of each type
        vehicle = link.vehicle
        self.fence = FenceWatch(vehicle.mav_type if vehicle is not None else None, link.clock)

    # -- plumbing --------------------------------------------------------------------------------
    def _absorb(self, msg) -> None:
        s, kind = self.state, msg.get_type()
        self.latest[kind] = msg
        breach = self.fence.absorb(msg, self._whereabouts)
        if breach is not None:
            self._tell("breach", len(self.fence.breaches()))
        if kind == "CAMERA_FEEDBACK":
            if msg.img_idx not in s.feedback:
                s.feedback[msg.img_idx] = FeedbackRecord(int(msg.img_idx), int(msg.time_usec), msg.lat / 1e7,
                                                         msg.lng / 1e7, float(msg.alt_msl), float(msg.alt_rel),
                                                         float(msg.roll), float(msg.pitch), float(msg.yaw))
                self._tell("photo", len(s.feedback))
        elif kind == "MISSION_ITEM_REACHED":
            if msg.seq not in s.reached:
                s.reached.append(int(msg.seq))
                self._tell("reached", int(msg.seq))
        elif kind == "MISSION_CURRENT":
            if msg.seq != s.current:
                s.current = int(msg.seq)
                self._tell("current", s.current)
            s.mission_state = int(getattr(msg, "mission_state", 0))
            s.seen_active |= s.mission_state == mavlink.MISSION_STATE_ACTIVE
        elif kind == "HEARTBEAT":
            s.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            s.seen_armed |= s.armed
        elif kind == "EXTENDED_SYS_STATE":
            s.landed_state = int(msg.landed_state)
        elif kind == "STATUSTEXT":
            s.texts.append((self.link.clock(), str(msg.text).rstrip("\0").strip()))
        elif kind == "GPS_RAW_INT" and getattr(msg, "h_acc", 0):
            s.gps_accuracy_m = (msg.h_acc / 1000.0, msg.v_acc / 1000.0)

    def _whereabouts(self) -> Whereabouts:
        pos = self.latest.get("GLOBAL_POSITION_INT")
        if pos is None:
            return Whereabouts(None, None, None, self.state.current, len(self.state.feedback))
        return Whereabouts(pos.lat / 1e7, pos.lon / 1e7, pos.relative_alt / 1000.0, self.state.current,
                           len(self.state.feedback))

    def _tell(self, event: str, value: int) -> None:
        if self.progress is not None:
            self.progress(event, value)

    def _wait(self, done: Callable[[object | None], bool], timeout_s: float, what: str):
        """Receive (absorbing everything) until `done(msg)`; LinkTimeout after `timeout_s`."""
        clock = self.link.clock
        deadline = clock() + timeout_s
        while clock() < deadline:
            msg = self.link.recv(min(0.2, max(0.0, deadline - clock())))
            if msg is not None:
                self._absorb(msg)
            if done(msg):
                return msg
            self.link.check_alive()
        raise LinkTimeout(f"flight: {what} did not happen within {timeout_s:.1f} s")

    def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG until acknowledged; VehicleRefused unless ACCEPTED, with what the vehicle
        said meanwhile (ArduPilot explains a refused arming in a STATUSTEXT, which may follow the ACK)."""
        p = list(params) + [0.0] * (7 - len(params))
        sysid, compid = self.link.target
        sent_at = self.link.clock()
        for confirmation in range(self.config.command_retries + 1):
            self.link.send(mavlink.MAVLink_command_long_message(sysid, compid, command, confirmation, *p))
            try:
                ack = self._wait(lambda m: m is not None and m.get_type() == "COMMAND_ACK" and m.command == command,
                                 self.config.command_timeout_s, f"COMMAND_ACK of command {command}")
            except LinkTimeout:
                continue
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                name = mavlink.enums["MAV_RESULT"][ack.result].name if ack.result in mavlink.enums["MAV_RESULT"] else ack.result
                said = self._said_since(sent_at, wait=command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
                raise VehicleRefused(f"vehicle refused command {mavlink.enums['MAV_CMD'][command].name}: {name}"
                                     + (f" (the vehicle said: {'; '.join(said[-3:])})" if said else ""))
            return
        raise LinkTimeout(f"vehicle never acknowledged command {mavlink.enums['MAV_CMD'][command].name} "
                          f"({self.config.command_retries + 1} tries, {self.config.command_timeout_s} s apart)")

    def _said_since(self, since: float, wait: bool) -> list[str]:
        """The vehicle's STATUSTEXTs since `since`; with `wait`, up to 0.5 s for one when none came yet."""
        def said() -> list[str]:
            return [text for t, text in self.state.texts if t >= since]
        if wait and not said():
            try:
                self._wait(lambda m: bool(said()), 0.5, "a STATUSTEXT")
            except LinkTimeout:
                pass
        return said()

    def request(self, msg_id: int, kind: str, optional: bool = False):
        """REQUEST_MESSAGE `msg_id` and return the `kind` message (None if `optional` and refused);
        requested again when the message does not follow the acknowledgement (a lossy link)."""
        self.latest.pop(kind, None)
        tries = self.config.command_retries + 1
        for _ in range(tries):
            try:
                self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id))
            except VehicleRefused:
                if optional:
                    return None
                raise
            if kind not in self.latest:
                try:
                    self._wait(lambda m: kind in self.latest, self.config.command_timeout_s, kind)
                except LinkTimeout:
                    continue
            return self.latest[kind]
        raise LinkTimeout(f"flight: the vehicle acknowledged the request for {kind} but never sent it "
                          f"({tries} requests, {self.config.command_timeout_s} s apart)")

    def _fence_enabled(self, fresh: bool) -> bool:
        """Whether SYS_STATUS (the next one, if `fresh`) says the geofence is present and enabled."""
        if fresh:
            self.latest.pop("SYS_STATUS", None)
        tries = self.config.command_timeout_s * (self.config.command_retries + 1)
        if "SYS_STATUS" not in self.latest:
            self._wait(lambda m: "SYS_STATUS" in self.latest, tries, "a SYS_STATUS (the geofence's state)")
        status = self.latest["SYS_STATUS"]
        bit = mavlink.MAV_SYS_STATUS_GEOFENCE
        return bool(status.onboard_control_sensors_present & bit and status.onboard_control_sensors_enabled & bit)

    def enforce_fence(self) -> None:
        """Before arming: a geofence that ArduPilot keeps but does not act on (FENCE_ENABLE 0, its
        default) is no fence, so it is enabled for this flight with MAV_CMD_DO_FENCE_ENABLE (as
        MAVProxy's `fence enable`; the stored FENCE_ENABLE is left as it is), and SYS_STATUS must
        then report it enabled; otherwise `FenceNotEnforced`, with nothing in the air."""
        if self._fence_enabled(fresh=False):
            logger.info("the vehicle enforces its geofence")
            return
        why = "SYS_STATUS still reports it disabled (FENCE_ACTION 0 only reports a breach)"
        try:
            self.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1.0)
            if self._fence_enabled(fresh=True):
                logger.info("geofence enabled for this flight (MAV_CMD_DO_FENCE_ENABLE; FENCE_ENABLE unchanged)")
                return
        except VehicleRefused as exc:
            why = str(exc)
        raise FenceNotEnforced(f"not flying: the vehicle holds the uploaded geofence but does not enforce it, and "
                               f"enabling it failed: {why}. Set FENCE_ENABLE 1 (and a FENCE_ACTION) on the vehicle, "
                               "or fly it as it is with --fence-as-is")

    # -- the flight ------------------------------------------------------------------------------
    def run(self) -> FlightLog:
        home_msg = self.request(mavlink.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")
        home = (home_msg.latitude / 1e7, home_msg.longitude / 1e7, home_msg.altitude / 1000.0)
        cam_msg = self.request(mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION, "CAMERA_INFORMATION", optional=True)
        camera = None
        if cam_msg is not None and cam_msg.sensor_size_h > 0 and cam_msg.resolution_h > 0:
            camera = CameraInfo(float(cam_msg.focal_length), float(cam_msg.sensor_size_h), float(cam_msg.sensor_size_v),
                                int(cam_msg.resolution_h), int(cam_msg.resolution_v))
        self.request(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, "GPS_RAW_INT", optional=True)
        if self.config.enforce_fence:
            self.enforce_fence()
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        logger.info("armed; starting the mission")
        self.command(mavlink.MAV_CMD_MISSION_START, 0.0, 0.0)
        s = self.state
        self._wait(lambda m: (s.seen_active and s.mission_state == mavlink.MISSION_STATE_COMPLETE)
                   or (s.seen_armed and not s.armed),
                   self.config.timeout_s, "the end of the mission")
        ended = "mission"
        if s.armed:
            ended = self.config.end
            self.fence.following = False  # what the vehicle does now, it does because rig said so
            self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH if ended == "rtl" else mavlink.MAV_CMD_NAV_LAND)
            logger.info("mission complete: %s", "returning to launch" if ended == "rtl" else "landing")
            self._wait(lambda m: s.seen_armed and not s.armed and s.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                       self.config.timeout_s, "landing and disarming")
        breaches = self.fence.breaches()
        responses = [b for b in breaches if b.left_the_mission]
        if responses:
            ended = f"fence breach, {' then '.join(responses[0].modes)}"
        logger.info("flight done: %d photos, %d items reached, %d geofence breaches", len(s.feedback), len(s.reached),
                    len(breaches))
        return FlightLog(home, tuple(s.feedback[k] for k in sorted(s.feedback)), tuple(s.reached), s.gps_accuracy_m,
                         camera, ended, breaches)


def fly(link: MavLink, config: FlightConfig = FlightConfig(),
        progress: Callable[[str, int], None] | None = None) -> FlightLog:
    """Fly the vehicle's current mission and return what it reported."""
    flight = Flight(link, config, progress)
    try:
        return flight.run()
    except LinkLost as exc:
        s = flight.state
        breaches = flight.fence.breaches()
        after = f", after the vehicle reported: {breaches[-1].headline()}" if breaches else ""
        raise LinkLost(f"{exc}; during the flight (at item {s.current}, {len(s.feedback)} photos reported{after}): the "
                       "vehicle goes on under its own failsafe, its photos stay on its card") from None
