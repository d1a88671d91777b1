"""`DynamixelBus`: driver for a chain of Dynamixel X-series servos (Protocol 2.0) over
dynamixel-sdk (PortHandler + Protocol 2.0 PacketHandler, GroupSyncWrite / GroupSyncRead).

Angles are joint angles in rad (count 2048 = 0 rad, see `control_table`). The port is opened by
`open()` (or the context manager), never by the constructor. Every failure raises a `rig.core.errors`
exception naming the servo id and the operation:

- no / incomplete status packet -> `DeviceTimeout`; bad CRC -> `ChecksumError` (reads, pings and
  sync reads are retried `read_retries` times first);
- the port cannot be written or read (OSError, pyserial errors, COMM_TX_FAIL) -> `PortLost`;
- a status packet with the alert bit (0x80) -> the servo's Hardware Error Status is read and
  `HardwareFault(code=bits)` is raised ("servo 2 hardware error: overheating, overload");
- any other status error number -> `DeviceError(code=number)`.

The packet timeout is `timeout_s` plus the transmission time of the expected reply (the sdk's own
rule with `timeout_s` in place of twice the USB latency timer).
"""

from __future__ import annotations

import logging
import math
import termios
import time
from collections.abc import Callable
from types import TracebackType
from typing import TypeVar

from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler
from dynamixel_sdk.robotis_def import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    COMM_TX_FAIL,
)

from rig.devices.dynamixel.control_table import (
    MAX_SERVO_ID,
    REGISTERS,
    ControlTable,
    OperatingMode,
    counts_to_rad,
    decode_value,
    encode_value,
    hardware_error_names,
    rad_s2_to_acceleration_units,
    rad_s_to_velocity_units,
    rad_to_counts,
)
from rig.devices.dynamixel.limits import EXTENDED_RANGE_COUNTS, limits_to_counts, profile_units
from rig.devices.dynamixel.packet import ALERT_BIT, StatusError
from rig.devices.dynamixel.replies import read_status
from rig.core.errors import (
    ChecksumError,
    ConfigError,
    DeviceError,
    DeviceTimeout,
    HardwareFault,
    LimitError,
    PortLost,
    RigError,
)

logger = logging.getLogger(__name__)

SUPPORTED_BAUDRATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
                       921600, 1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000)
_STATE_ADDRESS = int(ControlTable.MOVING)  # Moving(122) .. Present Position(132..135)
_STATE_LENGTH = int(ControlTable.PRESENT_POSITION) + 4 - _STATE_ADDRESS
_T = TypeVar("_T")


def hardware_fault(servo_id: int, bits: int, when: str) -> HardwareFault:
    """The fault for a servo whose Hardware Error Status reads `bits`, naming the set bits and
    when it was seen (the driver's alert check and the safety watch raise the same text)."""
    names = ", ".join(hardware_error_names(bits)) or "no bits set"
    return HardwareFault(f"servo {servo_id} hardware error: {names} (status 0x{bits:02X}, {when})", code=bits)


class _PortHandler(PortHandler):
    """sdk PortHandler whose packet timeout uses `timeout_ms` instead of 2 x LATENCY_TIMER + 2."""

    def __init__(self, port_name: str, timeout_ms: float):
        super().__init__(port_name)
        self._timeout_ms = timeout_ms

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - sdk API
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self._timeout_ms


