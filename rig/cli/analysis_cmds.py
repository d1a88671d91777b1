"""`rig analyze plant|grass`, `rig growth` and `rig report`: the analysis of reconstructions."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import click

from rig.cli.exit_codes import exit_error, exit_partial, warn
from rig.cli.params import FiniteFloat
from rig.cli.root import load_config, main

_DATA_DIR_HELP = "Data directory with the stacks (default: $RIG_DATA_DIR, else the rig file's data_dir, else ~/rig-data)."


def _data_dir(data_dir: str | None, config_file: str | None) -> Path:
    return Path(data_dir) if data_dir else load_config(config_file).data_root()


def _metric_line(name: str, m) -> str:
    value = "n/a" if m.value is None else f"{m.value:.5g} {m.unit}"
    return f"  {name:<16} {value:<22} ({m.num_points} points){'; ' + m.note if m.note and m.value is None else ''}"


@main.group("analyze", short_help="Plant metrics or grass cut share of a model.")
def analyze_group() -> None:
    """Measure a reconstruction: a plant's size, or the share of properly cut grass."""


@analyze_group.command("plant", short_help="Plant size metrics of a reconstruction.")
@click.argument("recon_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the analysis as JSON.")
@click.option("--colour", type=click.Choice(["exg", "hsv"]), default="exg", show_default=True,
              help="Plant colour test: excess green or an HSV hue band.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Output folder (default: RECON_DIR/analysis).")
def analyze_plant_cmd(recon_dir, as_json, colour, out_dir) -> None:
    """Segment the plant of a reconstruction and print its metrics with units.

    Exit status 2 when no plant was found (the reason is printed; analysis.json is still
    written), 3 when some metrics could not be computed or the input had problems.
    """
    from rig.analysis.analyze import analyze_reconstruction
    from rig.analysis.segment import SegmentConfig

    result = analyze_reconstruction(recon_dir, ("plant",), out_dir=out_dir, segment=SegmentConfig(colour=colour))
    plant = result.plant
    if as_json:
        click.echo(json.dumps(json.loads(Path(result.files["analysis"]).read_text()), indent=1))
    else:
        _print_plant(result)
    if plant.reason:
        exit_error(f"no plant metrics for {result.recon_dir}: {plant.reason}",
                   [*result.problems, f"details: {result.files['analysis']}"])
    missing = [f"{name.replace('_', ' ')}: {m.note or 'not computed'}" for name in plant.metrics.NAMES
               for m in [getattr(plant.metrics, name)] if m.value is None]
    if missing or result.problems:
        exit_partial(f"{len(missing)} plant metrics not computed" + (f", {len(result.problems)} input problems"
                                                                       if result.problems else ""),
                     missing + list(result.problems))


def _print_plant(result) -> None:
    plant = result.plant
    click.echo(f"plant {result.plant_id or '(unknown)'} in {result.recon_dir} ({result.scale} scale)")
    if result.scale != "metric":
        click.echo("  no pose priors: the reconstruction's scale is arbitrary, lengths are unitless")
    for problem in result.problems:
        click.echo(f"  note: {problem}")
    if plant.reason:
        click.echo(f"  no metrics: {plant.reason}")
    else:
        m = plant.metrics
        for name in m.NAMES:
            click.echo(_metric_line(name.replace("_", " "), getattr(m, name)))
        c = m.colour
        click.echo(f"  colour           mean RGB ({', '.join(f'{v:.0f}' for v in c['mean_rgb'])}), "
                   f"hue {c['mean_hue_deg']:.1f} deg, ExG {c['mean_exg']:.3f} ({m.num_points} points)")
    for kind, path in sorted(result.files.items()):
        click.echo(f"  {kind}: {path}")


@analyze_group.command("grass", short_help="Share of properly cut grass, and its map.")
@click.argument("recon_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--method", type=click.Choice(["rgb", "hsv"]), default="rgb", show_default=True,
              help="The paper's RGB filter or its HSV variant.")
@click.option("--profile", "profile_name", help="Grass colour profile (default: 'default').")
@click.option("--profiles", "profiles_file", type=click.Path(exists=True, dir_okay=False),
              help="Profiles YAML (default: the shipped rig/analysis/profiles/grass.yaml).")
