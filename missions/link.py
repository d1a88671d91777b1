"""The ground side of a MAVLink link (pymavlink): open a connection URL, wait for the vehicle's
heartbeat, send our own GCS heartbeat once a second, receive the target vehicle's messages, notice a
lost link, and optionally sign every message (MAVLink 2 signing with a 32-byte key file).

Everything is single-threaded: heartbeats are sent from `recv`, so a caller that keeps receiving
keeps the link alive, and tests inject the clock.
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2 framing (signing, extensions)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from missions.errors import LinkLost, LinkTimeout, MissionError  # noqa: E402

logger = logging.getLogger(__name__)

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
_URL = re.compile(r"^(?P<scheme>udpin|udpout|udp|tcp|tcpin):(?P<host>[^:]+):(?P<port>\d{1,5})$")


class LinkOpenError(OSError, MissionError):
    """The connection URL is malformed or its socket / serial port cannot be opened."""


@dataclass(frozen=True, slots=True)
class ConnectSpec:
    """A parsed `--connect` URL: `device` as pymavlink takes it, `baud` for serial ports."""

    url: str
    device: str
    baud: int | None = None


def parse_connect_url(url: str) -> ConnectSpec:
    """`udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT` or `/dev/ttyX[,BAUD]` (default 57600)."""
    url = url.strip()
    m = _URL.match(url)
    if m:
        if not 0 <= int(m["port"]) <= 65535:
            raise LinkOpenError(f"--connect {url!r}: port {m['port']} is outside 0..65535")
        return ConnectSpec(url, url)
    if url.startswith("/dev/") or re.match(r"^COM\d+", url):
        device, _, baud = url.partition(",")
        if baud and not baud.isdigit():
            raise LinkOpenError(f"--connect {url!r}: baud rate {baud!r} is not a number")
        return ConnectSpec(url, device, int(baud) if baud else 57600)
    raise LinkOpenError(
        f"--connect {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/ttyX,BAUD")


def read_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key from a file: 32 raw bytes or 64 hex digits (whitespace ignored)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LinkOpenError(f"signing key {path}: cannot read: {exc.strerror}") from None
    text = data.strip()
    if len(text) == 64 and re.fullmatch(rb"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text.decode("ascii"))
    if len(data) == 32:
        return data
    raise LinkOpenError(f"signing key {path}: expected 32 raw bytes or 64 hex digits, got {len(data)} bytes")


@dataclass(frozen=True, slots=True)
class VehicleInfo:
    """Who answered: MAVLink system and component ids, MAV_TYPE and MAV_AUTOPILOT of its heartbeat."""

    system_id: int
    component_id: int
    mav_type: int
    autopilot: int

    @property
    def is_ardupilot(self) -> bool:
        """ArduPilot keeps mission item 0 as the home position (it rewrites it)."""
        return self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


class MavLink:
    """A GCS connection to one vehicle. Use as a context manager; `open()` blocks until the vehicle's
    heartbeat arrives (LinkTimeout otherwise). The link is lost when nothing has come from the
    vehicle for `heartbeat_timeout_s`: any of its messages proves the link, so a lossy radio that
    drops a few heartbeats while the mission transfer's messages get through is not declared lost."""

    def __init__(self, url: str, *, signing_key: bytes | None = None, heartbeat_timeout_s: float = 3.0,
                 clock: Callable[[], float] = time.monotonic, source_system: int = GCS_SYSTEM_ID,
                 source_component: int = GCS_COMPONENT_ID) -> None:
        self.spec = parse_connect_url(url)
        self.signing_key = signing_key
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.clock = clock
        self.source_system = source_system
        self.source_component = source_component
        self.vehicle: VehicleInfo | None = None
        self._conn = None
        self._last_heard = -float("inf")
        self.vehicle_signs = False  # a message of the vehicle's came signed (MAVLink 2 signing)
        self._next_heartbeat_tx = -float("inf")

    # -- lifetime --------------------------------------------------------------------------------
    def open(self, wait_heartbeat_s: float = 10.0) -> VehicleInfo:
        kw = {"baud": self.spec.baud} if self.spec.baud else {}
        try:
            self._conn = mavutil.mavlink_connection(self.spec.device, source_system=self.source_system,
                                                    source_component=self.source_component, **kw)
        except OSError as exc:
            raise LinkOpenError(f"--connect {self.spec.url}: cannot open: {exc.strerror or exc}") from None
        except Exception as exc:  # pymavlink raises bare Exceptions for bad devices
            raise LinkOpenError(f"--connect {self.spec.url}: cannot open: {exc}") from None
        if self.signing_key is not None:
            self._conn.setup_signing(self.signing_key, sign_outgoing=True)
        try:
            self.vehicle = self._wait_vehicle(wait_heartbeat_s)
        except BaseException:
            self.close()
            raise
        logger.info("vehicle %d/%d on %s (autopilot %d, type %d)", self.vehicle.system_id,
                    self.vehicle.component_id, self.spec.url, self.vehicle.autopilot, self.vehicle.mav_type)
        return self.vehicle

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> "MavLink":
        if self._conn is None:
            self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- traffic ---------------------------------------------------------------------------------
    @property
    def mav(self) -> "mavlink.MAVLink":
        """The pymavlink encoder (for building messages)."""
        return self._require().mav

    @property
    def target(self) -> tuple[int, int]:
        """(system id, component id) of the vehicle."""
        if self.vehicle is None:
            raise MissionError("link is not open: no vehicle yet")
        return self.vehicle.system_id, self.vehicle.component_id

    def send(self, msg) -> None:
        """Send one pymavlink message object."""
        conn = self._require()
        logger.debug("tx %s", msg)
        conn.mav.send(msg)

    def recv(self, timeout_s: float) -> object | None:
        """The next message from the vehicle within `timeout_s`, or None. Sends our heartbeat when due
        and keeps track of the vehicle's."""
        conn = self._require()
        deadline = self.clock() + max(0.0, timeout_s)
        while True:
            self._heartbeat_if_due()
            remaining = deadline - self.clock()
            msg = conn.recv_match(blocking=True, timeout=max(0.0, min(remaining, 0.1)))
            if msg is not None and msg.get_type() != "BAD_DATA":
                if self.vehicle is None or msg.get_srcSystem() == self.vehicle.system_id:
                    if self.vehicle is not None:
                        self._last_heard = self.clock()
                    header = getattr(msg, "_header", None)
                    if header is not None and getattr(header, "incompat_flags", 0) & mavlink.MAVLINK_IFLAG_SIGNED:
                        self.vehicle_signs = True
                    logger.debug("rx %s", msg)
                    return msg
            if self.clock() >= deadline:
                return None

    def signing_hint(self) -> str | None:
        """Why the vehicle may be ignoring us: it signs its messages and this link does not."""
        if self.vehicle_signs and self.signing_key is None:
            return ("the vehicle signs its messages (MAVLink 2 signing) and ignores unsigned ones: "
                    "give --signing-key with its key")
        return None

    def check_alive(self) -> None:
        """Raise LinkLost if nothing has come from the vehicle for `heartbeat_timeout_s`."""
        silent_s = self.clock() - self._last_heard
        if silent_s > self.heartbeat_timeout_s:
            raise LinkLost(f"link to vehicle on {self.spec.url} lost: no message from it for {silent_s:.1f} s "
                           "(not even its heartbeat)")

    # -- internals -------------------------------------------------------------------------------
    def _require(self):
        if self._conn is None:
            raise MissionError(f"link {self.spec.url} is not open")
        return self._conn

    def _heartbeat_if_due(self) -> None:
        now = self.clock()
        if now >= self._next_heartbeat_tx:
            self._next_heartbeat_tx = now + 1.0
            self._conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                          mavlink.MAV_STATE_ACTIVE)

    def _wait_vehicle(self, wait_s: float) -> VehicleInfo:
        deadline = self.clock() + wait_s
        while self.clock() < deadline:
            msg = self.recv(min(0.2, max(0.0, deadline - self.clock())))
            if msg is None or msg.get_type() != "HEARTBEAT":
                continue
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                continue
            self._last_heard = self.clock()
            return VehicleInfo(msg.get_srcSystem(), msg.get_srcComponent(), msg.type, msg.autopilot)
        hint = " (is the key right? a signing vehicle ignores unsigned or wrongly signed messages)" \
            if self.signing_key is not None else ""
        raise LinkTimeout(f"no vehicle heartbeat on {self.spec.url} within {wait_s:.1f} s{hint}")