class DynamixelBus:
    """Servos `ids` on serial port `port` at `baudrate`; `timeout_s` per status packet;
    `read_retries` extra attempts for reads that time out or arrive corrupted."""

    def __init__(self, port: str, baudrate: int, ids: tuple[int, ...], timeout_s: float,
                 read_retries: int = 1):
        if baudrate not in SUPPORTED_BAUDRATES:
            raise ConfigError(f"Dynamixel bus {port}: baudrate {baudrate} not supported by "
                              f"dynamixel-sdk (one of {SUPPORTED_BAUDRATES})")
        ids = tuple(int(i) for i in ids)
        if not ids or len(set(ids)) != len(ids) or any(not 0 <= i <= MAX_SERVO_ID for i in ids):
            raise ConfigError(f"Dynamixel bus {port}: servo ids must be distinct values in "
                              f"0..{MAX_SERVO_ID}, got {ids}")
        if not timeout_s > 0:
            raise ConfigError(f"Dynamixel bus {port}: timeout_s must be > 0, got {timeout_s}")
        if read_retries < 0:
            raise ConfigError(f"Dynamixel bus {port}: read_retries must be >= 0, got {read_retries}")
        self.port = port
        self.baudrate = baudrate
        self.ids = ids
        self.timeout_s = float(timeout_s)
        self.read_retries = int(read_retries)
        self._port: _PortHandler | None = None
        self._ph = PacketHandler(2.0)
        self._lost: str | None = None
        self._mode: OperatingMode | None = None
        self._limits_counts: dict[int, tuple[int, int]] = {}
        self._in_sync = False  # between a sync read's instruction and its replies
        self.last_present_rad: dict[int, float] | None = None  # the last positions read

    # --- lifecycle ------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> DynamixelBus:
        if self._port is not None:
            return self
        handler = _PortHandler(self.port, self.timeout_s * 1000.0)
        handler.baudrate = self.baudrate
        try:
            handler.openPort()
        except (OSError, termios.error) as exc:
            raise PortLost(f"cannot open Dynamixel port {self.port}: {exc}") from exc
        self._port = handler
        self._lost = None
        logger.debug("opened Dynamixel port %s at %d baud, ids %s", self.port, self.baudrate,
                     self.ids)
        return self

    def close(self) -> None:
        """Close the port (idempotent; tolerates a port that has vanished)."""
        if self._port is None:
            return
        try:
            self._port.closePort()
        except (OSError, termios.error) as exc:
            logger.debug("closing lost port %s: %s", self.port, exc)
        self._port = None
        logger.debug("closed Dynamixel port %s", self.port)

    def __enter__(self) -> DynamixelBus:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # --- public operations ----------------------------------------------------------------
    def ping_all(self) -> dict[int, int]:
        """Ping every servo; returns id -> model number."""
        models = {}
        for sid in self.ids:
            def attempt(sid: int = sid) -> int:
                model, result, error = self._sdk("ping", sid,
                                                 lambda: self._ph.ping(self._handler(), sid))
                self._check("ping", sid, result, error)
                return model
            models[sid] = self._retry(attempt)
        logger.debug("ping %s: models %s", self.port, models)
        return models

    def configure(self, *, operating_mode: OperatingMode = OperatingMode.POSITION,
                  profile_velocity_rad_s: float, profile_acceleration_rad_s2: float,
                  position_limits_rad: dict[int, tuple[float, float]] | None = None,
                  safe_pose_rad: dict[int, float] | None = None,
                  move_timeout_s: float = 10.0) -> dict[int, list[str]]:
        """Set Operating Mode and (optionally) Min/Max Position Limit (EEPROM), then the profile
        (RAM; 0 = as fast as possible). Returns the EEPROM registers written per servo.

        The EEPROM values are read first and only those that differ are written, so a
        configured arm keeps its torque (an X-series servo accepts EEPROM writes only with
        torque off, and a tilt joint without torque drops under gravity). When a write is
        needed on a servo whose torque is on, the arm first moves to `safe_pose_rad` (where
        it rests without torque), then that servo's torque goes off for the write and back on.

        The position limits used by `set_goal_positions_rad` are read back from the servos
        (Min/Max Position Limit) in position mode; in the extended modes they are
        `position_limits_rad` where given, else the +-256 rev range."""
        mode = OperatingMode(operating_mode)
        velocity_units = profile_units(
            "profile velocity", profile_velocity_rad_s, "rad/s",
            rad_s_to_velocity_units(profile_velocity_rad_s)
            if math.isfinite(profile_velocity_rad_s) else math.nan)
        accel_units = profile_units(
            "profile acceleration", profile_acceleration_rad_s2, "rad/s^2",
            rad_s2_to_acceleration_units(profile_acceleration_rad_s2)
            if math.isfinite(profile_acceleration_rad_s2) else math.nan)
        limits = limits_to_counts(position_limits_rad or {}, mode, self.ids, self.port)
        writes: dict[int, list[tuple[ControlTable, int]]] = {}
        for sid in self.ids:
            wanted = [(ControlTable.OPERATING_MODE, int(mode))]
            if sid in limits:
                wanted += [(ControlTable.MAX_POSITION_LIMIT, limits[sid][1]),
                           (ControlTable.MIN_POSITION_LIMIT, limits[sid][0])]
            diff = [(reg, v) for reg, v in wanted if self._read(sid, reg, allow_alert=True) != v]
            if diff:
                writes[sid] = diff
        torque_on = {sid: self._read(sid, ControlTable.TORQUE_ENABLE, allow_alert=True) == 1 for sid in writes}
        if any(torque_on.values()) and self._limits_counts:
            logger.info("arm EEPROM differs %s: moving to the safe pose before torque off",
                        {sid: [r.label for r, _ in w] for sid, w in writes.items()})
            self.set_goal_positions_rad(safe_pose_rad or {sid: 0.0 for sid in self.ids})
            self.wait_until_stopped(move_timeout_s)
        for sid, diff in writes.items():
            self._write(sid, ControlTable.TORQUE_ENABLE, 0, allow_alert=True)
            for reg, value in diff:
                self._write(sid, reg, value)
            if torque_on[sid]:
                self._write(sid, ControlTable.TORQUE_ENABLE, 1)
        profile = encode_value(accel_units, 4) + encode_value(velocity_units, 4)
        self._sync_write(ControlTable.PROFILE_ACCELERATION, {sid: profile for sid in self.ids},
                         "profile acceleration and velocity")
        self._mode = mode
        self._limits_counts = {}
        for sid in self.ids:
            if mode == OperatingMode.POSITION:
                block = self._read_block(sid, ControlTable.MAX_POSITION_LIMIT, 8,
                                         "position limits")
                hi = decode_value(block[0:4], False)
                lo = decode_value(block[4:8], False)
                self._limits_counts[sid] = (lo, hi)
            else:
                self._limits_counts[sid] = limits.get(sid, EXTENDED_RANGE_COUNTS)
        logger.debug("configured %s: mode %s, profile %d/%d units, limits %s, EEPROM writes %s", self.port,
                     mode.name, velocity_units, accel_units, self._limits_counts, writes)
        return {sid: [reg.label for reg, _ in diff] for sid, diff in writes.items()}

    def set_torque(self, enabled: bool) -> None:
        """Torque on/off for every servo. Switching off ignores the alert bit (it is the safe
        action on a faulted servo); switching on a faulted servo raises `HardwareFault`."""
        for sid in self.ids:
            self._write(sid, ControlTable.TORQUE_ENABLE, int(bool(enabled)),
                        allow_alert=not enabled)

    def position_limits_rad(self) -> dict[int, tuple[float, float]]:
        """Limits enforced by `set_goal_positions_rad` (after `configure`)."""
        return {sid: (counts_to_rad(lo), counts_to_rad(hi))
                for sid, (lo, hi) in self._limits_counts.items()}

    def set_goal_positions_rad(self, goals: dict[int, float]) -> None:
        """Sync-write Goal Position for the given servos. Every goal is checked against the
        configured limits before anything is sent (`LimitError` naming id, value and limit)."""
        if not self._limits_counts:
            raise RigError(f"Dynamixel bus {self.port}: call configure() before set_goal_positions_rad()")
        payload = {}
        for sid, goal_rad in goals.items():
            if sid not in self._limits_counts:
                raise LimitError(f"servo {sid} is not on Dynamixel bus {self.port} (ids {self.ids})")
            lo, hi = self._limits_counts[sid]
            counts = round(rad_to_counts(goal_rad)) if math.isfinite(goal_rad) else None
            if counts is None or not lo <= counts <= hi:
                raise LimitError(
                    f"servo {sid} goal position {goal_rad:.4f} rad outside limit "
                    f"[{counts_to_rad(lo):.4f}, {counts_to_rad(hi):.4f}] rad (counts {counts} not in [{lo}, {hi}])")
            payload[sid] = encode_value(counts, 4)
        if payload:
            self._sync_write(ControlTable.GOAL_POSITION, payload, "goal position")
            logger.debug("goal positions %s", goals)

    def read_present_positions_rad(self, allow_alert: bool = False) -> dict[int, float]:
        """Sync-read Present Position of every servo (also kept in `last_present_rad`)."""
        data = self._sync_read(ControlTable.PRESENT_POSITION, 4, "present position", allow_alert)
        self.last_present_rad = {sid: counts_to_rad(decode_value(raw, True)) for sid, raw in data.items()}
        return dict(self.last_present_rad)

    def is_moving(self) -> bool:
        """True while any servo reports Moving (122)."""
        data = self._sync_read(ControlTable.MOVING, 1, "moving")
        return any(raw[0] for raw in data.values())

    def wait_until_stopped(self, timeout_s: float, poll_interval_s: float = 0.005
                           ) -> dict[int, float]:
        """Poll Moving and Present Position until no servo moves; returns the final positions.
        Raises `DeviceTimeout` naming the ids still moving after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            data = self._sync_read(_STATE_ADDRESS, _STATE_LENGTH, "moving and present position")
            moving = [sid for sid, raw in data.items() if raw[0]]
            if not moving:
                return {sid: counts_to_rad(decode_value(raw[10:14], True))
                        for sid, raw in data.items()}
            if time.monotonic() >= deadline:
                raise DeviceTimeout(f"servos {moving} on {self.port} still moving after {timeout_s} s")
            time.sleep(poll_interval_s)

    def read_hardware_errors(self) -> dict[int, int]:
        """Hardware Error Status (70) bits per servo (0 = healthy)."""
        data = self._sync_read(ControlTable.HARDWARE_ERROR_STATUS, 1, "hardware error status",
                               allow_alert=True)
        return {sid: raw[0] for sid, raw in data.items()}

    def reboot(self, servo_id: int) -> None:
        """Reboot one servo (clears a hardware error shutdown; torque comes back off)."""
        if servo_id not in self.ids:
            raise LimitError(f"servo {servo_id} is not on Dynamixel bus {self.port} (ids {self.ids})")
        result, error = self._sdk("reboot", servo_id,
                                  lambda: self._ph.reboot(self._handler(), servo_id))
        self._check("reboot", servo_id, result, error, allow_alert=True)
        logger.debug("rebooted servo %d on %s", servo_id, self.port)

    # --- helpers --------------------------------------------------------------------------
    def _handler(self) -> _PortHandler:
        if self._lost is not None:
            raise PortLost(f"Dynamixel port {self.port} was lost ({self._lost})")
        if self._port is None:
            raise RigError(f"Dynamixel port {self.port} is not open (call open())")
        return self._port

    def _sdk(self, op: str, servo_id: int | None, fn: Callable[[], _T]) -> _T:
        """Run one sdk call; OS-level port failures become `PortLost`. A call cut short by a
        signal (SIGINT inside the sdk) leaves the sdk's `is_using` flag set, and every later call
        would fail with COMM_PORT_BUSY: the flag is released and the half-read reply flushed."""
        handler = self._handler()
        if handler.is_using and not self._in_sync:
            logger.warning("Dynamixel port %s left busy by an interrupted call: released", self.port)
            handler.is_using = False
            handler.clearPort()
        try:
            return fn()
        except BaseException as exc:
            if not isinstance(exc, (OSError, termios.error)):
                handler.is_using = False
                handler.clearPort()
                raise
            handler.is_using = False
            self._lost = str(exc)
            who = f" servo {servo_id}" if servo_id is not None else ""
            raise PortLost(f"Dynamixel port {self.port} lost during {op} of{who}: {exc}") from exc

    def _retry(self, attempt: Callable[[], _T]) -> _T:
        for n in range(self.read_retries + 1):
            try:
                return attempt()
            except (ChecksumError, DeviceTimeout) as exc:
                if n == self.read_retries:
                    raise
                logger.debug("retrying after: %s", exc)
        raise AssertionError("unreachable")  # pragma: no cover

    def _check(self, op: str, servo_id: int, result: int, error: int,
               allow_alert: bool = False) -> None:
        if result == COMM_RX_TIMEOUT:
            raise DeviceTimeout(f"servo {servo_id} did not answer {op} (port {self.port}, "
                                f"timeout {self.timeout_s * 1000:.0f} ms)")
        if result == COMM_RX_CORRUPT:
            raise ChecksumError(f"servo {servo_id}: corrupt status packet (bad CRC or "
                                f"truncated) in reply to {op} (port {self.port})")
        if result == COMM_TX_FAIL:
            self._lost = "instruction packet could not be written"
            raise PortLost(f"Dynamixel port {self.port}: {op} to servo {servo_id} could not be written")
        if result != COMM_SUCCESS:
            raise DeviceError(f"servo {servo_id}: {op} failed: "
                              f"{self._ph.getTxRxResult(result)} (sdk result {result})",
                              code=result)
        if error & ALERT_BIT and not allow_alert:
            bits = self._read(servo_id, ControlTable.HARDWARE_ERROR_STATUS, allow_alert=True)
            raise hardware_fault(servo_id, bits, f"during {op}")
        number = error & ~ALERT_BIT
        if number:
            name = StatusError(number).name.lower().replace("_", " ") \
                if number in StatusError._value2member_map_ else "unknown"
            raise DeviceError(f"servo {servo_id} refused {op}: {name} error (status error {number})", code=number)

    def _read_block(self, servo_id: int, address: int, length: int, what: str,
                    allow_alert: bool = False) -> bytes:
        op = f"read of {what}"

        def attempt() -> bytes:
            data, result, error = self._sdk(
                op, servo_id,
                lambda: self._read_tx_rx(servo_id, int(address), length))
            self._check(op, servo_id, result, error, allow_alert)
            return bytes(data)

        return self._retry(attempt)

    def _read_tx_rx(self, servo_id: int, address: int, length: int) -> tuple[list[int], int, int]:
        """The sdk's readTxRx, but a late reply to an earlier request is not taken (`replies`)."""
        result = self._ph.readTx(self._handler(), servo_id, address, length)
        return read_status(self._ph, self._handler(), servo_id, length) if result == COMM_SUCCESS else ([], result, 0)

    def _read(self, servo_id: int, reg: ControlTable, allow_alert: bool = False) -> int:
        spec = REGISTERS[reg]
        raw = self._read_block(servo_id, reg, spec.size_bytes, reg.label, allow_alert)
        return decode_value(raw, spec.signed)

    def _write(self, servo_id: int, reg: ControlTable, value: int,
               allow_alert: bool = False) -> None:
        spec = REGISTERS[reg]
        op = f"write of {reg.label}"
        data = list(encode_value(value, spec.size_bytes))
        result, error = self._sdk(
            op, servo_id,
            lambda: self._ph.writeTxRx(self._handler(), servo_id, int(reg), spec.size_bytes,
                                       data))
        self._check(op, servo_id, result, error, allow_alert)
        logger.debug("servo %d: %s = %d", servo_id, reg.label, value)

    def _sync_write(self, reg: ControlTable, payload: dict[int, bytes], what: str) -> None:
        op = f"sync write of {what}"
        length = len(next(iter(payload.values())))
        group = GroupSyncWrite(self._handler(), self._ph, int(reg), length)
        for sid, data in payload.items():
            group.addParam(sid, list(data))
        result = self._sdk(op, None, group.txPacket)
        if result != COMM_SUCCESS:
            self._check(op, next(iter(payload)), result, 0)

    def _sync_read(self, address: int, length: int, what: str,
                   allow_alert: bool = False) -> dict[int, bytes]:
        """Sync read; unlike GroupSyncRead.rxPacket the error byte of every reply is checked."""
        op = f"sync read of {what}"

        def attempt() -> dict[int, bytes]:
            handler = self._handler()
            group = GroupSyncRead(handler, self._ph, int(address), length)
            for sid in self.ids:
                group.addParam(sid)
            result = self._sdk(op, None, group.txPacket)
            if result != COMM_SUCCESS:
                self._check(op, self.ids[0], result, 0)
            out = {}
            self._in_sync = True  # the sdk keeps the port busy until the replies are read
            try:
                for sid in self.ids:
                    data, result, error = self._sdk(op, sid, lambda sid=sid: read_status(self._ph, handler, sid, length))
                    self._check(op, sid, result, error, allow_alert)
                    out[sid] = bytes(data)
            finally:
                self._in_sync = False
            return out

        return self._retry(attempt)