@click.option("--json", "as_json", is_flag=True, help="Print the analysis as JSON.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Output folder (default: RECON_DIR/analysis).")
def analyze_grass_cmd(recon_dir, method, profile_name, profiles_file, as_json, out_dir) -> None:
    """Percentage of properly cut grass, a highlighted PLY and a top-down map.

    Exit status 2 when no percentage could be computed (the reason is printed).
    """
    from rig.analysis.analyze import analyze_reconstruction

    result = analyze_reconstruction(recon_dir, ("grass",), grass_method=method, grass_profile_name=profile_name,
                                    profiles_file=profiles_file, out_dir=out_dir)
    g = result.grass
    if as_json:
        click.echo(json.dumps(json.loads(Path(result.files["analysis"]).read_text()), indent=1))
    elif not g.reason:
        area = "" if g.basis != "ground area" else f" ({g.cells.grass_area:.4g} {g.length_unit}^2)"
        click.echo(f"properly cut grass ({g.method}, profile {g.profile_name}): {g.percent_cut:.1f} % of the "
                   f"{g.basis}{area}; {g.percent_cut_of_points:.1f} % of {g.num_vegetation} grass points, "
                   f"{g.percent_cut_of_all:.1f} % of all {g.num_points} points")
    if not as_json:
        for kind, path in sorted(result.files.items()):
            click.echo(f"  {kind}: {path}")
    if g.reason:
        exit_error(f"no percentage for {recon_dir}: {g.reason}", [*result.problems, f"details: {result.files['analysis']}"])
    if result.problems:
        exit_partial(f"{len(result.problems)} input problems", list(result.problems))


def _rgb_triplet(ctx, param, value):
    try:
        rgb = tuple(int(v) for v in value.split(","))
    except ValueError:
        rgb = ()
    if len(rgb) != 3 or not all(0 <= v <= 255 for v in rgb):
        raise click.BadParameter(f"expected R,G,B with each 0..255, got {value!r}")
    return rgb


def _job_notes(root: Path) -> dict[Path, str]:
    """What the data directory's job queue says of stacks not yet reconstructed (none without a queue)."""
    import sqlite3

    from rig.jobs.db import db_path
    from rig.jobs.errors import QueueError
    from rig.jobs.pipeline import stack_job_notes
    from rig.jobs.queue import JobQueue

    if not db_path(root).is_file():
        return {}
    try:
        with JobQueue.for_data_dir(root) as queue:
            return stack_job_notes(queue)
    except (QueueError, sqlite3.Error) as exc:
        warn(f"the job queue's reasons are left out of the report: {exc}")
        return {}


@analyze_group.command("grass-profile", short_help="Fit a grass RGB range from labelled photos.")
@click.option("--cut", "cut_photos", multiple=True, required=True, type=click.Path(exists=True, dir_okay=False),
              help="A photo of properly cut grass only (repeat for more).")
@click.option("--long", "long_photos", multiple=True, type=click.Path(exists=True, dir_okay=False),
              help="A photo of long grass only, to check the range (repeat for more).")
@click.option("--reference", default="72,111,56", show_default=True, callback=_rgb_triplet,
              help="The profile's reference colour R,G,B (the paper's RAL 6010).")
@click.option("--coverage", type=FiniteFloat(0.0, 1.0, min_open=True), default=0.99, show_default=True,
              help="Share of the cut sample the range must hold on each chromaticity axis.")
@click.option("--name", default="my_lawn", show_default=True, help="Profile name in the printed YAML.")
def grass_profile_cmd(cut_photos, long_photos, reference, coverage, name) -> None:
    """Print a profile's rgb block fitted at the photos' SIFT keypoints (where a reconstruction
    takes its point colours)."""
    from rig.analysis.grass_fit import fit_rgb_filter, keypoint_colours

    fit = fit_rgb_filter(keypoint_colours(cut_photos), reference, coverage,
                         keypoint_colours(long_photos) if long_photos else None)
    click.echo(fit.yaml(name), nl=False)
    if fit.long_inside is not None and fit.long_inside > 0.05:
        click.echo(f"warning: the range takes in {100 * fit.long_inside:.1f} % of the long sample: "
                   "this filter cannot tell the two apart well", err=True)


