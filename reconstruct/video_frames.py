"""Choose still frames from a video for reconstruction (the second paper, section XII).

Two modes, exactly one per call:
- by overlap: minimum-eigenvalue corners of the last kept frame are tracked frame by frame with
  KLT (reconstruct.aerial). The estimated overlap with the last kept frame is the smaller of
  (a) the fraction of its tracks still alive and inside the image and (b) the area overlap a
  pure translation by the median track displacement would leave, (1 - |dx| / W)(1 - |dy| / H).
  When it falls below the target, the previous frame (the last one still at or above the
  target) is kept and becomes the new reference; so consecutive kept frames overlap by about
  the target. If even the very next frame is below target, that frame is kept.
- by rate: one frame every 1 / rate_hz seconds of video time (from the container's FPS).
The first frame is always kept. Frames are written as `frame_NNNNNN.<ext>` (NNNNNN = index in
the video) into `out_dir` (created if needed); JPEG or PNG.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from reconstruct.aerial import KltConfig, MinEigenConfig, detect_min_eigen, track_klt
from reconstruct.errors import InputError
from reconstruct.progress import ProgressCallback
from rig.core.atomic import atomic_write_bytes
from rig.core.file_kind import not_a_regular_file
from rig.core.images import IMAGE_SUFFIXES, still_image_format

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class VideoFramesConfig:
    """image_format: "png" (lossless) or "jpg". jpeg_quality: 0-100.
    corners, klt: tracking settings for overlap mode. min_tracks: if fewer corners than this are
    found in a reference frame, the overlap is taken as 0 at the next frame (a frame is kept).
    max_frames: stop after keeping this many (0 = no limit)."""

    image_format: Literal["png", "jpg"] = "png"
    jpeg_quality: int = 95
    corners: MinEigenConfig = field(default_factory=lambda: MinEigenConfig(max_corners=400, min_distance_px=10.0))
    klt: KltConfig = field(default_factory=KltConfig)
    min_tracks: int = 20
    max_frames: int = 0

    def __post_init__(self) -> None:
        if self.image_format not in ("png", "jpg"):
            raise ValueError(f"image_format must be 'png' or 'jpg', got {self.image_format!r}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 0..100, got {self.jpeg_quality}")
        if self.min_tracks < 1 or self.max_frames < 0:
            raise ValueError(f"need min_tracks >= 1 and max_frames >= 0, got {self.min_tracks}, {self.max_frames}")


def estimate_overlap(alive: int, total: int, displacement_px: np.ndarray, width_px: int, height_px: int) -> float:
    """Overlap estimate in [0, 1] from surviving tracks and the (2,) median displacement (px)."""
    if total <= 0:
        return 0.0
    translation = max(0.0, 1 - abs(displacement_px[0]) / width_px) * max(0.0, 1 - abs(displacement_px[1]) / height_px)
    return float(min(alive / total, translation))


class _Writer:
    def __init__(self, out_dir: Path, config: VideoFramesConfig):
        self.out_dir, self.config, self.paths = out_dir, config, []
        out_dir.mkdir(parents=True, exist_ok=True)

    def write(self, index: int, frame: np.ndarray) -> None:
        path = self.out_dir / f"frame_{index:06d}.{self.config.image_format}"
        params = [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality] if self.config.image_format == "jpg" else []
        ok, encoded = cv2.imencode(f".{self.config.image_format}", frame, params)
        if not ok:
            raise InputError(f"could not encode frame {index} for {path}")
        atomic_write_bytes(path, encoded.tobytes())
        self.paths.append(path)

    def full(self) -> bool:
        return bool(self.config.max_frames) and len(self.paths) >= self.config.max_frames


class _OverlapTracker:
    """Tracks the reference frame's corners through the following frames."""

    def __init__(self, frame: np.ndarray, config: VideoFramesConfig):
        self.config = config
        self.reset(frame)

    def reset(self, frame: np.ndarray) -> None:
        self.gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        self.start = detect_min_eigen(self.gray, self.config.corners)
        self.current = self.start.copy()
        self.alive = np.ones(len(self.start), bool)

    def overlap_with(self, frame: np.ndarray) -> float:
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        total = len(self.start)
        if total < self.config.min_tracks:
            self.gray = gray
            return 0.0
        idx = np.flatnonzero(self.alive)
        if idx.size:
            tr = track_klt(self.gray, gray, self.current[idx], self.config.klt)
            self.current[idx] = tr.points2_px
            self.alive[idx] = tr.ok
        self.gray = gray
        if not self.alive.any():
            return 0.0
        disp = np.median(self.current[self.alive] - self.start[self.alive], axis=0)
        h, w = gray.shape
        return estimate_overlap(int(self.alive.sum()), total, disp, w, h)


@dataclass(frozen=True, slots=True)
class FrameSelection:
    """The frames kept (paths in video order), how many frames were read and how many the
    container lists (None when it does not say); `short` when the video ended well before its
    listed count (a truncated or damaged file: the frames after the damage were never seen)."""

    paths: tuple[Path, ...]
    frames_read: int
    frames_listed: int | None
    stopped_early: bool  # max_frames reached: the rest was not read on purpose

    @property
    def short(self) -> bool:
        if self.stopped_early or self.frames_listed is None:
            return False
        slack = max(SHORT_TOLERANCE_FRAMES, SHORT_TOLERANCE_SHARE * self.frames_listed)
        return self.frames_read < self.frames_listed - slack


