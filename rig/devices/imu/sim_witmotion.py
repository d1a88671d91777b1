"""Simulated WitMotion inclinometer on a pty: streams acceleration and angle packets of the base's
true orientation (a callback), with seeded noise, so the real driver is what reads it."""

from __future__ import annotations

import logging
import os
from typing import Callable

import numpy as np

from rig.devices.cable.statics import roll_pitch_yaw
from rig.devices.imu.witmotion import ACCELERATION, angle_packet, encode_packet
from rig.devices.sim_pty import PtyDevice

logger = logging.getLogger(__name__)


class SimWitMotion(PtyDevice):
    """`true_R()` -> (3, 3) world_R_sensor; packets every `period_s` (wall time) once started."""

    def __init__(self, true_R: Callable[[], np.ndarray], rng: np.random.Generator, noise_deg: float = 0.02,
                 period_s: float = 0.1) -> None:
        super().__init__()
        self._true_R = true_R
        self._rng = rng
        self._noise_deg = float(noise_deg)
        self._period_s = float(period_s)
        self.sim_corrupt_next = 0  # test hook: corrupt the checksum of the next n packets

    def start(self) -> None:
        """Open the pty and stream packets from a thread (RigError when started already)."""
        port = self._open_port()
        os.set_blocking(port.master, False)  # an unread port drops packets, like a UART overrun
        self._start_thread(self._run, "sim-witmotion")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._port is not None:
            self._port.close()

    def _packets(self) -> bytes:
        R = np.asarray(self._true_R(), dtype=np.float64)
        roll, pitch, yaw = np.degrees(roll_pitch_yaw(R)) + self._rng.normal(0.0, self._noise_deg, 3)
        g = R.T @ np.array([0.0, 0.0, 1.0])  # gravity reaction in the sensor frame, in g
        acc = encode_packet(ACCELERATION, tuple(int(round(v / 16.0 * 32768)) for v in g) + (2500,))
        ang = bytearray(angle_packet(roll, pitch, yaw, version=0x3A6))
        if self.sim_corrupt_next > 0:
            self.sim_corrupt_next -= 1
            ang[10] ^= 0xFF
        return acc + bytes(ang)

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                data = self._packets()
            except Exception as exc:  # noqa: BLE001 - the pose source may fail while the rig stops
                logger.debug("sim witmotion: %s", exc)
                continue
            if self._port is not None:
                self._port.write(data)

