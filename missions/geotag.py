"""Geotagged stacks from a flight: match the camera's photos to the CAMERA_FEEDBACK records (by the
image number in the file name, then by capture time for the rest), write each photo's position into
its EXIF GPS tags (piexif), and write a stack in the project's format (capture.stack) with poses in
a local east-north-up frame at home as priors, plus an OpenDroneMap `geo.txt`.

The camera is taken to look straight down (a nadir gimbal) with the image top towards the vehicle's
heading; its position is the vehicle's reported position at the trigger.
"""

from __future__ import annotations

import io
import logging
import math
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import piexif
import pymap3d

from capture.stack import StackWriter
from missions.errors import MissionError
from missions.flight import FeedbackRecord, FlightLog
from rig.core.atomic import atomic_write_text

logger = logging.getLogger(__name__)

PHOTO_SUFFIXES = {".jpg", ".jpeg"}
ROTATION_SIGMA_DEG = 2.0  # a stabilised gimbal's attitude, as the priors' rotation sigma


class GeotagError(ValueError, MissionError):
    """Photos and feedback records cannot be put together (no photos, unreadable files, ...)."""


@dataclass(frozen=True, slots=True)
class Match:
    """A photo and its feedback record; `by` is "index" or "time"."""

    photo: Path
    feedback: FeedbackRecord
    by: str


@dataclass(frozen=True, slots=True)
class Matching:
    """The result of matching: pairs in image order, and what was left on either side."""

    matches: tuple[Match, ...]
    photos_without_feedback: tuple[Path, ...]
    feedback_without_photo: tuple[FeedbackRecord, ...]


