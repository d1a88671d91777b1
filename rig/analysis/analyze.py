"""One reconstruction's analysis, the entry point the queue's worker calls after each
reconstruction: `analyze_reconstruction(recon_dir)` segments the plant and measures it (a stack of
a plant) or computes the properly cut grass share (any other reconstruction, e.g. a drone
survey), and writes RECON/analysis/: analysis.json plus the pictures (plant views, thumbnail,
grass map) and the highlighted grass PLY.

Bad input is data: an empty or tiny cloud, no plane, no plant, a missing points.ply all give a
result whose `reason` says so, and the JSON is still written.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Sequence

from rig.analysis.cloud import Reconstruction, load_reconstruction
from rig.analysis.grass import GrassResult, Method, analyze_grass, write_highlight_ply
from rig.analysis.metrics import MetricsConfig, PlantMetrics, plant_metrics
from rig.analysis.segment import SegmentConfig, Segmentation, segment_plant
from rig.analysis.settings import grass_profile
from rig.analysis import views
from rig.core.atomic import atomic_write_text
from rig.core.configio import to_plain

logger = logging.getLogger(__name__)

Kind = Literal["plant", "grass"]
ANALYSIS_VERSION = 1


@dataclass(frozen=True, slots=True)
class PlantResult:
    """The plant of one scan: its segmentation and metrics (metrics None when no plant was found;
    `reason` says why)."""

    plant_id: str | None
    segmentation: Segmentation
    metrics: PlantMetrics | None
    reason: str | None

    def to_json(self) -> dict:
        seg = self.segmentation
        plane = None if seg.plane is None else {
            "normal": seg.plane.normal.tolist(), "offset": seg.plane.offset, "threshold": seg.plane.threshold,
            "num_inliers": int(seg.plane.inliers.sum()), "tilt_deg": seg.plane.tilt_deg()}
        return {"plant_id": self.plant_id, "reason": self.reason, "counts": seg.counts, "tray_plane": plane,
                "tray_T_world": seg.tray_T_world.tolist(),
                "metrics": None if self.metrics is None else self.metrics.to_json()}


@dataclass(frozen=True, slots=True)
class AnalysisResult:
    """What `analyze_reconstruction` found and wrote. files: name -> path of what was written."""

    recon_dir: Path
    out_dir: Path | None
    scale: str
    plant_id: str | None
    stack_id: str | None
    created_utc: str | None
    bed: str | None
    plant: PlantResult | None
    grass: GrassResult | None
    problems: tuple[str, ...]
    seconds: float
    files: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when every analysis that ran produced its numbers."""
        return all(r is None or r.reason is None for r in (self.plant, self.grass))

    def to_json(self) -> dict:
        return {"version": ANALYSIS_VERSION, "recon_dir": str(self.recon_dir), "scale": self.scale,
                "length_unit": "m" if self.scale == "metric" else "unitless",
                "scale_note": None if self.scale == "metric" else
                "no pose priors: the reconstruction's gauge is arbitrary, lengths are unitless",
                "plant_id": self.plant_id, "stack_id": self.stack_id, "created_utc": self.created_utc,
                "bed": self.bed, "problems": list(self.problems), "seconds": self.seconds,
                "plant": None if self.plant is None else self.plant.to_json(),
                "grass": None if self.grass is None else self.grass.to_json(), "files": self.files,
                "analysed_utc": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}


def analyze_plant(recon: Reconstruction, segment: SegmentConfig = SegmentConfig(),
                  metrics: MetricsConfig = MetricsConfig()) -> PlantResult:
    """Segment and measure the plant of `recon`."""
    seg = segment_plant(recon, segment)
    if not seg.found:
        return PlantResult(recon.plant_id, seg, None, seg.reason)
    m = plant_metrics(seg.plant_points, recon.cloud.colors_rgb[seg.plant_index], recon.unit, metrics)
    return PlantResult(recon.plant_id, seg, m, None)


