"""HTML of the report pages (pure: data in, text out). Self-contained: inline CSS, pictures by
relative path beside the page, and one inline script that marks every <img> with
data-loaded="1" or "0" once the page has loaded (what the headless-browser test reads back).
"""

from __future__ import annotations

import datetime as dt
from html import escape

from rig.analysis.growth import PlantSeries, format_rate
from rig.analysis.scans import Scan
from rig.analysis.settings import METRIC_NAMES

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1200px; }
table { border-collapse: collapse; margin: 0.5em 0 1.2em; }
td, th { border: 1px solid #bbb; padding: 3px 7px; text-align: right; font-size: 0.9em; }
th { background: #eee; } td.l, th.l { text-align: left; }
.failed { background: #fde2e2; } .alert { color: #a00; font-weight: bold; }
.scan { border: 1px solid #ccc; padding: 0.6em 1em; margin: 1em 0; border-radius: 4px; }
img { max-width: 100%; border: 1px solid #ddd; margin: 4px 0; }
nav a { margin-right: 0.8em; }
"""
_MARK_IMAGES = """
window.addEventListener('load', function () {
  var imgs = document.getElementsByTagName('img'), ok = 0;
  for (var i = 0; i < imgs.length; i++) {
    var good = imgs[i].complete && imgs[i].naturalWidth > 0;
    imgs[i].setAttribute('data-loaded', good ? '1' : '0'); if (good) ok++;
  }
  document.body.setAttribute('data-images', ok + '/' + imgs.length);
});
"""


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{escape(title)}</title>"
            f"<style>{_STYLE}</style><script>{_MARK_IMAGES}</script></head>\n<body>\n<h1>{escape(title)}</h1>\n"
            f"{body}\n</body></html>\n")


def _fmt(value, unit: str = "") -> str:
    if value is None:
        return "&ndash;"
    if isinstance(value, float):
        text = f"{value:.4g}"
    else:
        text = str(value)
    return escape(f"{text} {unit}".strip())


def _img(src: str | None, alt: str) -> str:
    return f'<img src="{escape(src)}" alt="{escape(alt)}">' if src else ""


def _nav(links: dict[dt.date, str]) -> str:
    items = "".join(f'<a href="{escape(p)}">{n.isoformat()}</a>' for n, p in sorted(links.items()))
    return f'<nav><a href="index.html">overview</a> {items}</nav>'


def _metrics_table(scan: Scan) -> str:
    plant = scan.analysis.get("plant") or {}
    metrics = plant.get("metrics") or {}
    if not metrics:  # no plant analysed, or no plant found (the reason is stated above the table)
        return f"<p>No plant metrics: {escape(plant['reason'])}</p>" if plant.get("reason") else ""
    rows = []
    for name in METRIC_NAMES:
        m = metrics.get(name) or {}
        rows.append(f'<tr><td class="l">{escape(name.replace("_", " "))}</td><td>{_fmt(m.get("value"), m.get("unit", ""))}</td>'
                    f'<td>{_fmt(m.get("num_points"))}</td><td class="l">{escape(m.get("note") or "")}</td></tr>')
    colour = metrics.get("colour") or {}
    if colour:
        rgb = colour.get("mean_rgb") or []
        rgb_txt = ", ".join("–" if v is None else f"{v:.0f}" for v in rgb)
        rows.append(f'<tr><td class="l">colour</td><td class="l">mean RGB ({rgb_txt}), hue {_fmt(colour.get("mean_hue_deg"), "deg")}, '
                    f'ExG {_fmt(colour.get("mean_exg"))}</td><td>{_fmt(metrics.get("num_points"))}</td><td></td></tr>')
    return ('<table><tr><th class="l">metric</th><th>value</th><th>points</th><th class="l">how</th></tr>'
            + "".join(rows) + "</table>")


def _grass_block(scan: Scan) -> str:
    g = scan.analysis.get("grass")
    if not g:
        return ""
    if g.get("percent_cut") is None:
        return f"<p>Grass: no percentage: {escape(str(g.get('reason')))}</p>"
    def pct(key: str) -> str:
        return "&ndash;" if g.get(key) is None else f"{g[key]:.1f} %"

    return (f"<p>Properly cut grass ({escape(str(g.get('method')))}, profile {escape(str(g.get('profile')))}): "
            f"<b>{pct('percent_cut')}</b> of the {escape(str(g.get('percent_basis', 'grass points')))}; "
            f"{pct('percent_cut_of_points')} of {g.get('num_vegetation')} grass points, "
            f"{pct('percent_cut_of_all')} of all {g.get('num_points')} points (the paper's figure).</p>")


def scan_block(scan: Scan, pictures: dict[str, str], series: PlantSeries | None, curve: str | None) -> str:
    """One scan: status, metrics, alerts, pictures."""
    title = scan.plant_id or (scan.recon_dir.name if scan.recon_dir else scan.key)
    cls = "scan failed" if scan.status != "ok" else "scan"
    parts = [f'<div class="{cls}"><h2>{escape(title)}</h2>',
             f"<p>scan {escape(scan.created_utc or 'undated')} &middot; stack {escape(str(scan.stack_dir or '–'))} "
             f"&middot; reconstruction {escape(str(scan.recon_dir or '–'))}</p>"]
    if scan.status != "ok":
        parts.append(f'<p class="alert">Failed scan: {escape(scan.reason or "unknown reason")}</p>')
    scale_note = scan.analysis.get("scale_note")
    if scale_note:
        parts.append(f"<p><i>{escape(scale_note)}</i></p>")
    for problem in scan.analysis.get("problems") or []:
        parts.append(f"<p><i>{escape(problem)}</i></p>")
    parts.append(_metrics_table(scan))
    parts.append(_grass_block(scan))
    if series is not None:
        rates = ", ".join(f"{m.replace('_', ' ')} {format_rate(series.rates_per_day.get(m))}"
                          for m in ("height", "hull_volume"))
        parts.append(f"<p>Growth rate (last nights): {escape(rates)}</p>")
        for a in series.alerts:
            parts.append(f'<p class="alert">Alert: {escape(a.message)}</p>')
    parts.append("<div>" + "".join(_img(pictures.get(k), f"{title} {k}") for k in ("thumbnail", "plant_views", "grass_map"))
                 + _img(curve, f"{title} growth") + "</div></div>")
    return "\n".join(p for p in parts if p)


def night_page(night: dt.date | None, scans: list[Scan], pictures: dict[str, dict[str, str]],
               series: dict[str, PlantSeries], curves: dict[str, str], links: dict[dt.date, str], data_dir: str) -> str:
    """The page of one night (None: the undated reconstructions)."""
    title = f"Night of {night.isoformat()}" if night else "Undated reconstructions"
    failed = [s for s in scans if s.status != "ok"]
    body = [_nav(links), f"<p>{len(scans)} scans from {escape(data_dir)}, {len(failed)} failed.</p>"]
    for s in scans:
        body.append(scan_block(s, pictures.get(s.key, {}), series.get(s.plant_id or ""), curves.get(s.plant_id or "")))
    if not scans:
        body.append("<p>No scans this night.</p>")
    return _page(title, "\n".join(body))


def overview_page(scans: list[Scan], series: dict[str, PlantSeries], overview_png: str | None,
                  pages: dict[dt.date | None, str], links: dict[dt.date, str], data_dir: str) -> str:
    """Growth overview across nights: per plant and night the height and hull volume, the rates
    and alerts, links to the night pages."""
    nights = sorted({s.night for s in scans if s.night is not None})
    body = [_nav(links), f"<p>{len(scans)} scans in {escape(data_dir)}; "
            f"{sum(1 for s in scans if s.status != 'ok')} failed.</p>"]
    if series:
        head = "".join(f'<th><a href="{escape(links[n])}">{n.isoformat()}</a></th>' if n in links
                       else f"<th>{n.isoformat()}</th>" for n in nights)
        rows = []
        for pid, ser in series.items():
            by_night = {p.night: p for p in ser.points}
            cells = []
            for n in nights:
                p = by_night.get(n)
                if p is None:
                    cells.append("<td>&ndash;</td>")
                elif p.scan.status != "ok":
                    cells.append(f'<td class="failed" title="{escape(p.scan.reason or "")}">failed</td>')
                elif p.note:  # a night of another unit than the series'
                    cells.append(f'<td title="{escape(p.note)}">left out</td>')
                else:
                    h, v = p.values.get("height"), p.values.get("hull_volume")
                    cells.append(f"<td>{_fmt(h, ser.units.get('height', ''))}<br>{_fmt(v, ser.units.get('hull_volume', ''))}</td>")
            alerts = "<br>".join(escape(a.message) for a in ser.alerts) or "none"
            rows.append(f'<tr><td class="l">{escape(pid)}</td>{"".join(cells)}<td>{escape(format_rate(ser.rates_per_day.get("height")))}'
                        f'<br>{escape(format_rate(ser.rates_per_day.get("hull_volume")))}</td>'
                        f'<td class="l{" alert" if ser.alerts else ""}">{alerts}</td></tr>')
        body.append('<h2>Plants (height, hull volume per night)</h2><table><tr><th class="l">plant</th>' + head
                    + '<th>rate (height, volume)</th><th class="l">alerts</th></tr>' + "".join(rows) + "</table>")
    body.append(_img(overview_png, "growth of every plant"))
    others = [s for s in scans if s.plant_id is None]
    if others:
        body.append("<h2>Other reconstructions</h2><ul>")
        for s in others:
            g = s.analysis.get("grass") or {}
            pct = g.get("percent_cut")
            what = f"{pct:.1f} % properly cut grass" if pct is not None else (s.reason or "no result")
            page = pages.get(s.night)
            link = f' (<a href="{escape(page)}">page</a>)' if page else ""
            body.append(f"<li>{escape(str(s.recon_dir))}: {escape(what)}{link}</li>")
        body.append("</ul>")
    return _page("Growth overview", "\n".join(body))
