"""WitMotion inclinometer/IMU (WT901, HWT905, ...): its serial output protocol and a driver.

The sensor streams 11-byte packets: 0x55, a type byte (0x51 acceleration, 0x52 angular velocity,
0x53 angle, ...), four little-endian int16 values and a checksum, the low byte of the sum of the
first ten bytes. An angle packet holds roll (x), pitch (y) and yaw (z) as value / 32768 * 180
degrees, Euler angles in Z-Y-X order (R = Rz(yaw) Ry(pitch) Rx(roll)), and the firmware version.
The driver drops what is buffered and the first angle packet after it (it may have been sampled
before the call), then returns the next valid one, resynchronising on 0x55 after a corrupt
packet, so every reading was sampled after it was asked for.
"""

from __future__ import annotations

import logging
import math
import struct
import time

from rig.core.errors import ChecksumError, DeviceTimeout
from rig.devices.transport import Transport

logger = logging.getLogger(__name__)

HEADER = 0x55
ACCELERATION = 0x51
ANGULAR_VELOCITY = 0x52
ANGLE = 0x53
PACKET_LEN = 11
ANGLE_LSB_DEG = 180.0 / 32768.0


def checksum(body: bytes) -> int:
    """Low byte of the sum of the packet's first ten bytes."""
    return sum(body) & 0xFF


def encode_packet(kind: int, values: tuple[int, int, int, int]) -> bytes:
    """One packet of type `kind` carrying four int16 values."""
    body = bytes([HEADER, kind]) + struct.pack("<4h", *values)
    return body + bytes([checksum(body)])


def angle_packet(roll_deg: float, pitch_deg: float, yaw_deg: float, version: int = 0) -> bytes:
    """The angle packet of these Euler angles (each wrapped into [-180, 180) deg)."""
    def raw(a: float) -> int:
        return max(-32768, min(32767, int(round((((a + 180.0) % 360.0) - 180.0) / ANGLE_LSB_DEG))))
    return encode_packet(ANGLE, (raw(roll_deg), raw(pitch_deg), raw(yaw_deg), version))


def decode_packet(packet: bytes) -> tuple[int, tuple[int, int, int, int]]:
    """(type, four int16 values) of an 11-byte packet; ChecksumError on a bad header or sum."""
    if len(packet) != PACKET_LEN or packet[0] != HEADER:
        raise ChecksumError(f"witmotion packet {packet.hex()} does not start with 0x55 or is not 11 bytes")
    if checksum(packet[:10]) != packet[10]:
        raise ChecksumError(f"witmotion packet {packet.hex()}: checksum 0x{packet[10]:02x}, expected 0x{checksum(packet[:10]):02x}")
    return packet[1], struct.unpack("<4h", packet[2:10])


class WitMotionInclinometer:
    """Driver: `read_tilt_rad()` -> (roll, pitch) of the sensor in radians from a fresh angle packet."""

    name = "witmotion"

    def __init__(self, transport: Transport, timeout_s: float = 1.0) -> None:
        self._transport = transport
        self._timeout_s = float(timeout_s)
        self.bad_packets = 0

    def open(self) -> None:
        self._transport.open()

    def close(self) -> None:
        self._transport.close()

    def read_angles_deg(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in degrees from the next valid angle packet."""
        self._transport.discard_input()
        deadline = time.monotonic() + self._timeout_s
        skip = True
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeout(f"{self._transport.name}: no valid witmotion angle packet within {self._timeout_s} s")
            if self._transport.read(1, left)[0] != HEADER:
                continue
            packet = bytes([HEADER]) + self._transport.read(PACKET_LEN - 1, max(deadline - time.monotonic(), 0.01))
            try:
                kind, values = decode_packet(packet)
            except ChecksumError as exc:
                self.bad_packets += 1
                logger.debug("%s: %s", self._transport.name, exc)
                continue  # resynchronise on the next 0x55
            if kind == ANGLE:
                if skip:
                    skip = False
                    continue
                return tuple(v * ANGLE_LSB_DEG for v in values[:3])

    def read_tilt_rad(self) -> tuple[float, float]:
        roll, pitch, _ = self.read_angles_deg()
        return math.radians(roll), math.radians(pitch)
