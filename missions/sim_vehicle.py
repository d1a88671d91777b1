"""The simulated vehicle: a MAVLink 2 autopilot on UDP loopback that the real ground code (and MAVSDK)
talk to. One background thread receives datagrams, runs the mission server and the flight model
(`sim_autopilot`) at `time_scale` times real time, sends telemetry, answers commands, and renders a
photo of the grass field for every camera exposure onto its "SD card" directory (`sim_card`); a second thread
sends the heartbeats, so that, as on an autopilot's scheduler, a slow photo does not silence them
(the flight model waits for the photo, so every photo is on the card when the vehicle lands).

Fault injection happens on the datagrams, seeded: loss in each direction, duplication, reordering
(a datagram held back until the next one), and a link that drops (`sim_link_up = False`, or after
the n-th uploaded item with `sim_drop_link_after_item`). Hooks for tests are prefixed `sim_`;
`sim_gust` blows the vehicle off its track (out of its geofence, say).

It keeps ArduPilot's fence parameters (`sim_params`, PARAM_SET / PARAM_REQUEST_READ) and acts on the
uploaded geofence as ArduCopter does (`sim_fence`): FENCE_STATUS with the telemetry while the fence
is enabled and at once on a breach, the geofence bit of SYS_STATUS, a STATUSTEXT, and the response
(RTL by default) seen in the heartbeat's mode.
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from missions.items import MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_INT, MissionItem, deg_to_e7
from missions.link import mavlink
from missions.sim_autopilot import MODE_AUTO, Autopilot, ShotTruth, SimVehicleParams, Trigger
from missions.sim_card import SimCard
from missions.sim_fence import ACTION_REPORT_ONLY, Fence, mavlink_breach_type, polygons_from_items
from missions.sim_field import GrassField, drone_camera
from missions.sim_mission_server import MissionServer
from missions.sim_params import SimParams

logger = logging.getLogger(__name__)

SIM_STEP_S = 0.02  # sim-time step of the flight model


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """Datagram faults, each a probability per datagram: `loss_rx` (to the vehicle), `loss_tx` (from
    it), `duplicate`, `reorder`."""

    loss_rx: float = 0.0
    loss_tx: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss_rx", "loss_tx", "duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"LinkFaults.{name} must be in [0, 1), got {getattr(self, name)}")


def parse_sim_url(url: str) -> tuple[str, str, int]:
    """The sim vehicle's --connect URL as (mode, host, port); ValueError naming what is wrong."""
    m = re.fullmatch(r"(udpin|udpout):([^:]+):(\d{1,5})", url.strip())
    if not m or int(m[3]) > 65535:
        raise ValueError(f"{url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT (port 0..65535)")
    return m[1], m[2], int(m[3])


