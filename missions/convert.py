"""Other tools' mission files -> a rig mission file: a QGroundControl .plan, a `QGC WPL 110` file,
or a KML polygon (which holds only the area, so the survey's parameters come from a template
mission file). The result is validated as `rig mission plan` would load it before it is returned."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from missions import items as it
from missions.errors import MissionFileError
from missions.files import read_text
from missions.geodesy import LocalFrame
from missions.item_import import ImportedMission
from missions.kml import parse_kml_polygon
from missions.mission_file import MissionFile, dump_mission_yaml, load_mission, resolve
from missions.planner import plan_mission
from missions.qgc_plan import parse_plan
from missions.wpl import parse_wpl
from rig.core import configio
from rig.core.errors import ConfigError

#: Farthest a KML polygon may be from its template's home: a survey drone's flight from take-off
#: on one battery is a few kilometres.
MAX_HOME_DISTANCE_M = 10_000.0


@dataclasses.dataclass(frozen=True, slots=True)
class Imported:
    """An imported mission: the mission file, its YAML text, what was skipped (with
    `skip_unsupported`; otherwise skipping is an error) and notes the user must read."""

    spec: MissionFile
    yaml_text: str
    skipped: tuple[str, ...]
    notes: tuple[str, ...] = ()


def detect_format(text: str) -> str:
    """'plan', 'wpl' or 'kml' from the file's content."""
    head = text.lstrip()[:200]
    if head.startswith("QGC WPL"):
        return "wpl"
    if head.startswith("{"):
        return "plan"
    if head.startswith("<") and "kml" in text[:2000].lower():
        return "kml"
    raise MissionFileError("not a QGroundControl .plan (JSON), a 'QGC WPL 110' file or a KML file")


def import_mission(
    path: str | Path, template: str | Path | None = None, speed_m_s: float | None = None, skip_unsupported: bool = False
) -> Imported:
    """Read `path` (format from its content) into a validated mission file."""
    path = Path(path)
    text = read_text(path)
    try:
        kind = detect_format(text)
    except MissionFileError as exc:
        raise MissionFileError(f"{path}: {exc}") from None
    source = str(path)
    notes: list[str] = []
    if kind == "kml":
        if template is None:
            raise MissionFileError(f"{path}: a KML file holds only the survey polygon: give --template MISSION.yaml for altitude, speed, spacing ...")
        polygon = parse_kml_polygon(text.encode("utf-8"), source)
        load_mission(template)  # the template must be a valid mission itself
        spec_t = configio.build(MissionFile, configio.load_yaml(template), str(template))
        spec = dataclasses.replace(spec_t, polygon_latlon=polygon, polygon_file=None)
        _check_home_near(spec, polygon, path, template)
        skipped: list[str] = []
        header = f"Imported by rig mission import from {path.name} (polygon) and {Path(template).name} (parameters)."
    else:
        imported = parse_plan(text, source) if kind == "plan" else _from_wpl(text, source)
        skipped = list(imported.unsupported)
        if skipped and not skip_unsupported:
            listing = "\n  ".join(skipped)
            raise MissionFileError(
                f"{path}: {len(skipped)} item(s) have no place in a rig mission file (nothing was written; "
                f"--skip-unsupported imports the rest):\n  {listing}"
            )
        fields = imported.mission_fields(default_speed_m_s=speed_m_s)
        if fields.get("speed_m_s") is None:
            raise MissionFileError(f"{path}: no DO_CHANGE_SPEED item or hoverSpeed gives the flight speed: give --speed-m-s")
        if fields.get("altitude_m") is None:
            raise MissionFileError(f"{path}: no survey, take-off or waypoint gives an altitude")
        try:
            spec = configio.build(MissionFile, fields, source)
        except ConfigError as exc:
            raise MissionFileError(str(exc)) from None
        header = f"Imported by rig mission import from {path.name}."
        if imported.survey_items:
            spec, note = _match_stored_survey(spec, source, imported.survey_items)
            if note:
                notes.append(note)
                header += f"\nNote: {note}"
        if skipped:
            header += "\nSkipped (no mission-file key):\n" + "\n".join(f"  {s}" for s in skipped)
    plan_mission(resolve(spec, source))  # the checks `rig mission plan` makes, before anything is written
    return Imported(spec=spec, yaml_text=dump_mission_yaml(spec, header), skipped=tuple(skipped), notes=tuple(notes))


