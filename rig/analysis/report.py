"""The report of a data directory: per night, every scan with its metrics, alerts, pictures and
failures, and a growth overview across nights (`build_report(data_dir, out_dir)`). The pages
(report_html) are offline: every picture is copied beside them into OUT/assets/, nothing is
fetched from a network.
"""

from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from rig.analysis.growth import PlantSeries, plant_ids, plant_series, write_series
from rig.analysis.report_html import night_page, overview_page
from rig.analysis.scans import Scan, find_scans
from rig.analysis.settings import load_growth_bands
from rig.analysis.views import growth_png
from rig.core.atomic import atomic_write_bytes, atomic_write_text
from rig.core.ids import file_stem

logger = logging.getLogger(__name__)

PICTURES = ("thumbnail", "plant_views", "grass_map")


@dataclass(frozen=True, slots=True)
class ReportResult:
    """index: the overview page; nights: night -> its page (None: undated reconstructions)."""

    index: Path
    nights: dict[dt.date | None, Path]
    num_scans: int
    num_failed: int


def _copy_asset(src: str | None, assets: Path, name: str) -> str | None:
    """Copy `src` into `assets` as `name` (atomically) and return its path relative to the page."""
    if not src or not Path(src).is_file():
        return None
    atomic_write_bytes(assets / name, Path(src).read_bytes())
    return f"assets/{name}"


def _scan_pictures(scan: Scan, index: int, assets: Path) -> dict[str, str]:
    files = scan.analysis.get("files") or {}
    out = {}
    for kind in PICTURES:
        src = files.get(kind)
        if src and not Path(src).is_file() and scan.recon_dir is not None:  # the data directory was moved
            beside = scan.recon_dir / "analysis" / Path(src).name
            src = str(beside) if beside.is_file() else src
        rel = _copy_asset(src, assets, f"scan{index:03d}_{kind}{Path(src).suffix if src else ''}")
        if rel:
            out[kind] = rel
    return out


def _page_name(night: dt.date | None) -> str:
    return "undated.html" if night is None else f"night-{night.isoformat()}.html"


def build_report(data_dir: str | Path, out_dir: str | Path, night: dt.date | None = None,
                 bands_file: str | Path | None = None, reanalyse: bool = False,
                 job_notes: Mapping[Path, str] | None = None) -> ReportResult:
    """Write OUT/index.html (growth overview) and one page per night (only `night` when given;
    the overview always covers every night). Without any scan nothing is written (num_scans 0),
    so that a wrong or unmounted data folder does not blank an earlier report's overview.
    `job_notes` are the queue's words on stacks not yet reconstructed (`find_scans`)."""
    out = Path(out_dir)
    assets = out / "assets"
    bands = load_growth_bands(bands_file)
    scans = find_scans(data_dir, bands.night_starts_utc_hour, reanalyse, job_notes)
    if not scans:
        return ReportResult(out / "index.html", {}, 0, 0)
    assets.mkdir(parents=True, exist_ok=True)
    ids = plant_ids(scans)
    nights = sorted({s.night for s in scans if s.night is not None})
    if night is not None and night not in nights:
        logger.warning("no scan on the night of %s in %s", night, data_dir)
    wanted = [night] if night is not None else nights + ([None] if any(s.night is None for s in scans) else [])
    pictures = {s.key: _scan_pictures(s, k, assets) for k, s in enumerate(scans) if s.night in wanted}
    full: dict[str, PlantSeries] = {pid: plant_series(scans, pid, bands) for pid in ids}
    for pid, series in full.items():
        write_series(series, assets)
    pages: dict[dt.date | None, Path] = {}
    # nav links: the pages written now and those an earlier run left in `out` (no dead links)
    links = {m: _page_name(m) for m in nights if m in wanted or (out / _page_name(m)).is_file()}
    for n in wanted:
        tonight = [s for s in scans if s.night == n]
        upto = [s for s in scans if n is not None and s.night is not None and s.night <= n]
        series = {pid: plant_series(upto, pid, bands) for pid in ids if any(s.plant_id == pid for s in tonight)}
        curves = {}
        for pid, ser in series.items():
            rows = [(p.night, p.values) for p in ser.points]
            if not any(v.get("height") is not None for _, v in rows):
                continue  # no good night yet: nothing to draw
            name = f"curve_{file_stem(pid)}_{n.isoformat() if n else 'undated'}.png"
            growth_png(assets / name, {pid: rows}, ("height", "hull_volume"), ser.units, f"{pid} up to {n}")
            curves[pid] = f"assets/{name}"
        html = night_page(n, tonight, pictures, series, curves, links, str(data_dir))
        pages[n] = out / _page_name(n)
        atomic_write_text(pages[n], html)
    overview_png = None
    if full:
        growth_png(assets / "overview_growth.png", {pid: [(p.night, p.values) for p in s.points] for pid, s in full.items()},
                   ("height", "hull_volume", "projected_area"), next(iter(full.values())).units, "growth of every plant")
        overview_png = "assets/overview_growth.png"
    index = out / "index.html"
    atomic_write_text(index, overview_page(scans, full, overview_png, {n: p.name for n, p in pages.items()},
                                           links, str(data_dir)))
    failed = sum(1 for s in scans if s.status != "ok")
    logger.info("report of %d scans (%d failed) in %s", len(scans), failed, out)
    return ReportResult(index, pages, len(scans), failed)