class SimVehicle:
    """Start with `start()` (or as a context manager); `port` is the bound UDP port."""

    def __init__(self, url: str = "udpin:127.0.0.1:0", *, params: SimVehicleParams = SimVehicleParams(),
                 rng: np.random.Generator | None = None, faults: LinkFaults = LinkFaults(), time_scale: float = 1.0,
                 field: GrassField | None = None, photo_dir: str | Path | None = None,
                 signing_key: bytes | None = None, system_id: int = 1, max_items: int = 1000,
                 request_timeout_s: float = 0.3, heartbeat_interval_s: float = 1.0,
                 parameters: Mapping[str, float] | None = None) -> None:
        if time_scale < 1:
            raise ValueError(f"time_scale must be >= 1, got {time_scale}")
        self.mode_url, host, port = parse_sim_url(url)
        self.parameters = SimParams(parameters)  # before the socket: a bad name is refused with nothing open
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.faults = faults
        self.time_scale = float(time_scale)
        self.field = field
        self.photo_dir = Path(photo_dir) if photo_dir is not None else None
        self.intrinsics, self.focal_length_mm, self.sensor_height_mm = drone_camera()
        self.heartbeat_interval_s = heartbeat_interval_s
        self.sim_link_up = True
        self.sim_drop_link_after_item: int | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.mode_url == "udpin":
            self._sock.bind((host, port))
            self._peer: tuple[str, int] | None = None
        else:
            self._sock.bind(("127.0.0.1", 0))
            self._peer = (host, port)
        self.port = self._sock.getsockname()[1]
        self._sock.settimeout(0.005)
        self._mav = mavlink.MAVLink(_Sink(self), srcSystem=system_id, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self._mav.robust_parsing = True
        if signing_key is not None:
            s = self._mav.signing
            s.secret_key, s.sign_outgoing, s.link_id = signing_key, True, 0
            s.timestamp = int((max(time.time(), 1420070400) - 1420070400) * 100_000)
        self.fence = Fence(self.parameters.values)
        self.autopilot = Autopilot(params, np.random.default_rng(self.rng.integers(2**63)), fence=self.fence)
        self.server = MissionServer(self._send, time.monotonic, self._home_item, max_items, request_timeout_s)
        self.server.sim_on_item = self._on_item_hook
        self._epoch_unix_s = time.time()
        self.card = SimCard(field, self.photo_dir, self.intrinsics, self.focal_length_mm, np.random.default_rng(
            self.rng.integers(2**63)), self._epoch_unix_s, params.camera_clock_offset_s) if field is not None else None
        self._held: bytes | None = None
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._beat_thread: threading.Thread | None = None
        self._pending_photos: list[ShotTruth] = []
        self._stop = threading.Event()
        self.sent_feedback = 0

    # -- lifetime --------------------------------------------------------------------------------
    def start(self) -> "SimVehicle":
        if self.card is not None:
            self.card.open()
        self._thread = threading.Thread(target=self._run, name="sim-vehicle", daemon=True)
        self._thread.start()
        self._beat_thread = threading.Thread(target=self._beat, name="sim-vehicle-heartbeat", daemon=True)
        self._beat_thread.start()
        logger.info("sim vehicle on %s port %d (time x%.0f)", self.mode_url, self.port, self.time_scale)
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in (self._thread, self._beat_thread):
            if thread is not None:
                thread.join(timeout=5.0)
        self._sock.close()

    def __enter__(self) -> "SimVehicle":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def sim_shots(self) -> list[ShotTruth]:
        """The true exposures so far (hidden truth for tests)."""
        with self._lock:
            return list(self.autopilot.shots)

    @property
    def photos_written(self) -> list[Path]:
        return self.card.photos_written if self.card is not None else []

    @property
    def sim_mission(self) -> tuple[MissionItem, ...]:
        with self._lock:
            return self.server.mission

    @property
    def sim_fence(self) -> tuple[MissionItem, ...]:
        with self._lock:
            return self.server.fence

    def sim_truth(self) -> tuple[float, int, np.ndarray]:
        """(sim time s, flight mode, true position (3,) ENU m at home): hidden truth for tests."""
        with self._lock:
            return self.autopilot.time_s, self.autopilot.mode, self.autopilot.position_enu_m.copy()

    def sim_gust(self, east_m_s: float, north_m_s: float, duration_s: float) -> None:
        """Test hook: a wind the vehicle cannot hold against, for `duration_s` of sim time."""
        with self._lock:
            self.autopilot.sim_gust((east_m_s, north_m_s), duration_s)

    # -- datagrams -------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        self._mav.send(msg)

    def _datagram_out(self, data: bytes) -> None:
        if not self.sim_link_up or self._peer is None or self.rng.random() < self.faults.loss_tx:
            return
        copies = 2 if self.rng.random() < self.faults.duplicate else 1
        if self._held is None and self.rng.random() < self.faults.reorder:
            self._held = data
            return
        for _ in range(copies):
            self._sock.sendto(data, self._peer)
        if self._held is not None:
            held, self._held = self._held, None
            self._sock.sendto(held, self._peer)

    def _datagram_in(self, data: bytes, addr: tuple[str, int]) -> None:
        if not self.sim_link_up or self.rng.random() < self.faults.loss_rx:
            return
        if self.mode_url == "udpin" and self._peer != addr:
            first = self._peer is None
            self._peer = addr
            if first:
                self._heartbeat()
        copies = 2 if self.rng.random() < self.faults.duplicate else 1
        for _ in range(copies):
            msgs = self._mav.parse_buffer(data) or []
            for msg in msgs:
                if msg.get_type() != "BAD_DATA":
                    self._handle(msg)

    def _on_item_hook(self, seq: int) -> None:
        if self.sim_drop_link_after_item is not None and seq >= self.sim_drop_link_after_item:
            self.sim_link_up = False
            logger.info("sim vehicle: link dropped at uploaded item %d", seq)

    # -- main loop -------------------------------------------------------------------------------
    def _beat(self) -> None:
        """Heartbeats every `heartbeat_interval_s`, whatever the main loop is doing."""
        while True:
            with self._lock:
                self._heartbeat()
            if self._stop.wait(self.heartbeat_interval_s):
                return

    def _run(self) -> None:
        next_telemetry = time.monotonic()
        last = time.monotonic()
        sim_debt = 0.0
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65536)
                with self._lock:
                    self._datagram_in(data, addr)
            except (TimeoutError, socket.timeout):
                pass
            except OSError:
                if self._stop.is_set():
                    return
                raise
            now = time.monotonic()
            sim_debt = min(sim_debt + (now - last) * self.time_scale, 50 * SIM_STEP_S)
            last = now
            with self._lock:
                self.server.tick()
                while sim_debt >= SIM_STEP_S:
                    self.autopilot.step(SIM_STEP_S)
                    sim_debt -= SIM_STEP_S
                    self._flush_events()
                if now >= next_telemetry:
                    next_telemetry = now + 0.25
                    self._telemetry()
            while self._pending_photos:  # outside the lock: the heartbeats go on meanwhile
                shot = self._pending_photos.pop(0)
                if self.card is not None:
                    self.card.write(shot)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind.startswith("MISSION_"):
            if kind == "MISSION_SET_CURRENT":
                self.autopilot.current_seq = int(msg.seq)
                self._mission_current()
                return
            before = self.server.generation
            self.server.handle(msg)
            if self.server.generation != before:
                self.autopilot.mission = self.server.mission
                self.fence.set_polygons(polygons_from_items(
                    self.server.fence, lambda lat, lon: self.autopilot.geodetic_to_enu(lat, lon, 0.0)))
        elif kind == "COMMAND_LONG":
            self._command(msg)
        elif kind in ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST"):
            replies, changed = self.parameters.handle(msg)
            if changed == "FENCE_ENABLE":
                self.fence.enable(bool(self.parameters.values["FENCE_ENABLE"]))
            for reply in replies:
                self._send(reply)

    def _command(self, msg) -> None:
        ap, cmd, ok = self.autopilot, int(msg.command), True
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            ok = ap.arm(msg.param1 >= 0.5, force=abs(msg.param2 - 21196) < 0.5)
        elif cmd == mavlink.MAV_CMD_MISSION_START:
            ok = ap.start_mission(int(msg.param1))
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ok = ap.armed
            if ok:
                ap.return_to_launch()
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            ok = ap.armed
            if ok:
                ap.land()
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            ok = self._send_requested(int(msg.param1))
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            ap.mode = int(msg.param2)
        elif cmd == mavlink.MAV_CMD_DO_FENCE_ENABLE:
            ok = int(msg.param1) in (0, 1)
            if ok:
                self.fence.enable(bool(int(msg.param1)))
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
            self._send(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            return
        result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
        self._send(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _send_requested(self, msg_id: int) -> bool:
        if msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            w, h = self.intrinsics.width_px, self.intrinsics.height_px
            sensor_w = self.sensor_height_mm * w / h
            self._send(mavlink.MAVLink_camera_information_message(
                self._boot_ms(), b"rig-sim".ljust(32, b"\0"), b"grass-cam".ljust(32, b"\0"), 1, self.focal_length_mm,
                sensor_w, self.sensor_height_mm, w, h, 0, mavlink.CAMERA_CAP_FLAGS_CAPTURE_IMAGE, 0, b"", 0, 0))
            return True
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            p = self.params
            self._send(mavlink.MAVLink_home_position_message(deg_to_e7(p.home_lat_deg), deg_to_e7(p.home_lon_deg),
                                                             int(round(p.home_alt_msl_m * 1000)), 0, 0, 0,
                                                             [1, 0, 0, 0], 0, 0, 0, 0))
            return True
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            self._gps_raw()
            return True
        return False

    # -- telemetry -------------------------------------------------------------------------------
    def _boot_ms(self) -> int:
        return int(self.autopilot.time_s * 1000) & 0xFFFFFFFF

    def _home_item(self) -> MissionItem:
        p = self.params
        return MissionItem(seq=0, command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL_INT,
                           x=deg_to_e7(p.home_lat_deg), y=deg_to_e7(p.home_lon_deg), z=p.home_alt_msl_m)

    def _heartbeat(self) -> None:
        ap = self.autopilot
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
        state = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
        self._send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                     base, ap.mode, state, 3))

    def _mission_current(self) -> None:
        ap = self.autopilot
        if not ap.mission:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif ap.mission_complete:
            state = mavlink.MISSION_STATE_COMPLETE
        elif ap.mode == MODE_AUTO and ap.armed:
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        self._send(mavlink.MAVLink_mission_current_message(ap.current_seq, len(ap.mission), state, 0))

    def _gps_raw(self) -> None:
        h_mm, v_mm = (int(round(a * 1000)) for a in self.params.reported_accuracy_m)
        lat, lon, alt = self.autopilot.enu_to_geodetic(self.autopilot.estimate_enu_m())
        self._send(mavlink.MAVLink_gps_raw_int_message(self._time_usec(), 6, deg_to_e7(lat), deg_to_e7(lon),
                                                       int(alt * 1000), 70, 90, 0, 0, 20, 0, h_mm, v_mm, 0, 0, 0))

    def _telemetry(self) -> None:
        ap = self.autopilot
        lat, lon, alt = ap.enu_to_geodetic(ap.position_enu_m)
        self._send(mavlink.MAVLink_global_position_int_message(
            self._boot_ms(), deg_to_e7(lat), deg_to_e7(lon), int(alt * 1000), int(ap.position_enu_m[2] * 1000),
            0, 0, 0, int(ap.yaw_deg * 100) % 36000))
        landed = mavlink.MAV_LANDED_STATE_IN_AIR if ap.in_air else mavlink.MAV_LANDED_STATE_ON_GROUND
        self._send(mavlink.MAVLink_extended_sys_state_message(0, landed))
        self._mission_current()
        self._gps_raw()
        self._sys_status()
        if self.fence.enabled:
            self._fence_status()

    def _sys_status(self) -> None:
        """SYS_STATUS with the geofence bit as ArduPilot sets it: present when a fence exists,
        enabled when enabled and not report-only, unhealthy while breached."""
        bit, fence = mavlink.MAV_SYS_STATUS_GEOFENCE, self.fence
        present = bit if fence.present() else 0
        enabled = present if fence.enabled and fence.action != ACTION_REPORT_ONLY else 0
        health = present if not fence.breaches else 0
        self._send(mavlink.MAVLink_sys_status_message(present, enabled, health, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0))

    def _fence_status(self) -> None:
        fence = self.fence
        self._send(mavlink.MAVLink_fence_status_message(
            int(fence.breaches != 0), fence.breach_count, mavlink_breach_type(fence.breaches),
            int(fence.breach_time_s * 1000) & 0xFFFFFFFF, mavlink.FENCE_MITIGATE_UNKNOWN))

    def _time_usec(self) -> int:
        return int((self._epoch_unix_s + self.autopilot.time_s) * 1e6)

    def _flush_events(self) -> None:
        events, self.autopilot.events = self.autopilot.events, []
        for event in events:
            if event[0] == "reached":
                self._send(mavlink.MAVLink_mission_item_reached_message(event[1]))
            elif event[0] == "current":
                self._mission_current()
            elif event[0] == "trigger":
                self._feedback(event[1])
            elif event[0] == "exposure":
                self._pending_photos.append(event[1])
            elif event[0] == "landed":
                self._heartbeat()
            elif event[0] == "text":
                self._send(mavlink.MAVLink_statustext_message(event[1], event[2].encode()[:50], 0, 0))
            elif event[0] == "fence":
                self._fence_status()

    def _feedback(self, trig: Trigger) -> None:
        self.sent_feedback += 1
        self._send(mavlink.MAVLink_camera_feedback_message(
            int((self._epoch_unix_s + trig.time_s) * 1e6), 0, 0, trig.img_idx, deg_to_e7(trig.lat_deg),
            deg_to_e7(trig.lon_deg), float(trig.alt_msl_m), float(trig.alt_rel_m), 0.0, 0.0, float(trig.yaw_deg),
            self.focal_length_mm, mavlink.CAMERA_FEEDBACK_PHOTO, trig.img_idx))


class _Sink:
    """pymavlink's MAVLink writes each packed message here: one UDP datagram per message."""

    def __init__(self, vehicle: SimVehicle) -> None:
        self.vehicle = vehicle

    def write(self, data: bytes) -> None:
        self.vehicle._datagram_out(bytes(data))
