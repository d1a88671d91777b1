"""The scans of a data directory (DATA/STACK/manifest.json, DATA/STACK/reconstruction/) and their
analyses, one `Scan` per stack or stand-alone reconstruction, for the growth series and the
report. A stack that is incomplete, was never reconstructed or whose reconstruction has no points
is a failed scan with its reason, and so is a stack whose manifest or an analysis whose JSON is
damaged (one bad file never ends the report); a reconstruction not yet analysed is analysed here
(once: the result is kept in RECON/analysis/analysis.json).
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from capture.errors import StackError
from capture.stack import read_stack
from rig.analysis.analyze import analyze_reconstruction
from rig.analysis.errors import AnalysisError
from rig.analysis.settings import METRIC_NAMES
from rig.core.errors import RigError
from rig.core.jsonfile import is_one_of

logger = logging.getLogger(__name__)

MAX_DEPTH = 3  # DATA/[group/]STACK/reconstruction/report.json


@dataclass(frozen=True, slots=True)
class Scan:
    """One scan. status: "ok" (analysed with numbers), "failed" (no numbers; `reason`).
    metrics: metric name -> value (None when not computed); units: metric name -> unit.
    analysis: the analysis JSON (empty for a scan that never reached the analysis)."""

    key: str
    plant_id: str | None
    created_utc: str | None
    night: dt.date | None
    bed: str | None
    status: str
    reason: str | None
    stack_dir: Path | None
    recon_dir: Path | None
    metrics: dict[str, float | None] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    analysis: dict = field(default_factory=dict)


def parse_utc(text: str | None) -> dt.datetime | None:
    if not text:
        return None
    try:
        t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        return None
    return t if t.tzinfo else t.replace(tzinfo=dt.timezone.utc)


def night_of(created_utc: str | None, night_starts_utc_hour: int = 12) -> dt.date | None:
    """The night a scan belongs to: the date on which its night began (scans from
    `night_starts_utc_hour` UTC to the same hour the next day make one night)."""
    t = parse_utc(created_utc)
    if t is None:
        return None
    return (t.astimezone(dt.timezone.utc) - dt.timedelta(hours=night_starts_utc_hour)).date()


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _walk(root: Path, depth: int = 0):
    try:
        entries = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError:
        return
    for p in entries:
        yield p
        if depth + 1 < MAX_DEPTH:
            yield from _walk(p, depth + 1)


def _analysis_of(recon_dir: Path, reanalyse: bool) -> tuple[dict | None, str | None]:
    path = recon_dir / "analysis" / "analysis.json"
    data = None if reanalyse else _read_json(path)
    if data is not None:
        return data, None
    try:
        analyze_reconstruction(recon_dir)
    except (RigError, OSError) as exc:  # an unreadable file is this scan's failure, not the report's
        return None, f"analysis failed: {exc}"
    return _read_json(path), None


def _kind(value, kinds: tuple[type, ...], where: str, what: str):
    """`value` when it is None or one of `kinds` (a bool is no number), else ValueError naming `where`."""
    if value is not None and not is_one_of(value, kinds):
        raise ValueError(f"{where}: expected {what} or null, got {value!r:.60}")
    return value


def _number(value, where: str) -> float | None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number or null, got {value!r}")
    return _kind(value, (int, float), where, "a number")


def _check_shown(data: dict, plant: dict, grass: dict) -> None:
    """ValueError naming the first key, of those the report shows, whose type is wrong."""
    for k, v in (_kind(data.get("files"), (dict,), "files", "an object") or {}).items():
        _kind(v, (str,), f"files.{k}", "a path")
    _kind(data.get("scale_note"), (str,), "scale_note", "a text")
    for k, v in enumerate(_kind(data.get("problems"), (list,), "problems", "a list") or []):
        _kind(v, (str,), f"problems[{k}]", "a text")
    metrics = plant.get("metrics") or {}
    for name in METRIC_NAMES:
        m = _kind(metrics.get(name), (dict,), f"plant.metrics.{name}", "an object") or {}
        _kind(m.get("num_points"), (int,), f"plant.metrics.{name}.num_points", "a count")
        _kind(m.get("note"), (str,), f"plant.metrics.{name}.note", "a text")
    _kind(metrics.get("num_points"), (int,), "plant.metrics.num_points", "a count")
    colour = _kind(metrics.get("colour"), (dict,), "plant.metrics.colour", "an object") or {}
    for k, v in enumerate(_kind(colour.get("mean_rgb"), (list,), "plant.metrics.colour.mean_rgb", "a list") or []):
        _number(v, f"plant.metrics.colour.mean_rgb[{k}]")
    for key in ("mean_hue_deg", "mean_exg"):
        _number(colour.get(key), f"plant.metrics.colour.{key}")
    plane = _kind(plant.get("tray_plane"), (dict,), "plant.tray_plane", "an object") or {}
    for key in ("offset", "tilt_deg"):
        _number(plane.get(key), f"plant.tray_plane.{key}")
    for key in ("percent_cut_of_points", "percent_cut_of_all"):
        _number(grass.get(key), f"grass.{key}")
    for key in ("num_points", "num_vegetation"):
        _kind(grass.get(key), (int,), f"grass.{key}", "a count")


def _results(data: dict) -> tuple[dict[str, float | None], dict[str, str], str | None]:
    """An analysis JSON's metrics, their units and its failure reason; ValueError naming the key
    whose type is wrong."""
    metrics, units, reason = {}, {}, None
    plant, grass = data.get("plant"), data.get("grass")
    for name, section in (("plant", plant), ("grass", grass)):
        if section is not None and not isinstance(section, dict):
            raise ValueError(f"{name}: expected an object or null, got {section!r}")
    if plant is not None:
        reason = plant.get("reason")
        found = plant.get("metrics") or {}
        if not isinstance(found, dict):
            raise ValueError(f"plant.metrics: expected an object, got {found!r}")
        for name, m in found.items():
            if isinstance(m, dict) and "value" in m:
                if not isinstance(m.get("unit"), str):
                    raise ValueError(f"plant.metrics.{name}.unit: expected a unit, got {m.get('unit')!r}")
                metrics[name], units[name] = _number(m["value"], f"plant.metrics.{name}.value"), m["unit"]
    if grass is not None:
        reason = reason or grass.get("reason")
        metrics["percent_cut"], units["percent_cut"] = _number(grass.get("percent_cut"), "grass.percent_cut"), "%"
    if reason is not None and not isinstance(reason, str):
        raise ValueError(f"reason: expected a text, got {reason!r}")
    _check_shown(data, plant or {}, grass or {})
    return metrics, units, reason


def _scan_from_analysis(key: str, stack_dir: Path | None, recon_dir: Path, data: dict, manifest: dict,
                        start_hour: int) -> Scan:
    created = manifest.get("created_utc") or data.get("created_utc")
    plant_id = manifest.get("plant_id") or data.get("plant_id")
    bed = (manifest.get("rig") or {}).get("name") or data.get("bed")
    created = created if isinstance(created, str) else None
    plant_id = plant_id if isinstance(plant_id, str) else None
    bed = bed if isinstance(bed, str) else None
    try:
        metrics, units, reason = _results(data)
    except ValueError as exc:
        return Scan(key, plant_id, created, night_of(created, start_hour), bed, "failed",
                    f"damaged analysis {recon_dir / 'analysis' / 'analysis.json'}: {exc}", stack_dir, recon_dir)
    return Scan(key, plant_id, created, night_of(created, start_hour), bed, "failed" if reason else "ok", reason,
                stack_dir, recon_dir, metrics, units, data)


def find_scans(data_dir: str | Path, night_starts_utc_hour: int = 12, reanalyse: bool = False,
               job_notes: Mapping[Path, str] | None = None) -> list[Scan]:
    """Every stack and reconstruction under `data_dir`, oldest first; `job_notes` (resolved stack
    path -> what the job queue says of it) is the reason given for a stack without a reconstruction."""
    root = Path(data_dir)
    if not root.is_dir():
        raise AnalysisError(f"{root}: no such data directory")
    stacks: dict[Path, dict] = {}
    recons: list[Path] = []
    scans: list[Scan] = []
    damaged: set[Path] = set()
    for d in _walk(root):
        manifest = _read_json(d / "manifest.json") if (d / "manifest.json").is_file() else None
        if manifest is not None and manifest.get("format") == "rig-stack":
            try:
                stacks[d.resolve()] = read_stack(d).manifest
            except StackError as exc:
                damaged.add(d.resolve())
                scans.append(Scan(str(d.resolve()), None, None, None, None, "failed", f"damaged stack: {exc}",
                                  d.resolve(), None))
        if (d / "report.json").is_file() or (d / "points.ply").is_file():
            recons.append(d)
    recon_of_stack: dict[Path, Path] = {}
    known = stacks.keys() | damaged
    for r in recons:
        inputs = (_read_json(r / "report.json") or {}).get("input")
        source = inputs.get("source") if isinstance(inputs, dict) else None
        named = Path(source).resolve() if isinstance(source, str) and source else None
        parent = r.parent.resolve()
        # the path report.json recorded, unless it names no stack here and the folder around the
        # reconstruction is one: the data directory was moved since (a new disk, a restored backup)
        stack = named if named in known else parent if parent in known else named or parent
        if stack in damaged:
            continue  # listed once, as the damaged stack
        if stack in stacks:
            recon_of_stack.setdefault(stack, r)
        else:
            data, err = _analysis_of(r, reanalyse)
            if data is None:
                scans.append(Scan(str(r), None, None, None, None, "failed", err, None, r))
            else:
                scans.append(_scan_from_analysis(str(r), None, r, data, {}, night_starts_utc_hour))
    for stack, manifest in stacks.items():
        created = manifest.get("created_utc")
        base = dict(key=str(stack), plant_id=manifest.get("plant_id"), created_utc=created,
                    night=night_of(created, night_starts_utc_hour), bed=(manifest.get("rig") or {}).get("name"),
                    stack_dir=stack)
        r = recon_of_stack.get(stack)
        if r is None:
            status = manifest.get("status")
            why = (f"the capture is incomplete: {manifest.get('incomplete_reason') or 'no reason recorded'}"
                   if status == "incomplete" else "the capture is still in progress" if status == "in_progress"
                   else (job_notes or {}).get(stack, "the stack was not reconstructed"))
            scans.append(Scan(**base, status="failed", reason=why, recon_dir=None))
            continue
        data, err = _analysis_of(r, reanalyse)
        if data is None:
            scans.append(Scan(**base, status="failed", reason=err, recon_dir=r))
        else:
            scans.append(_scan_from_analysis(str(stack), stack, r, data, manifest, night_starts_utc_hour))
    far_future = dt.datetime.max.replace(tzinfo=dt.timezone.utc)
    return sorted(scans, key=lambda s: (parse_utc(s.created_utc) or far_future, s.key))
