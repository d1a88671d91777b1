"""Simulated WitMotion inclinometer on a pty: streams acceleration and angle packets of the base's
true orientation (a callback), with seeded noise, so the real driver is what reads it."""

from __future__ import annotations

import logging
import os
import threading
from typing import Callable

import numpy as np

from rig.core.errors import RigError
from rig.devices.cable.statics import roll_pitch_yaw
from rig.devices.imu.witmotion import ACCELERATION, angle_packet, encode_packet
from rig.devices.sim_pty import PtyPort

logger = logging.getLogger(__name__)


class SimWitMotion:
    """`true_R()` -> (3, 3) world_R_sensor; packets every `period_s` (wall time) once started."""

    def __init__(self, true_R: Callable[[], np.ndarray], rng: np.random.Generator, noise_deg: float = 0.02,
                 period_s: float = 0.1) -> None:
        self._true_R = true_R
        self._rng = rng
        self._noise_deg = float(noise_deg)
        self._period_s = float(period_s)
        self._pty: PtyPort | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sim_corrupt_next = 0  # test hook: corrupt the checksum of the next n packets

    @property
    def port_name(self) -> str:
        if self._pty is None:
            raise RigError("SimWitMotion: port_name is only available after start()")
        return self._pty.name

    def start(self) -> None:
        """Open the pty and stream packets from a thread; a second start would leak the first's."""
        if self._thread is not None:
            raise RigError("SimWitMotion already started")
        self._pty = PtyPort()
        os.set_blocking(self._pty.master, False)  # an unread port drops packets, like a UART overrun
        self._thread = threading.Thread(target=self._run, name="sim-witmotion", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._pty is not None:
            self._pty.close()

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
            if self._pty is not None:
                self._pty.write(data)

