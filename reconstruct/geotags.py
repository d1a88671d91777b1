"""GPS positions from photos' EXIF as position priors: latitude, longitude and altitude read with
Pillow, converted by pymap3d (WGS84) into a local east-north-up frame in metres at the first
photo's position, the frame a geotagged drone stack uses (at home).

A GPS fix says where the camera was, not how it was turned, so `position_priors` returns
(4, 4) world_T_cam priors whose rotation is the identity placeholder and the pipeline treats
them as positions only (`Dataset.prior_rotation_known` False).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d
from PIL import Image

from rig.core.images import pil_read_errors

logger = logging.getLogger(__name__)

_GPS_IFD = 0x8825
_LAT_REF, _LAT, _LON_REF, _LON, _ALT_REF, _ALT = 1, 2, 3, 4, 5, 6
# a consumer GPS's horizontal accuracy: what a photo's EXIF position is trusted to
EXIF_GPS_SIGMA_M = 3.0


@dataclass(frozen=True, slots=True)
class GpsFix:
    """One photo's EXIF position: WGS84 degrees (north, east positive), altitude metres
    (above the EXIF reference, usually mean sea level; 0 when the photo has none)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def _degrees(dms, ref) -> float | None:
    """EXIF (degrees, minutes, seconds) rationals and an N/S/E/W reference -> signed degrees."""
    try:
        d, m, s = (float(v) for v in dms)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    value = d + m / 60.0 + s / 3600.0
    ref = ref.decode(errors="replace") if isinstance(ref, bytes) else str(ref or "")
    return -value if ref.strip().upper() in ("S", "W") else value


def exif_gps(path: str | Path) -> GpsFix | None:
    """The GPS position in a photo's EXIF, or None when it has none, it cannot be read, or its
    altitude is missing or not a number (a position prior is three-dimensional)."""
    try:
        with Image.open(path) as im:
            gps = im.getexif().get_ifd(_GPS_IFD)
    except pil_read_errors() as exc:
        logger.debug("%s: no EXIF GPS (%s)", path, exc)
        return None
    if not gps or _LAT not in gps or _LON not in gps:
        return None
    lat, lon = _degrees(gps.get(_LAT), gps.get(_LAT_REF)), _degrees(gps.get(_LON), gps.get(_LON_REF))
    if lat is None or lon is None or not (-90 <= lat <= 90 and -180 <= lon <= 180):
        return None
    try:
        alt = float(gps[_ALT])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        alt = math.nan
    if not math.isfinite(alt):  # read as 0 m, a fix without it sat a flight's height below the others
        logger.debug("%s: EXIF GPS without a usable altitude (%r)", path, gps.get(_ALT))
        return None
    below = gps.get(_ALT_REF) in (1, b"\x01")
    return GpsFix(lat, lon, -alt if below else alt)


def enu_positions_m(fixes: Sequence[GpsFix], origin: GpsFix | None = None) -> np.ndarray:
    """(N, 3) float64 east, north, up metres of `fixes` from `origin` (default: the first fix)."""
    if not fixes:
        return np.zeros((0, 3))
    o = origin or fixes[0]
    lat = np.array([f.lat_deg for f in fixes])
    lon = np.array([f.lon_deg for f in fixes])
    alt = np.array([f.alt_m for f in fixes])
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m)
    return np.column_stack([e, n, u]).astype(np.float64)


def position_priors(fixes: Sequence[GpsFix]) -> list[np.ndarray]:
    """(4, 4) world_T_cam per fix: the ENU position, identity rotation (unknown orientation)."""
    priors = []
    for c in enu_positions_m(fixes):
        T = np.eye(4)
        T[:3, 3] = c
        priors.append(T)
    return priors
