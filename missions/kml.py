"""Survey polygons from KML files, as QGroundControl imports them: the outer ring of the file's first
`Polygon` (coordinates are "lon,lat[,alt]" tuples), without the closing repeat of the first vertex."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from missions.errors import MissionFileError
from missions.files import read_text
from missions.items import valid_latlon_deg

_KML_NS = "{http://www.opengis.net/kml/2.2}"


def read_kml_polygon(path: str | Path) -> tuple[tuple[float, float], ...]:
    """Return the first polygon's outer ring as ((lat, lon), ...) in degrees."""
    return parse_kml_polygon(read_text(path).encode("utf-8"), str(path))


def parse_kml_polygon(text: bytes | str, source: str) -> tuple[tuple[float, float], ...]:
    """Parse KML text (see `read_kml_polygon`); `source` names the file in errors."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line, column = exc.position
        raise MissionFileError(f"{source}: line {line}, column {column}: not a KML (XML) file: {exc}") from None
    polygon = _first(root, "Polygon")
    if polygon is None:
        raise MissionFileError(f"{source}: no <Polygon> in the KML file (QGroundControl imports the first polygon)")
    outer = _first(polygon, "outerBoundaryIs")
    ring = _first(outer, "LinearRing") if outer is not None else None
    coords = _first(ring, "coordinates") if ring is not None else None
    if coords is None or not (coords.text or "").strip():
        raise MissionFileError(f"{source}: the polygon has no outerBoundaryIs/LinearRing/coordinates")
    points: list[tuple[float, float]] = []
    for i, token in enumerate(coords.text.split()):
        parts = token.split(",")
        try:
            lon, lat = float(parts[0]), float(parts[1])
        except (IndexError, ValueError):
            raise MissionFileError(f"{source}: polygon coordinate {i} is {token!r}, expected 'lon,lat[,alt]'") from None
        if not valid_latlon_deg(lat, lon):
            raise MissionFileError(f"{source}: polygon coordinate {i} ({token}) is out of range for lon,lat degrees")
        points.append((lat, lon))
    if len(points) > 1 and points[0] == points[-1]:
        points.pop()
    if len(points) < 3:
        raise MissionFileError(f"{source}: the polygon has {len(points)} distinct vertices, a survey needs at least 3")
    return tuple(points)


def _first(element: ET.Element, name: str) -> ET.Element | None:
    """The first descendant called `name`, with or without the KML 2.2 namespace."""
    found = element.find(f".//{_KML_NS}{name}")
    return found if found is not None else element.find(f".//{name}")
