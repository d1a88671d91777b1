"""Growth over nights: a plant's scans as a time series (one value per night and metric), its
relative growth rate, and alerts when it leaves its bed's band (settings.GrowthBands).

All nights share one frame: the robot's world frame, which the pose priors fix, with each night's
own tray plane as height zero (so a tray that sits a few millimetres differently, or a slightly
different gauge, does not show up as growth); every night's tray offset and tilt are in the series
for inspection.

Only metric nights are comparable: a reconstruction without pose priors has its own arbitrary
scale, so its unitless lengths say nothing about growth. In a series with metric nights a unitless
night keeps its scan but no values (its `note` says why); a series of unitless nights only shows
each night's numbers and has no rates.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.analysis.scans import Scan, parse_utc
from rig.analysis.settings import METRIC_NAMES, BedBand, GrowthBands
from rig.core.atomic import atomic_write_text
from rig.core.ids import file_stem


@dataclass(frozen=True, slots=True)
class SeriesPoint:
    """One night of a plant: the latest scan of that night (failed scans are kept: they are
    reported, with no values)."""

    night: dt.date
    scan: Scan
    values: dict[str, float | None]
    note: str | None = None


@dataclass(frozen=True, slots=True)
class Alert:
    """A plant outside its band on `night`: which metric and why."""

    plant_id: str
    night: dt.date
    metric: str
    message: str


@dataclass(frozen=True, slots=True)
class PlantSeries:
    """A plant's nights, oldest first; rates_per_day: metric -> relative growth rate over the
    last window (None with fewer than two good nights); alerts raised on the last night;
    undated: the plant's scans without a readable created_utc (in no night)."""

    plant_id: str
    bed: str | None
    points: tuple[SeriesPoint, ...]
    units: dict[str, str]
    rates_per_day: dict[str, float | None]
    alerts: tuple[Alert, ...]
    undated: tuple[Scan, ...] = ()


def length_unit(scan: Scan) -> str | None:
    """The length unit of a scan's plant metrics ("m", "unitless"; None without any)."""
    unit = scan.analysis.get("length_unit")
    if isinstance(unit, str):
        return unit
    height = scan.units.get("height")
    return None if height is None else height.split("^")[0]


def series_points(scans: list[Scan], plant_id: str) -> list[SeriesPoint]:
    """The plant's nights: per night the latest successful scan, else the latest failed one. When
    some nights are metric, the values of the others (unitless, arbitrary scale) are left out."""
    by_night: dict[dt.date, Scan] = {}
    for s in scans:
        if s.plant_id != plant_id or s.night is None:
            continue
        prev = by_night.get(s.night)
        if prev is None or (s.status == "ok") >= (prev.status == "ok"):
            by_night[s.night] = s
    metric = any(s.status == "ok" and length_unit(s) == "m" for s in by_night.values())
    out = []
    for n in sorted(by_night):
        s = by_night[n]
        if s.status != "ok":
            out.append(SeriesPoint(n, s, {}))
        elif metric and length_unit(s) != "m":
            out.append(SeriesPoint(n, s, {}, f"lengths are {length_unit(s) or 'of no unit'} (no pose priors: an "
                                             "arbitrary scale), not comparable with the metric nights: left out"))
        else:
            out.append(SeriesPoint(n, s, dict(s.metrics)))
    return out


def relative_rate_per_day(points: list[SeriesPoint], metric: str, window_nights: int) -> float | None:
    """Least-squares slope of ln(value) against days over the last `window_nights` good metric
    nights (None with fewer than two of them, or under a day apart: unitless nights each have
    their own scale)."""
    good = [(p.scan, p.values.get(metric)) for p in points if p.values.get(metric) and length_unit(p.scan) == "m"]
    good = [(s, v) for s, v in good if v is not None and v > 0][-window_nights:]
    if len(good) < 2:
        return None
    times = [parse_utc(s.created_utc) for s, _ in good]
    if any(t is None for t in times):
        return None
    days = np.array([(t - times[0]).total_seconds() / 86400.0 for t in times])
    if days[-1] - days[0] < 0.5:
        return None
    logs = np.log(np.array([v for _, v in good]))
    slope = np.polyfit(days, logs, 1)[0]
    return float(slope)


def _rate_alerts(plant_id: str, night: dt.date, rates: dict[str, float | None], band: BedBand) -> list[Alert]:
    out = []
    for metric, rb in band.metrics.items():
        r = rates.get(metric)
        if r is None:
            continue
        if rb.min_rate_per_day is not None and r < rb.min_rate_per_day:
            out.append(Alert(plant_id, night, metric, f"{metric} grows {100 * r:.1f} %/day over the last "
                             f"{band.window_nights} nights, below the band's {100 * rb.min_rate_per_day:.1f} %/day"))
        if rb.max_rate_per_day is not None and r > rb.max_rate_per_day:
            out.append(Alert(plant_id, night, metric, f"{metric} grows {100 * r:.1f} %/day over the last "
                             f"{band.window_nights} nights, above the band's {100 * rb.max_rate_per_day:.1f} %/day"))
    return out