def nadir_world_T_cam(position_enu_m, yaw_deg: float) -> np.ndarray:
    """world_T_cam (4, 4) of a camera looking straight down at `position_enu_m` (ENU metres), image
    top towards compass heading `yaw_deg` (camera x right, y down in the image, z forward = down)."""
    psi = math.radians(yaw_deg)
    forward = np.array([math.sin(psi), math.cos(psi), 0.0])
    right = np.array([math.cos(psi), -math.sin(psi), 0.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = right, -forward, (0.0, 0.0, -1.0)
    T[:3, 3] = position_enu_m
    return T


def photo_number(path: Path) -> int | None:
    """The last number in a photo's file name (IMG_0042.JPG -> 42), or None."""
    numbers = re.findall(r"\d+", path.stem)
    return int(numbers[-1]) if numbers else None


def photo_time_s(path: Path) -> float | None:
    """EXIF DateTimeOriginal (+ SubSecTimeOriginal, offset) as UTC seconds, or None."""
    try:
        exif = piexif.load(str(path)).get("Exif", {})
    except (piexif.InvalidImageDataError, ValueError, OSError):
        return None
    raw = exif.get(piexif.ExifIFD.DateTimeOriginal)
    if not raw:
        return None
    stamp = datetime.strptime(raw.decode("ascii").strip("\0"), "%Y:%m:%d %H:%M:%S").replace(tzinfo=timezone.utc)
    sub = exif.get(piexif.ExifIFD.SubSecTimeOriginal, b"0").decode("ascii").strip("\0") or "0"
    seconds = stamp.timestamp() + float(f"0.{sub}")
    offset = exif.get(piexif.ExifIFD.OffsetTimeOriginal, b"").decode("ascii").strip("\0")
    if re.fullmatch(r"[+-]\d\d:\d\d", offset):
        sign = 1 if offset[0] == "+" else -1
        seconds -= sign * (int(offset[1:3]) * 3600 + int(offset[4:6]) * 60)
    return seconds


def match_photos(photos: list[Path], feedback: tuple[FeedbackRecord, ...] | list[FeedbackRecord],
                 time_tolerance_s: float = 0.5) -> Matching:
    """Pair photos with feedback records: by image number first, kept only when its EXIF time agrees
    with the others' (a photo left on the card by an earlier flight can carry the same number); the
    rest by EXIF capture time, corrected by the camera clock's offset (the median over the number
    matches, or over the pairs in order when there are none), within `time_tolerance_s`."""
    by_idx = {fb.img_idx: fb for fb in feedback}
    candidates: list[tuple[Path, FeedbackRecord]] = []
    left_photos: list[Path] = []
    for photo in sorted(photos):
        fb = by_idx.pop(photo_number(photo), None) if photo_number(photo) is not None else None
        if fb is not None:
            candidates.append((photo, fb))
        else:
            left_photos.append(photo)
    times = {p: photo_time_s(p) for p in photos}
    diffs = [times[p] - fb.time_usec / 1e6 for p, fb in candidates if times[p] is not None]
    offset_s = float(np.median(diffs)) if diffs else None
    matches: list[Match] = []
    for photo, fb in candidates:
        t = times[photo]
        if t is None or offset_s is None or abs(t - offset_s - fb.time_usec / 1e6) <= time_tolerance_s:
            matches.append(Match(photo, fb, "index"))
        else:
            logger.warning("%s: numbered like image %d but taken %.1f s away from its trigger: not matched by "
                           "number", photo.name, fb.img_idx, t - offset_s - fb.time_usec / 1e6)
            left_photos.append(photo)
            by_idx[fb.img_idx] = fb
    left_fb = sorted(by_idx.values(), key=lambda f: f.time_usec)
    if left_photos and left_fb:
        timed = sorted((times[p], p) for p in left_photos if times[p] is not None)
        if offset_s is None and len(timed) == len(left_fb):
            offset_s = float(np.median([t - f.time_usec / 1e6 for (t, _), f in zip(timed, left_fb)]))
        for t, photo in timed:
            best = min(left_fb, key=lambda f: abs(t - (offset_s or 0.0) - f.time_usec / 1e6), default=None)
            if best is not None and abs(t - (offset_s or 0.0) - best.time_usec / 1e6) <= time_tolerance_s:
                matches.append(Match(photo, best, "time"))
                left_fb.remove(best)
                left_photos.remove(photo)
    matches.sort(key=lambda m: m.feedback.img_idx)
    return Matching(tuple(matches), tuple(sorted(left_photos)), tuple(left_fb))


def _rational(value: float, denominator: int) -> tuple[int, int]:
    return int(round(value * denominator)), denominator


def gps_ifd(lat_deg: float, lon_deg: float, alt_msl_m: float) -> dict:
    """The EXIF GPS IFD for a position (degrees, minutes, seconds as rationals; altitude MSL)."""

    def dms(value: float) -> tuple:
        value = abs(value)
        d = int(value)
        m = int((value - d) * 60)
        s = (value - d - m / 60) * 3600
        return ((d, 1), (m, 1), _rational(s, 100_000))

    return {piexif.GPSIFD.GPSVersionID: (2, 3, 0, 0),
            piexif.GPSIFD.GPSLatitudeRef: b"N" if lat_deg >= 0 else b"S",
            piexif.GPSIFD.GPSLatitude: dms(lat_deg),
            piexif.GPSIFD.GPSLongitudeRef: b"E" if lon_deg >= 0 else b"W",
            piexif.GPSIFD.GPSLongitude: dms(lon_deg),
            piexif.GPSIFD.GPSAltitudeRef: 0 if alt_msl_m >= 0 else 1,
            piexif.GPSIFD.GPSAltitude: _rational(abs(alt_msl_m), 1000),
            piexif.GPSIFD.GPSMapDatum: b"WGS-84"}


def with_gps_exif(jpeg: bytes, fb: FeedbackRecord) -> bytes:
    """`jpeg` with its EXIF kept and GPS tags set from `fb`."""
    try:
        exif = piexif.load(jpeg)
    except (piexif.InvalidImageDataError, ValueError) as exc:
        raise GeotagError(f"photo {fb.img_idx}: cannot read its EXIF: {exc}") from None
    exif["GPS"] = gps_ifd(fb.lat_deg, fb.lon_deg, fb.alt_msl_m)
    exif.pop("thumbnail", None)
    exif["1st"] = {}
    out = io.BytesIO()
    piexif.insert(piexif.dump(exif), jpeg, out)
    return out.getvalue()


def pose_prior_sigmas(log: FlightLog) -> dict:
    """The stack's pose_prior_sigmas from the GPS accuracy the vehicle claimed (worse of horizontal
    and vertical; 1 m when it claimed none)."""
    position = max(log.gps_accuracy_m) if log.gps_accuracy_m else 1.0
    return {"position_m": float(position), "rotation_deg": ROTATION_SIGMA_DEG}


def write_geotagged_stack(out: str | Path, log: FlightLog, photos: list[Path], stack_id: str,
                          mission_name: str = "survey") -> Matching:
    """Write the stack at `out` from the flight `log` and the camera's `photos`; returns the matching.
    The stack is COMPLETE only when every photo met its feedback record and vice versa, and the
    flight was not cut short (a geofence breach): what was taken is kept, marked incomplete."""
    photos = [Path(p) for p in photos if Path(p).suffix.lower() in PHOTO_SUFFIXES]
    if not photos:
        raise GeotagError(f"no JPEG photos to geotag for stack {out}")
    matching = match_photos(photos, log.feedback)
    home_lat, home_lon, home_alt = log.home
    header = {
        "stack_id": stack_id,
        "plant_id": None,
        "plan": {"name": mission_name, "params": {"source": "drone survey"},
                 "shots": [{"index": i, "img_idx": m.feedback.img_idx} for i, m in enumerate(matching.matches)]},
        "rig": {"vehicle": "MAVLink drone"},
        "pose_prior_sigmas": pose_prior_sigmas(log),
        "geo": {"crs": "EPSG:4326", "world_frame": "ENU", "home_lat_deg": home_lat, "home_lon_deg": home_lon,
                "home_alt_msl_m": home_alt},
    }
    if log.camera is not None:
        intr = log.camera.intrinsics()
        header["camera"] = {"width_px": intr.width_px, "height_px": intr.height_px, "K": intr.K.tolist(),
                            "dist": intr.dist.tolist(), "intrinsics_source": "camera_information"}
    writer = StackWriter.create(out, header, image_format="jpg")
    geo_lines = ["EPSG:4326"]
    for index, m in enumerate(matching.matches):
        fb = m.feedback
        e, n, u = pymap3d.geodetic2enu(fb.lat_deg, fb.lon_deg, fb.alt_msl_m, home_lat, home_lon, home_alt)
        world_T_cam = nadir_world_T_cam((float(e), float(n), float(u)), fb.yaw_deg)
        record = {"world_T_cam": world_T_cam.tolist(), "world_T_cam_source": "gps", "world_T_cam_commanded": None,
                  "gps": {"lat_deg": fb.lat_deg, "lon_deg": fb.lon_deg, "alt_msl_m": fb.alt_msl_m,
                          "alt_rel_m": fb.alt_rel_m},
                  "camera_feedback": {"img_idx": fb.img_idx, "time_usec": fb.time_usec, "yaw_deg": fb.yaw_deg,
                                      "matched_by": m.by},
                  "source_file": m.photo.name,
                  "timestamp_utc": datetime.fromtimestamp(fb.time_usec / 1e6, timezone.utc).strftime(
                      "%Y-%m-%dT%H:%M:%S.%fZ")}
        name = writer.add_encoded_image(index, with_gps_exif(m.photo.read_bytes(), fb), "jpg", record)
        geo_lines.append(f"{Path(name).name} {fb.lon_deg:.9f} {fb.lat_deg:.9f} {fb.alt_msl_m:.3f}")
    atomic_write_text(Path(out) / "geo.txt", "\n".join(geo_lines) + "\n")
    problems = [log.incomplete_reason] if log.incomplete_reason else []
    if matching.photos_without_feedback:
        problems.append(f"{len(matching.photos_without_feedback)} photos had no CAMERA_FEEDBACK "
                        f"({', '.join(p.name for p in matching.photos_without_feedback[:5])})")
    if matching.feedback_without_photo:
        problems.append(f"{len(matching.feedback_without_photo)} triggers have no photo (image "
                        f"{', '.join(str(f.img_idx) for f in matching.feedback_without_photo[:5])})")
    if problems:
        writer.mark_incomplete("; ".join(problems))
    else:
        writer.mark_complete()
    logger.info("stack %s: %d geotagged photos (%d by time)", out, len(matching.matches),
                sum(m.by == "time" for m in matching.matches))
    return matching
