"""The items to upload from a file the user names, chosen by its suffix: a mission YAML (planned
here), a QGroundControl .plan (read into a mission file, as `rig mission import` does, then planned:
its unsupported items are refused by name, and a survey whose stored items differ from the
regenerated grid is logged), or a QGC WPL file (its items as written)."""

from __future__ import annotations

import logging
from pathlib import Path

from missions.convert import import_mission
from missions.errors import MissionFileError
from missions.items import MissionItem
from missions.mission_file import load_mission, resolve
from missions.planner import plan_mission
from missions.wpl import read_wpl

logger = logging.getLogger(__name__)

YAML_SUFFIXES = (".yaml", ".yml")
PLAN_SUFFIXES = (".plan",)
WPL_SUFFIXES = (".waypoints", ".wpl", ".txt")


def load_items(path: str | Path) -> tuple[MissionItem, ...]:
    """The mission items `path` describes, ready to upload (seq 0..N-1)."""
    return load_uploads(path)[0]


def load_uploads(path: str | Path) -> tuple[tuple[MissionItem, ...], tuple[MissionItem, ...] | None]:
    """What `path` puts on the vehicle, each ready to upload (seq 0..N-1): the mission items and
    the geofence items (MAV_MISSION_TYPE_FENCE; empty for a mission without a geofence, None for a
    WPL file, which cannot say whether it has one)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in YAML_SUFFIXES:
        plan = plan_mission(load_mission(path))
        return tuple(plan.items), plan.fence_items
    if suffix in PLAN_SUFFIXES:
        imported = import_mission(path)
        for note in imported.notes:
            logger.warning("%s: %s", path, note)
        plan = plan_mission(resolve(imported.spec, str(path), base_dir=path.parent))
        return tuple(plan.items), plan.fence_items
    if suffix in WPL_SUFFIXES:
        return tuple(read_wpl(path)), None
    raise MissionFileError(f"{path}: cannot tell the mission format from the suffix {suffix!r} "
                           f"(expected {', '.join(YAML_SUFFIXES + PLAN_SUFFIXES + WPL_SUFFIXES)})")