def _check_home_near(spec: MissionFile, polygon, path: Path, template) -> None:
    """The template's home must be where this field's flights take off: a template written for
    another field planned a 13 000 km survey without a word."""
    if spec.home_latlon is None:  # home is then the polygon's first vertex
        return
    offsets = LocalFrame(*spec.home_latlon).to_local(np.array(polygon, dtype=np.float64))
    distance_m = float(np.min(np.linalg.norm(offsets, axis=1)))
    if distance_m > MAX_HOME_DISTANCE_M:
        raise MissionFileError(f"{path}: the polygon is {distance_m / 1000:.1f} km from the home_latlon "
                               f"{list(spec.home_latlon)} of the template {template} (more than "
                               f"{MAX_HOME_DISTANCE_M / 1000:g} km): give a template whose home is at this field")


def _match_stored_survey(spec: MissionFile, source: str, stored: tuple) -> tuple[MissionFile, str | None]:
    """Regenerate the survey with each QGroundControl sweep and keep the one whose items are the
    file's stored items (within 2 cm); if none is, keep the parameters and say how far off it is:
    QGroundControl would fly the stored items, rig flies the regenerated grid."""
    best: tuple[float, str] | None = None  # smallest waypoint offset over the sweeps, and its text
    counts = ""
    for sweep in dict.fromkeys((spec.qgc_sweep, "qgc4", "diagonal")):
        candidate = dataclasses.replace(spec, qgc_sweep=sweep)
        plan = plan_mission(resolve(candidate, source))
        ours = plan.items[plan.survey_slice]
        if len(ours) != len(stored) or any(a.command != b.command for a, b in zip(ours, stored)):
            counts = counts or f"{len(stored)} stored survey items, {len(ours)} regenerated ({sweep} sweep)"
            continue
        pos = [(a, b) for a, b in zip(ours, stored) if a.command == it.MAV_CMD_NAV_WAYPOINT]
        frame = plan.survey_frame
        a_xy = frame.to_local(np.array([[a.lat_deg, a.lon_deg] for a, _ in pos]))
        b_xy = frame.to_local(np.array([[b.lat_deg, b.lon_deg] for _, b in pos]))
        off = float(np.linalg.norm(a_xy - b_xy, axis=1).max()) if pos else 0.0
        if off <= 0.02:
            return candidate, None
        if best is None or off < best[0]:
            best = (off, f"stored and regenerated survey waypoints differ by up to {off:.3f} m ({sweep} sweep)")
    worst = best[1] if best is not None else counts
    return spec, (f"the file's stored survey items are not QGroundControl's grid for its parameters ({worst}); "
                  "QGroundControl would fly the stored items, rig flies the regenerated grid")


def _from_wpl(text: str, source: str) -> ImportedMission:
    items = parse_wpl(text, source)
    if not items:
        raise MissionFileError(f"{source}: the waypoint file has no items")
    home = items[0]
    if home.frame not in (it.MAV_FRAME_GLOBAL_INT, it.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) or home.command != it.MAV_CMD_NAV_WAYPOINT:
        raise MissionFileError(f"{source}: line 2: item 0 must be the home position (a global waypoint), got command {home.command} frame {home.frame}")
    imported = ImportedMission(home_altitude_amsl_m=float(home.z))
    imported.fields.update({"home_latlon": [home.lat_deg, home.lon_deg], "home_altitude_amsl_m": float(home.z)})
    for item in items[1:]:
        imported.add_item(f"line {item.seq + 2} (item {item.seq})", item)
    return imported
