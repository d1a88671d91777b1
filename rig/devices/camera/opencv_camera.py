"""Real camera through cv2.VideoCapture (a V4L2/UVC device index or path, or a video file).

`open()` requests the resolution and, where the device allows, locks exposure and focus (each
setting is logged with whether the backend accepted it), then reads `warmup_frames` frames and
checks their size: a device that cannot be opened, or that does not deliver the requested
resolution, raises `DeviceError` naming the device. `capture()` raises `DeviceError` on a failed
or empty read. The VideoCapture factory is injectable (it is this driver's transport).
"""

from __future__ import annotations

import logging
from typing import Callable

import cv2
import numpy as np

from rig.core.errors import DeviceError

logger = logging.getLogger(__name__)

# OpenCV's V4L2 backend maps CAP_PROP_AUTO_EXPOSURE 1 to manual (3 = aperture priority/auto);
# some older backends used 0.25 for manual. Both are tried.
_MANUAL_EXPOSURE_VALUES = (1.0, 0.25)


class OpenCVCamera:
    """A camera read with cv2.VideoCapture; frames are uint8 BGR (height_px, width_px, 3)."""

    def __init__(self, device: int | str, width_px: int, height_px: int, lock_exposure: bool = True,
                 lock_focus: bool = True, warmup_frames: int = 5, exposure: float | None = None,
                 focus: float | None = None,
                 capture_factory: Callable[[int | str], cv2.VideoCapture] = cv2.VideoCapture) -> None:
        if width_px <= 0 or height_px <= 0:
            raise ValueError(f"camera {device!r}: resolution must be positive, got {width_px}x{height_px}")
        if warmup_frames < 0:
            raise ValueError(f"camera {device!r}: warmup_frames must be >= 0, got {warmup_frames}")
        self.device = device
        self.width_px = int(width_px)
        self.height_px = int(height_px)
        self.lock_exposure = lock_exposure
        self.lock_focus = lock_focus
        self.warmup_frames = int(warmup_frames)
        self.exposure = exposure
        self.focus = focus
        self._factory = capture_factory
        self._cap: cv2.VideoCapture | None = None
        #: name -> whether the backend accepted it, filled by open().
        self.settings_accepted: dict[str, bool] = {}

    @property
    def is_open(self) -> bool:
        return self._cap is not None

    def _set(self, name: str, prop: int, value: float) -> bool:
        ok = bool(self._cap.set(prop, value))
        self.settings_accepted[name] = ok
        logger.info("camera %r: set %s=%s %s", self.device, name, value, "accepted" if ok else "NOT accepted")
        return ok

    def open(self) -> None:
        """Open the device, apply settings and check the delivered resolution."""
        if self._cap is not None:
            return
        cap = self._factory(self.device)
        if cap is None or not cap.isOpened():
            raise DeviceError(f"camera {self.device!r}: cannot open (no such device or file, or it is busy)")
        self._cap = cap
        self.settings_accepted = {}
        try:
            self._set("frame_width", cv2.CAP_PROP_FRAME_WIDTH, self.width_px)
            self._set("frame_height", cv2.CAP_PROP_FRAME_HEIGHT, self.height_px)
            if self.lock_exposure:
                for value in _MANUAL_EXPOSURE_VALUES:
                    if self._set("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, value):
                        break
                if self.exposure is not None:
                    self._set("exposure", cv2.CAP_PROP_EXPOSURE, self.exposure)
            if self.lock_focus:
                self._set("autofocus", cv2.CAP_PROP_AUTOFOCUS, 0)
                if self.focus is not None:
                    self._set("focus", cv2.CAP_PROP_FOCUS, self.focus)
            frame = self._read("opening")
            for _ in range(self.warmup_frames):
                frame = self._read("warm-up")
        except DeviceError:
            self.close()
            raise
        got_h, got_w = frame.shape[:2]
        if (got_w, got_h) != (self.width_px, self.height_px):
            self.close()
            raise DeviceError(f"camera {self.device!r}: resolution {self.width_px}x{self.height_px} not honoured, "
                              f"device delivers {got_w}x{got_h}")
        logger.info("camera %r: open at %dx%d", self.device, got_w, got_h)

    def _read(self, what: str) -> np.ndarray:
        ok, frame = self._cap.read()
        if not ok or frame is None or frame.size == 0:
            raise DeviceError(f"camera {self.device!r}: frame read failed during {what}")
        if frame.ndim == 2:
            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        return frame

    def capture(self) -> np.ndarray:
        """One uint8 BGR frame (height_px, width_px, 3)."""
        if self._cap is None:
            raise DeviceError(f"camera {self.device!r}: capture() on a camera that is not open")
        frame = self._read("capture")
        if frame.shape[:2] != (self.height_px, self.width_px):
            raise DeviceError(f"camera {self.device!r}: frame is {frame.shape[1]}x{frame.shape[0]}, "
                              f"expected {self.width_px}x{self.height_px}")
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:  # a raw or grey mode, not BGR
            raise DeviceError(f"camera {self.device!r}: frame is {frame.dtype} with shape {frame.shape}, expected "
                              f"uint8 BGR ({self.height_px}, {self.width_px}, 3): check the camera's pixel format")
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> "OpenCVCamera":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