@main.command("growth", short_help="A plant's size over nights, with alerts.")
@click.argument("plant_id")
@click.option("--data-dir", type=click.Path(file_okay=False), help=_DATA_DIR_HELP)
@click.option("--config", "config_file", type=click.Path(dir_okay=False), help="Rig file (for its data_dir).")
@click.option("--bands", "bands_file", type=click.Path(exists=True, dir_okay=False),
              help="Growth bands YAML (default: the shipped rig/analysis/profiles/growth.yaml).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Where the CSV and PNG go (default: DATA/growth).")
def growth_cmd(plant_id, data_dir, config_file, bands_file, out_dir) -> None:
    """A plant's size over nights: prints the series, writes PLANT_growth.csv and .png, alerts."""
    from rig.analysis.growth import format_rate, plant_series, write_series
    from rig.analysis.scans import find_scans
    from rig.analysis.settings import load_growth_bands

    root = _data_dir(data_dir, config_file)
    bands = load_growth_bands(bands_file)
    series = plant_series(find_scans(root, bands.night_starts_utc_hour), plant_id, bands)
    for scan in series.undated:
        warn(f"{scan.stack_dir or scan.recon_dir}: no readable created_utc ({scan.created_utc!r}), in no night: left out")
    if not series.points:
        exit_error(f"no scans of plant {plant_id!r} in {root}", ["give --data-dir DIR (or --config FILE) where its stacks are"])
    u = series.units
    click.echo(f"{'night':<12}{'height [' + u.get('height', '') + ']':>16}{'hull volume [' + u.get('hull_volume', '') + ']':>22}"
               f"{'area [' + u.get('projected_area', '') + ']':>18}  status")
    for p in series.points:
        vals = [p.values.get(k) for k in ("height", "hull_volume", "projected_area")]
        cells = [("n/a" if v is None else f"{v:.5g}") for v in vals]
        status = f"failed: {p.scan.reason}" if p.scan.status != "ok" else f"ok, {p.note}" if p.note else "ok"
        click.echo(f"{p.night.isoformat():<12}{cells[0]:>16}{cells[1]:>22}{cells[2]:>18}  {status}")
    click.echo(f"growth rate: height {format_rate(series.rates_per_day.get('height'))}, "
               f"hull volume {format_rate(series.rates_per_day.get('hull_volume'))}")
    for a in series.alerts:
        click.echo(f"ALERT {a.plant_id} {a.night}: {a.message}")
    files = write_series(series, Path(out_dir) if out_dir else root / "growth")
    for kind, path in files.items():
        click.echo(f"  {kind}: {path}")


@main.command("report", short_help="Offline HTML report per night.")
@click.option("-o", "--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Folder for the HTML pages.")
@click.option("--night", "night", help="Only this night's page (YYYY-MM-DD); the overview covers every night.")
@click.option("--data-dir", type=click.Path(file_okay=False), help=_DATA_DIR_HELP)
@click.option("--config", "config_file", type=click.Path(dir_okay=False), help="Rig file (for its data_dir).")
@click.option("--bands", "bands_file", type=click.Path(exists=True, dir_okay=False), help="Growth bands YAML.")
@click.option("--reanalyse", is_flag=True, help="Analyse every reconstruction again instead of reading analysis.json.")
def report_cmd(out_dir, night, data_dir, config_file, bands_file, reanalyse) -> None:
    """Offline HTML report: a page per night and a growth overview across nights.

    Failed scans are on the pages with their reasons (exit status 0); no scan at all is an error.
    """
    from rig.analysis.report import build_report

    when = None
    if night:
        try:
            when = dt.date.fromisoformat(night)
        except ValueError:
            raise click.BadParameter(f"{night!r} is not a date (YYYY-MM-DD)", param_hint="--night") from None
    root = _data_dir(data_dir, config_file)
    result = build_report(root, out_dir, when, bands_file, reanalyse, _job_notes(root))
    if result.num_scans == 0:
        exit_error(f"no scans in {root}: nothing to report", ["give --data-dir DIR (or --config FILE) where the stacks are"])
    click.echo(f"report of {result.num_scans} scans ({result.num_failed} failed): {result.index}")
    for n, page in sorted(result.nights.items(), key=lambda kv: (kv[0] is None, kv[0] or dt.date.min)):
        click.echo(f"  {n or 'undated'}: {page}")