def _bed_alerts(plant_id: str, last: SeriesPoint, scans: list[Scan], band: BedBand) -> list[Alert]:
    if band.bed_tolerance is None:
        return []
    out = []
    if length_unit(last.scan) != "m":
        return []  # unitless scans each have their own scale: no comparison with the bed
    peers = [s for s in scans if s.night == last.night and s.bed == last.scan.bed and s.status == "ok" and s.plant_id
             and length_unit(s) == "m"]
    latest: dict[str, Scan] = {s.plant_id: s for s in peers}  # scans are oldest first
    if len(latest) < 3:
        return []
    for metric in band.metrics:
        values = [s.metrics.get(metric) for s in latest.values() if s.metrics.get(metric) is not None]
        mine = last.values.get(metric)
        if mine is None or len(values) < 3:
            continue
        median = float(np.median(values))
        if mine < (1.0 - band.bed_tolerance) * median:
            out.append(Alert(plant_id, last.night, metric, f"{metric} {mine:.4g} is more than "
                             f"{100 * band.bed_tolerance:.0f} % below the bed's median {median:.4g} that night"))
    return out


def plant_series(scans: list[Scan], plant_id: str, bands: GrowthBands) -> PlantSeries:
    """The plant's series, rates over its bed's window and the alerts of its last night."""
    points = series_points(scans, plant_id)
    bed = next((p.scan.bed for p in reversed(points) if p.scan.bed), None)
    band = bands.for_bed(bed)
    units: dict[str, str] = {}
    for p in points:
        if p.values:
            units.update(p.scan.units)
    rates = {m: relative_rate_per_day(points, m, band.window_nights) for m in METRIC_NAMES}
    alerts: list[Alert] = []
    if points:
        last = points[-1]
        if last.scan.status != "ok":
            alerts.append(Alert(plant_id, last.night, "scan", f"the last scan failed: {last.scan.reason}"))
        elif last.note:
            alerts.append(Alert(plant_id, last.night, "scan", f"the last scan's {last.note}"))
        alerts += _rate_alerts(plant_id, last.night, rates, band)
        if last.scan.status == "ok":
            alerts += _bed_alerts(plant_id, last, scans, band)
    undated = tuple(s for s in scans if s.plant_id == plant_id and s.night is None)
    return PlantSeries(plant_id, bed, tuple(points), units, rates, tuple(alerts), undated)


def plant_ids(scans: list[Scan]) -> list[str]:
    return sorted({s.plant_id for s in scans if s.plant_id})


def series_csv(series: PlantSeries) -> str:
    """CSV: one row per night with every metric (unit in the header), status and reason."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["night", "created_utc", "status", "reason"]
               + [f"{m}_{series.units.get(m, '')}".rstrip("_") for m in METRIC_NAMES]
               + [f"tray_offset_{series.units.get('height', '')}".rstrip("_"), "tray_tilt_deg", "num_points", "stack"])
    for p in series.points:
        plant = (p.scan.analysis.get("plant") or {})
        plane = plant.get("tray_plane") or {}
        num = (plant.get("metrics") or {}).get("num_points")
        w.writerow([p.night.isoformat(), p.scan.created_utc or "", p.scan.status, p.scan.reason or p.note or ""]
                   + ["" if p.values.get(m) is None else f"{p.values[m]:.6g}" for m in METRIC_NAMES]
                   + ["" if plane.get("offset") is None else f"{plane['offset']:.6g}",
                      "" if plane.get("tilt_deg") is None else f"{plane['tilt_deg']:.3f}",
                      "" if num is None else num, p.scan.stack_dir or p.scan.recon_dir or ""])
    return buf.getvalue()


def write_series(series: PlantSeries, out_dir: Path) -> dict[str, Path]:
    """PLANT_growth.csv and PLANT_growth.png in `out_dir` (PLANT: the plant id's `file_stem`)."""
    from rig.analysis.views import growth_png

    out_dir = Path(out_dir)
    csv_path = out_dir / f"{file_stem(series.plant_id)}_growth.csv"
    atomic_write_text(csv_path, series_csv(series))
    rows = [(p.night, p.values) for p in series.points]
    png = growth_png(out_dir / f"{file_stem(series.plant_id)}_growth.png", {series.plant_id: rows},
                     ("height", "hull_volume", "projected_area"), series.units, f"{series.plant_id}: growth over nights")
    return {"csv": csv_path, "png": png}


def format_rate(rate: float | None) -> str:
    return "n/a" if rate is None or not math.isfinite(rate) else f"{100 * rate:+.1f} %/day"
