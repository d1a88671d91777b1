"""`QGC WPL 110` waypoint files (the text format of QGroundControl and Mission Planner): one line
per item, tab-separated `seq current frame command p1 p2 p3 p4 lat lon alt autocontinue`, item 0
being the home position. Frames are written as the non-INT numbers these tools use (3, 0, 2)."""

from __future__ import annotations

import math
from pathlib import Path

from missions import items as it
from missions.errors import MissionFileError
from missions.files import read_text
from missions.items import MissionItem
from missions.qgc_plan import FROM_PLAN_FRAME

HEADER = "QGC WPL 110"
_TO_WPL_FRAME = {v: k for k, v in FROM_PLAN_FRAME.items()}


def _fmt(v: float) -> str:
    return "nan" if math.isnan(v) else repr(float(v))


def wpl_text(items: tuple[MissionItem, ...] | list[MissionItem]) -> str:
    """The WPL text of uploadable items (lat/lon with 7 decimals: exactly the int32 x 1e7 values)."""
    it.check_sequence(items)
    lines = [HEADER]
    for item in items:
        positional = item.frame != it.MAV_FRAME_MISSION
        lat = f"{item.x / 1e7:.7f}" if positional else "0"
        lon = f"{item.y / 1e7:.7f}" if positional else "0"
        fields = [
            str(item.seq), str(item.current), str(_TO_WPL_FRAME.get(item.frame, item.frame)), str(item.command),
            _fmt(item.param1), _fmt(item.param2), _fmt(item.param3), _fmt(item.param4), lat, lon, _fmt(item.z),
            str(item.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def parse_wpl(text: str, source: str) -> list[MissionItem]:
    """WPL text -> items (seq as in the file, checked to run 0..N-1)."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != HEADER:
        first = lines[0].strip() if lines else ""
        if first.startswith("QGC WPL"):
            raise MissionFileError(f"{source}: line 1: unsupported waypoint file version {first!r} (this rig reads {HEADER!r})")
        raise MissionFileError(f"{source}: line 1: not a waypoint file: expected the header {HEADER!r}, got {first!r}")
    out: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 12:
            raise MissionFileError(f"{source}: line {n}: expected 12 fields (seq current frame command p1..p4 lat lon alt autocontinue), got {len(parts)}")
        try:
            seq, current, frame, command = (int(p) for p in parts[:4])
            p1, p2, p3, p4, lat, lon, alt = (float(p) for p in parts[4:11])
            autocontinue = int(parts[11])
        except ValueError as exc:
            raise MissionFileError(f"{source}: line {n}: {exc}") from None
        positional = frame != it.MAV_FRAME_MISSION
        _check_coordinates(lat, lon, alt, positional, command, f"{source}: line {n}")
        try:
            out.append(MissionItem(
                seq=seq, current=current, frame=FROM_PLAN_FRAME.get(frame, frame), command=command,
                param1=p1, param2=p2, param3=p3, param4=p4,
                x=it.deg_to_e7(lat) if positional else int(lat), y=it.deg_to_e7(lon) if positional else int(lon),
                z=alt, autocontinue=autocontinue,
            ))
        except it.MissionError as exc:
            raise MissionFileError(f"{source}: line {n}: {exc}") from None
    try:
        it.check_sequence(out)
    except it.MissionError as exc:
        raise MissionFileError(f"{source}: {exc}") from None
    return out


def _check_coordinates(lat: float, lon: float, alt: float, positional: bool, command: int, where: str) -> None:
    """Refuse what would reach the vehicle as a wrong position: a latitude or longitude that is not
    a number in range (NaN compares false with every limit), a local coordinate that is not finite,
    and a navigation command (MAV_CMD_NAV_*, but return-to-launch, which has no position) without a
    finite altitude."""
    if positional and not it.valid_latlon_deg(lat, lon):
        raise MissionFileError(f"{where}: latitude {lat!r} / longitude {lon!r} out of range "
                               "(-90..90 and -180..180 degrees)")
    if not positional and not (math.isfinite(lat) and math.isfinite(lon)):
        raise MissionFileError(f"{where}: x {lat!r} / y {lon!r} must be finite numbers")
    if command <= it.MAV_CMD_NAV_LAST and command != it.MAV_CMD_NAV_RETURN_TO_LAUNCH and not math.isfinite(alt):
        raise MissionFileError(f"{where}: altitude {alt!r} of navigation command {command} must be a finite number")


def read_wpl(path: str | Path) -> list[MissionItem]:
    """Read a WPL file (see `parse_wpl`)."""
    text = read_text(path)
    return parse_wpl(text, str(path))
