"""`SimDynamixelBus`: a multi-servo Dynamixel X-series emulator speaking Protocol 2.0 on a pty.

The real driver (dynamixel-sdk through pyserial) opens `port_name`, the pty slave path; one
background thread reads instruction packets from the pty master, dispatches them to the simulated
servos (`sim_servo.SimServo`: control-table memory, write checks, move model) and writes their
status packets back, honouring Status Return Level and Return Delay Time. Simulated time is
`time_scale` times real time. Fast sync/bulk read (0x8A/0x9A) and Clear (0x10) are not answered.

Test hooks (prefix `sim_`) inject faults: corrupted CRCs, dropped replies, hardware errors (alert
bit + torque off, cleared by reboot), and a vanishing port.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
from collections.abc import Callable

import numpy as np

from rig.devices.dynamixel.control_table import (
    BROADCAST_ID,
    CONTROL_TABLE_END,
    XM430_W350_MODEL_NUMBER,
    ControlTable,
    counts_to_rad,
    encode_value,
    rad_to_counts,
)
from rig.devices.dynamixel.packet import (
    ALERT_BIT,
    Instruction,
    Packet,
    PacketParser,
    StatusError,
    build_status_packet,
)
from rig.devices.dynamixel.sim_servo import SimServo, byte_owners
from rig.core.errors import RigError
from rig.devices.sim_pty import PtyDevice

logger = logging.getLogger(__name__)

_RETURN_DELAY_UNIT_S = 2e-6


class SimDynamixelBus(PtyDevice):
    """Protocol 2.0 multi-servo emulator on a pty.

    `servo_ids`: ids on the bus; `model_number` (1020 = XM430-W350); `initial_positions_rad`:
    start angle per id (default 0 rad = count 2048); `return_delay_time_units`: Return Delay Time
    (9) of every servo (2 us units; factory default 250); `time_scale`: simulated seconds per real
    second (> 0); `present_position_noise_counts`: std dev of Gaussian encoder noise added to
    every Present Position read, drawn from `rng` (required when > 0); `clock`: real-time source
    in seconds (injectable for tests).
    """

    def __init__(self, servo_ids: tuple[int, ...] = (1,), *,
                 model_number: int = XM430_W350_MODEL_NUMBER, firmware_version: int = 45,
                 initial_positions_rad: dict[int, float] | None = None,
                 return_delay_time_units: int = 250, time_scale: float = 1.0,
                 present_position_noise_counts: float = 0.0,
                 rng: np.random.Generator | None = None,
                 clock: Callable[[], float] = time.monotonic):
        if not servo_ids or len(set(servo_ids)) != len(servo_ids) \
                or any(not 0 <= i <= 252 for i in servo_ids):
            raise ValueError(f"servo ids must be distinct values in 0..252, got {servo_ids}")
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        if present_position_noise_counts < 0:
            raise ValueError(f"present_position_noise_counts must be >= 0, got "
                             f"{present_position_noise_counts}")
        if present_position_noise_counts > 0 and rng is None:
            raise ValueError("present_position_noise_counts > 0 needs an injected rng")
        unknown = set(initial_positions_rad or {}) - set(servo_ids)
        if unknown:
            raise ValueError(f"initial_positions_rad names ids {sorted(unknown)} not in "
                             f"servo_ids {servo_ids}")
        self._clock = clock
        self._time_scale = float(time_scale)
        self._t0 = clock()
        self._noise = float(present_position_noise_counts)
        self._rng = rng
        self._owners = byte_owners()
        now = self._now_s()
        self._servos = [
            SimServo(i, model_number, firmware_version,
                      rad_to_counts((initial_positions_rad or {}).get(i, 0.0)),
                      return_delay_time_units, now)
            for i in servo_ids]
        super().__init__()
        self._lock = threading.Lock()
        self._corrupt_replies = 0
        self._drops: dict[int, int] = {}
        self._late: dict[int, float] = {}  # servo id -> extra wall seconds before its next reply
        self._muted = False
        self._wake_r: int | None = None
        self._wake_w: int | None = None
        self._idle = threading.Event()  # set while the serve loop waits for input: every reply is written
        self._parser = PacketParser()

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> SimDynamixelBus:
        """Open the pty and serve it from a thread (RigError when started already)."""
        port = self._open_port()
        self._wake_r, self._wake_w = os.pipe()
        self._stop.clear()
        self._start_thread(self._serve, "SimDynamixelBus")
        logger.debug("SimDynamixelBus serving ids %s on %s",
                     [s.servo_id for s in self._servos], port.name)
        return self

    def close(self) -> None:
        """Stop the thread and close the pty. Idempotent."""
        self._stop_thread()
        if self._port is not None:
            self._port.close()
        for name in ("_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd is not None:
                os.close(fd)
                setattr(self, name, None)

    def _stop_thread(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        if self._wake_w is not None:
            os.write(self._wake_w, b"x")
        self._thread.join()
        self._thread = None

    # --- test hooks -----------------------------------------------------------------------
    def sim_corrupt_next_replies(self, n: int) -> None:
        """Send `n` more status packets (any servo, after those already asked for) with a wrong
        CRC. Adding up keeps a test's count exact when the driver gave up on a sync read before
        its last replies were sent: those still take their share."""
        if n < 0:
            raise ValueError(f"sim_corrupt_next_replies: n must be >= 0, got {n}")
        with self._lock:
            self._corrupt_replies += int(n)

    def sim_drop_replies(self, servo_id: int, n: int) -> None:
        """Servo `servo_id` does not answer its next `n` status packets."""
        with self._lock:
            self._servo(servo_id)
            self._drops[servo_id] = int(n)

    def sim_wait_replies_written(self, timeout_s: float = 2.0) -> None:
        """Wait until the bus has written every reply to the packets it has read, e.g. the last
        replies of a sync read the driver gave up on (the driver's next packet then flushes them,
        as it would a real bus's late replies)."""
        if not self._idle.wait(timeout_s):
            raise RigError(f"SimDynamixelBus still answering after {timeout_s} s")

    def sim_delay_next_reply(self, servo_id: int, delay_s: float) -> None:
        """Servo `servo_id` sends its next status packet `delay_s` wall seconds late (after the
        driver's timeout, it arrives while the next request is waiting); the bus answers nothing
        else meanwhile, as a stalled adapter or host would not."""
        with self._lock:
            self._servo(servo_id)
            self._late[servo_id] = float(delay_s)

    def sim_set_hardware_error(self, servo_id: int, bits: int) -> None:
        """Set Hardware Error Status (70); like the real servo this turns torque off and sets the
        alert bit (0x80) in every status packet until a reboot."""
        with self._lock:
            servo = self._servo(servo_id)
            servo.set(ControlTable.HARDWARE_ERROR_STATUS, bits)
            if bits:
                servo.stop(self._now_s())
                servo.set(ControlTable.TORQUE_ENABLE, 0)

    def sim_disconnect(self) -> None:
        """Close the pty master (and slave) so the port vanishes under the driver."""
        self._stop_thread()
        if self._port is not None:
            self._port.disconnect()

    def sim_true_position_rad(self, servo_id: int) -> float:
        """Noise-free present position of `servo_id` in rad (homing offset applied)."""
        with self._lock:
            return counts_to_rad(self._servo(servo_id).present_counts(self._now_s()))

    def sim_register(self, servo_id: int, register: ControlTable) -> int:
        """Current value of one control-table register of `servo_id` (live values refreshed,
        without encoder noise)."""
        with self._lock:
            servo = self._servo(servo_id)
            servo.refresh(self._now_s(), 0.0)
            return servo.get(register)

    def sim_write_counts(self, servo_id: int) -> tuple[int, int]:
        """(EEPROM writes accepted, torque on->off transitions) of `servo_id` since power-up."""
        with self._lock:
            servo = self._servo(servo_id)
            return servo.eeprom_writes, servo.torque_offs

    # --- internals ------------------------------------------------------------------------
    def _now_s(self) -> float:
        return (self._clock() - self._t0) * self._time_scale

    def _servo(self, servo_id: int) -> SimServo:
        found = self._find(servo_id)
        if found is None:
            raise ValueError(f"no simulated servo with id {servo_id} (ids "
                             f"{[s.servo_id for s in self._servos]})")
        return found

    def _find(self, servo_id: int) -> SimServo | None:
        return next((s for s in self._servos if s.servo_id == servo_id), None)

    def _serve(self) -> None:
        master, wake = self._port.master, self._wake_r
        while not self._stop.is_set():
            try:
                self._idle.set()
                ready, _, _ = select.select([master, wake], [], [])
                self._idle.clear()
                if wake in ready:
                    return
                data = os.read(master, 4096)
            except OSError as exc:
                logger.debug("SimDynamixelBus: pty read failed: %s", exc)
                return
            for packet in self._parser.feed(data):
                try:
                    self._respond(master, packet)
                except OSError as exc:
                    logger.debug("SimDynamixelBus: pty write failed: %s", exc)
                    return
                except Exception:  # keep serving: one bad packet must not kill the bus
                    logger.exception("SimDynamixelBus: error handling %s", packet)

    def _respond(self, master: int, packet: Packet) -> None:
        with self._lock:
            replies = self._handle(packet, self._now_s())
        for delay_s, frame in replies:
            if delay_s > 0:
                time.sleep(delay_s)
            os.write(master, frame)
            logger.debug("SimDynamixelBus tx %s", frame.hex(" "))

    def _status(self, servo: SimServo, error: int, params: bytes = b"",
                force: bool = False) -> list[tuple[float, bytes]]:
        """One status packet from `servo`, subject to Status Return Level and the hooks."""
        level = servo.get(ControlTable.STATUS_RETURN_LEVEL)
        if self._muted or (not force and level < 2):
            return []
        sid = servo.servo_id
        if self._drops.get(sid, 0) > 0:
            self._drops[sid] -= 1
            logger.debug("SimDynamixelBus: dropping reply of servo %d", sid)
            return []
        if servo.get(ControlTable.HARDWARE_ERROR_STATUS):
            error |= ALERT_BIT
        frame = build_status_packet(sid, error, params)
        if self._corrupt_replies > 0:
            self._corrupt_replies -= 1
            frame = frame[:-1] + bytes([frame[-1] ^ 0xFF])
        delay = servo.get(ControlTable.RETURN_DELAY_TIME) * _RETURN_DELAY_UNIT_S + self._late.pop(sid, 0.0)
        return [(delay, frame)]

    def _read(self, servo: SimServo, address: int, length: int, now_s: float
              ) -> list[tuple[float, bytes]]:
        force = servo.get(ControlTable.STATUS_RETURN_LEVEL) >= 1
        if length <= 0 or address + length > CONTROL_TABLE_END:
            return self._status(servo, StatusError.ACCESS, force=force)
        noise = float(self._rng.normal(0.0, self._noise)) if self._noise > 0 else 0.0
        servo.refresh(now_s, noise)
        return self._status(servo, 0, bytes(servo.memory[address:address + length]),
                            force=force)

    def _handle(self, packet: Packet, now_s: float) -> list[tuple[float, bytes]]:
        logger.debug("SimDynamixelBus rx id=%d inst=0x%02X params=%s crc_ok=%s",
                     packet.servo_id, packet.instruction, packet.params.hex(" "), packet.crc_ok)
        broadcast = packet.servo_id == BROADCAST_ID
        servo = None if broadcast else self._find(packet.servo_id)
        if not broadcast and servo is None:
            return []
        if not packet.crc_ok:
            return [] if servo is None else self._status(servo, StatusError.CRC)
        inst, p = packet.instruction, packet.params
        if inst == Instruction.PING:
            targets = sorted(self._servos, key=lambda s: s.servo_id) if broadcast else [servo]
            out: list[tuple[float, bytes]] = []
            for s in targets:
                info = encode_value(s.get(ControlTable.MODEL_NUMBER), 2) + bytes(
                    [s.get(ControlTable.FIRMWARE_VERSION)])
                out += self._status(s, 0, info, force=True)
            return out
        if inst in (Instruction.SYNC_READ, Instruction.SYNC_WRITE, Instruction.BULK_READ,
                    Instruction.BULK_WRITE):
            return self._handle_group(inst, p, now_s) if broadcast else \
                self._status(servo, StatusError.INSTRUCTION)
        if broadcast:
            if inst == Instruction.FACTORY_RESET and (not p or p[0] == 0xFF):
                return []  # not activated for broadcast + reset-all (firmware 42+)
            self._muted = True  # no status packets for broadcast instructions
            try:
                for s in self._servos:
                    self._handle_single(s, inst, p, now_s)
            finally:
                self._muted = False
            return []
        return self._handle_single(servo, inst, p, now_s)

    def _write(self, servo: SimServo, address: int, data: bytes, now_s: float,
               register_only: bool = False) -> StatusError:
        error = servo.check_write(address, data, self._owners)
        if error == StatusError.NONE:
            if register_only:
                servo.pending = (address, data)
                servo.set(ControlTable.REGISTERED_INSTRUCTION, 1)
            else:
                servo.apply_write(address, data, now_s)
        return error

    def _handle_single(self, servo: SimServo, inst: int, p: bytes, now_s: float
                       ) -> list[tuple[float, bytes]]:
        if inst == Instruction.READ:
            if len(p) != 4:
                return self._status(servo, StatusError.DATA_LENGTH, force=True)
            return self._read(servo, p[0] | p[1] << 8, p[2] | p[3] << 8, now_s)
        if inst in (Instruction.WRITE, Instruction.REG_WRITE):
            if len(p) < 3:
                return self._status(servo, StatusError.DATA_LENGTH)
            error = self._write(servo, p[0] | p[1] << 8, p[2:], now_s,
                                register_only=inst == Instruction.REG_WRITE)
            return self._status(servo, error)
        if inst == Instruction.ACTION:
            if servo.pending is None:
                return self._status(servo, StatusError.INSTRUCTION)
            address, data = servo.pending
            servo.pending = None
            servo.set(ControlTable.REGISTERED_INSTRUCTION, 0)
            return self._status(servo, self._write(servo, address, data, now_s))
        if inst == Instruction.REBOOT:
            reply = self._status(servo, 0)
            servo.reboot(now_s)
            return reply
        if inst == Instruction.FACTORY_RESET:
            option = p[0] if p else 0xFF
            if servo.get(ControlTable.TORQUE_ENABLE):
                return self._status(servo, StatusError.ACCESS)
            reply = self._status(servo, 0)
            servo.factory_reset(option, now_s)
            return reply
        return self._status(servo, StatusError.INSTRUCTION)

    def _handle_group(self, inst: int, p: bytes, now_s: float) -> list[tuple[float, bytes]]:
        out: list[tuple[float, bytes]] = []
        if inst in (Instruction.SYNC_READ, Instruction.SYNC_WRITE):
            if len(p) < 4:
                return out
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            if inst == Instruction.SYNC_READ:
                for sid in p[4:]:
                    servo = self._find(sid)
                    if servo is not None:
                        out += self._read(servo, address, length, now_s)
                return out
            step = 1 + length
            for k in range(4, len(p) - step + 1, step):
                servo = self._find(p[k])
                if servo is not None:
                    error = self._write(servo, address, p[k + 1:k + step], now_s)
                    if error:
                        logger.debug("SimDynamixelBus: sync write to servo %d refused: %s",
                                     p[k], StatusError(error).name)
            return out
        if inst == Instruction.BULK_READ:
            for k in range(0, len(p) - 4, 5):
                servo = self._find(p[k])
                if servo is not None:
                    out += self._read(servo, p[k + 1] | p[k + 2] << 8,
                                      p[k + 3] | p[k + 4] << 8, now_s)
            return out
        k = 0  # bulk write: [id, addr_l, addr_h, len_l, len_h, data...]*
        while k + 5 <= len(p):
            length = p[k + 3] | p[k + 4] << 8
            servo = self._find(p[k])
            if servo is not None:
                self._write(servo, p[k + 1] | p[k + 2] << 8, p[k + 5:k + 5 + length], now_s)
            k += 5 + length
        return out