# containers list a duration x fps estimate, often a few frames more than they decode (173 listed,
# 171 decoded): short means more than 5 frames or 2 % missing
SHORT_TOLERANCE_FRAMES = 5
SHORT_TOLERANCE_SHARE = 0.02


class _CountingCapture:
    """A cv2.VideoCapture that counts its reads and reports them to `progress("frames", frames
    read, frames in the video or None)` when given."""

    def __init__(self, cap, progress: ProgressCallback | None):
        self._cap, self._progress, self.n = cap, progress, 0
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.total = count if count > 0 else None

    def read(self):
        ok, frame = self._cap.read()
        if ok:
            self.n += 1
            if self._progress is not None and (self.total is None or self.n <= self.total):
                self._progress("frames", self.n, self.total)
        return ok, frame

    def __getattr__(self, name):
        return getattr(self._cap, name)


def select_frames(video_path: str | Path, out_dir: str | Path, overlap: float | None = None,
                  rate_hz: float | None = None, config: VideoFramesConfig = VideoFramesConfig(),
                  progress: ProgressCallback | None = None) -> FrameSelection:
    """Extract frames by target `overlap` (0 < overlap < 1) or by `rate_hz` (> 0); exactly one.

    Returns the written frames and whether the video ended short of its listed frame count.
    InputError for a missing/unreadable video or a photo (`_refuse_image`). `progress`
    (`reconstruct.progress`) hears of every frame read.
    """
    if (overlap is None) == (rate_hz is None):
        raise ValueError(f"give exactly one of overlap and rate_hz, got overlap={overlap}, rate_hz={rate_hz}")
    if overlap is not None and not 0 < overlap < 1:
        raise ValueError(f"overlap must be in (0, 1), got {overlap}")
    if rate_hz is not None and not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    video_path = Path(video_path)
    problem = not_a_regular_file(video_path)  # a named pipe would block the read for ever
    if problem is not None:
        raise InputError(f"video {video_path} {problem}")
    _refuse_image(video_path)
    cap = _CountingCapture(cv2.VideoCapture(str(video_path)), progress)
    try:
        ok, frame = cap.read() if cap.isOpened() else (False, None)
        if not ok:
            raise InputError(f"cannot read any frame from video {video_path}")
        writer = _Writer(Path(out_dir), config)
        if rate_hz is not None:
            fps = cap.get(cv2.CAP_PROP_FPS)
            if not fps or not np.isfinite(fps) or fps <= 0:
                raise InputError(f"video {video_path} reports no frame rate (CAP_PROP_FPS={fps}); use overlap mode")
            _by_rate(cap, frame, writer, fps, rate_hz)
        else:
            _by_overlap(cap, frame, writer, overlap, config)
    finally:
        cap.release()
    logger.info("kept %d frames of %s in %s", len(writer.paths), video_path, out_dir)
    return FrameSelection(tuple(writer.paths), cap.n, cap.total, writer.full())


def _refuse_image(path: Path) -> None:
    """InputError for a photo given as the video: OpenCV's FFmpeg backend opens a JPEG or PNG as a
    video of one frame at 25 fps, and 'rig frames photo.png' wrote that frame and exited 0. Told
    by the suffix, and by the content for a photo under a video's name."""
    fmt = still_image_format(path)
    if fmt is not None or path.suffix.lower() in IMAGE_SUFFIXES:
        what = f"a {fmt} image" if fmt else f"an image file by its suffix ({path.suffix})"
        raise InputError(f"{path} is {what}, not a video: rig frames takes a video file; give a folder "
                         "of photos to rig reconstruct as it is")


def _by_rate(cap, frame, writer: _Writer, fps: float, rate_hz: float) -> None:
    """Keep a frame each time the video time enters a new 1 / rate_hz slot (a rate above the
    video's own keeps every frame)."""
    per_frame = min(rate_hz / fps, 1.0)  # slots per frame; an absurd rate (1e308 Hz) is every frame
    index, next_slot = 0, 0
    while frame is not None:
        slot = int(np.floor(index * per_frame + 1e-9))
        if slot >= next_slot:
            writer.write(index, frame)
            next_slot = slot + 1
            if writer.full():
                return
        ok, frame = cap.read()
        frame = frame if ok else None
        index += 1


def _by_overlap(cap, frame, writer: _Writer, target: float, config: VideoFramesConfig) -> None:
    writer.write(0, frame)
    tracker = _OverlapTracker(frame, config)
    prev = None      # (index, frame): the latest frame still overlapping the reference enough
    pending = None   # a frame to judge again against a new reference
    index = 0
    while not writer.full():
        if pending is None:
            ok, frame = cap.read()
            if not ok:
                return
            index += 1
        else:
            frame, pending = pending, None
        if tracker.overlap_with(frame) >= target:
            prev = (index, frame)
            continue
        if prev is None:            # even the frame right after the reference is below target
            keep_index, keep = index, frame
        else:
            (keep_index, keep), pending = prev, frame
        writer.write(keep_index, keep)
        tracker.reset(keep)
        prev = None
