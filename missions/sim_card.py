"""The simulated drone's camera card: every exposure rendered from the grass field at the shot's
true pose (`rig.devices.camera.sim_camera`), JPEG-encoded with the EXIF a camera writes (the capture
time on the camera's own clock, which runs `camera_clock_offset_s` off the vehicle's; the focal
length; make and model) and written to the card folder as IMG_NNNN.JPG, as a camera numbers them.
"""

from __future__ import annotations

import io
import logging
from datetime import datetime, timedelta, timezone
from pathlib import Path

import cv2
import numpy as np
import piexif

from missions.sim_autopilot import ShotTruth
from missions.sim_field import GrassField
from rig.core.atomic import atomic_write_bytes
from rig.core.camera import Intrinsics
from rig.devices.camera.sim_camera import SimCamera

logger = logging.getLogger(__name__)


class SimCard:
    """Renders onto `photo_dir` (nothing is written when it is None); `open()` before the first photo."""

    def __init__(self, field: GrassField, photo_dir: Path | None, intrinsics: Intrinsics, focal_length_mm: float,
                 rng: np.random.Generator, epoch_unix_s: float, camera_clock_offset_s: float) -> None:
        self.field = field
        self.photo_dir = photo_dir
        self.intrinsics = intrinsics
        self.focal_length_mm = focal_length_mm
        self.epoch_unix_s = epoch_unix_s
        self.camera_clock_offset_s = camera_clock_offset_s
        self._exposing = np.eye(4)
        self._camera = SimCamera(field, intrinsics, lambda: self._exposing, rng, noise_sigma=1.5,
                                 name="sim-drone-camera")
        self.photos_written: list[Path] = []

    def open(self) -> None:
        self._camera.open()

    def write(self, shot: ShotTruth) -> None:
        if self.photo_dir is None:
            return
        self._exposing = shot.world_T_cam
        height_m = max(float(shot.world_T_cam[2, 3]), 0.1)
        half_fov_diag = np.hypot(self.intrinsics.width_px, self.intrinsics.height_px) / 2 / self.intrinsics.K[0, 0]
        self._camera.scene = self.field.near(shot.world_T_cam[:2, 3], height_m * half_fov_diag * 1.2)
        image = self._camera.capture()
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])
        if not ok:
            logger.error("sim vehicle: could not encode photo %d", shot.img_idx)
            return
        taken = (datetime.fromtimestamp(self.epoch_unix_s, timezone.utc)
                 + timedelta(seconds=shot.time_s + self.camera_clock_offset_s))
        exif = {"Exif": {piexif.ExifIFD.DateTimeOriginal: taken.strftime("%Y:%m:%d %H:%M:%S").encode(),
                         piexif.ExifIFD.SubSecTimeOriginal: f"{taken.microsecond // 1000:03d}".encode(),
                         piexif.ExifIFD.OffsetTimeOriginal: b"+00:00",
                         piexif.ExifIFD.FocalLength: (int(round(self.focal_length_mm * 100)), 100)},
                "0th": {piexif.ImageIFD.Make: b"rig-sim", piexif.ImageIFD.Model: b"grass-cam"}}
        out = io.BytesIO()
        piexif.insert(piexif.dump(exif), bytes(buf), out)
        path = self.photo_dir / f"IMG_{shot.img_idx:04d}.JPG"
        atomic_write_bytes(path, out.getvalue())
        self.photos_written.append(path)