def _first_image(recon: Reconstruction) -> Path | None:
    """The middle registered image of the stack, for the report's thumbnail (None when not found)."""
    if not recon.source or not recon.image_names:
        return None
    name = recon.image_names[len(recon.image_names) // 2]
    for candidate in (Path(recon.source) / "images" / name, Path(recon.source) / name):
        if candidate.is_file():
            return candidate
    return None


def _write_outputs(recon: Reconstruction, plant: PlantResult | None, grass: GrassResult | None, out: Path) -> dict[str, str]:
    files: dict[str, str] = {}
    label = recon.plant_id or recon.stack_id or recon.recon_dir.name
    if plant is not None:
        seg = plant.segmentation
        colours = recon.cloud.colors_rgb[seg.plant_index]
        title = f"{label}: {seg.plant_points.shape[0]} plant points" if plant.reason is None else f"{label}: {plant.reason}"
        files["plant_views"] = str(views.plant_views_png(out / "plant_views.png", seg.plant_points, colours, recon.unit,
                                                         title[:110]))
    if grass is not None:
        pct = ("no percentage" if grass.percent_cut is None
               else f"{grass.percent_cut:.1f} % of the {grass.basis} properly cut ({grass.method})")
        files["grass_map"] = str(views.grass_map_png(out / "grass_map.png", grass.cells, recon.unit, f"{label}: {pct}"))
        if recon.cloud.size:
            write_highlight_ply(out / "grass_cut.ply", recon.cloud, grass.cut)
            files["grass_ply"] = str(out / "grass_cut.ply")
    image = _first_image(recon)
    if image is not None:
        thumb = views.thumbnail_jpg(out / "thumbnail.jpg", image)
        if thumb is not None:
            files["thumbnail"] = str(thumb)
    return files


def _keep_other_kinds(doc: dict, path: Path, kinds) -> dict:
    """`doc` with the sections (and pictures) of the kinds not analysed now taken from the
    analysis.json at `path`, so that `rig analyze grass` on a plant's reconstruction adds its
    grass share instead of erasing the plant's metrics."""
    try:
        earlier = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return doc
    if not isinstance(earlier, dict):
        return doc
    for kind in ("plant", "grass"):
        if kind not in kinds and isinstance(earlier.get(kind), dict):
            doc[kind] = earlier[kind]
    kept = earlier.get("files") if isinstance(earlier.get("files"), dict) else {}
    doc["files"] = {**{k: v for k, v in kept.items() if isinstance(v, str) and Path(v).is_file()}, **doc["files"]}
    return doc


def analyze_reconstruction(recon_dir: str | Path, kinds: Sequence[Kind] | None = None, *, grass_method: Method = "rgb",
                           grass_profile_name: str | None = None, profiles_file: str | Path | None = None,
                           out_dir: str | Path | None = None, write: bool = True,
                           segment: SegmentConfig = SegmentConfig(), metrics: MetricsConfig = MetricsConfig()) -> AnalysisResult:
    """Analyse the reconstruction in `recon_dir`; kinds None: "plant" for a plant's stack, else
    "grass". Writes analysis.json and pictures into `out_dir` (default RECON/analysis) unless
    `write` is False. Raises AnalysisError / ConfigError only for unreadable input or settings."""
    t0 = time.perf_counter()
    recon = load_reconstruction(recon_dir)
    if kinds is None:
        kinds = ("plant",) if recon.plant_id is not None else ("grass",)
    plant = analyze_plant(recon, segment, metrics) if "plant" in kinds else None
    grass = None
    if "grass" in kinds:
        name, profile = grass_profile(grass_profile_name, profiles_file)
        grass = analyze_grass(recon, name, profile, grass_method)
    out = Path(out_dir) if out_dir is not None else recon.recon_dir / "analysis"
    files = _write_outputs(recon, plant, grass, out) if write else {}
    seconds = time.perf_counter() - t0
    result = AnalysisResult(recon.recon_dir, out if write else None, recon.scale, recon.plant_id, recon.stack_id,
                            recon.created_utc, recon.bed_name, plant, grass, recon.problems, seconds, files)
    if write:
        doc = _keep_other_kinds(to_plain(result.to_json(), finite=True), out / "analysis.json", kinds)
        atomic_write_text(out / "analysis.json", json.dumps(doc, indent=1, allow_nan=False))
        files["analysis"] = str(out / "analysis.json")
    for r in (plant, grass):
        if r is not None and r.reason:
            logger.warning("%s: %s", recon.recon_dir, r.reason)
    return result

