"""`rig mission ...`: the command group for drone survey missions (planning and file formats here;
the commands that talk to a vehicle register on the same group from `mission_link_cmds`)."""

from __future__ import annotations

import click

from rig.cli.exit_codes import exit_partial
from rig.cli.params import FiniteFloat
from rig.cli.root import main


@main.group("mission", short_help="Drone survey missions.")
def mission_group() -> None:
    """Drone survey missions: plan, export, import, upload, verify, fly."""


@mission_group.command("plan", short_help="Plan a mission: items, length, photos.")
@click.argument("mission_file", type=click.Path(dir_okay=False))
@click.option("--png", "png_path", type=click.Path(dir_okay=False), help="Write a map of path, polygon and trigger points.")
def plan_cmd(mission_file: str, png_path: str | None) -> None:
    """Plan MISSION_FILE and print item count, path length, duration and expected photos."""
    from missions.mission_file import load_mission
    from missions.planner import plan_mission

    plan = plan_mission(load_mission(mission_file))
    click.echo(f"mission:      {mission_file}")
    n_wp = len(plan.mission.waypoints)
    waypoints = f"{n_wp} waypoint{'s' if n_wp != 1 else ''}, " if n_wp else ""
    n_survey = plan.survey_slice.stop - plan.survey_slice.start
    click.echo(f"items:        {len(plan.items)} (home, take-off, speed, {waypoints}{n_survey} survey items, {plan.mission.return_mode})")
    if plan.transects:
        s = plan.mission.survey
        click.echo(f"transects:    {len(plan.transects)} at {s.spacing_m:g} m spacing, grid angle {s.angle_deg:g} deg")
    click.echo(f"path length:  {plan.path_length_m:.1f} m")
    click.echo(f"duration:     {plan.duration_s:.0f} s ({plan.duration_s / 60:.1f} min at {plan.mission.speed_m_s:g} m/s)")
    click.echo(f"photos:       {plan.photo_count} expected (QGroundControl's count), {len(plan.trigger_points_en_m)} trigger points")
    if plan.fence_items:
        click.echo(f"geofence:     {len(plan.fence_items)} vertices, path inside")
    if png_path:
        from missions.plot import write_png

        write_png(plan, png_path)
        click.echo(f"map:          {png_path}")


@mission_group.command("export", short_help="Write a mission as .plan or WPL.")
@click.argument("mission_file", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["plan", "wpl"]), required=True, help="QGroundControl .plan or QGC WPL 110.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="File to write.")
def export_cmd(mission_file: str, fmt: str, output: str) -> None:
    """Write the planned MISSION_FILE as a QGroundControl .plan or a WPL file."""
    from missions.mission_file import load_mission
    from missions.planner import plan_mission
    from rig.core.atomic import atomic_write_text

    plan = plan_mission(load_mission(mission_file))
    if fmt == "plan":
        from missions.qgc_plan import plan_json

        atomic_write_text(output, plan_json(plan))
    else:
        from missions.wpl import wpl_text

        atomic_write_text(output, wpl_text(plan.items))
    click.echo(f"wrote {output}: {len(plan.items)} items ({fmt})")


@mission_group.command("import", short_help="Read .plan, WPL or KML into a mission.")
@click.argument("input_file", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Mission file (YAML) to write.")
@click.option("--template", type=click.Path(dir_okay=False), help="For a KML polygon: the mission file giving the other keys.")
@click.option("--speed-m-s", type=FiniteFloat(min=0, min_open=True), help="Flight speed when the file gives none (WPL without DO_CHANGE_SPEED).")
@click.option("--skip-unsupported", is_flag=True, help="Import what fits and list (in the file header) what does not.")
def import_cmd(input_file: str, output: str, template: str | None, speed_m_s: float | None, skip_unsupported: bool) -> None:
    """Read a QGroundControl .plan, a WPL file or a KML polygon into a mission file.

    Exit status 3 when --skip-unsupported left items out (each is listed), 2 when an item does
    not fit a mission file and --skip-unsupported was not given.
    """
    from missions.convert import import_mission
    from rig.core.atomic import atomic_write_text

    result = import_mission(input_file, template=template, speed_m_s=speed_m_s, skip_unsupported=skip_unsupported)
    atomic_write_text(output, result.yaml_text)
    click.echo(f"wrote {output}")
    for note in result.notes:
        click.echo(f"note: {note}")
    if result.skipped:
        exit_partial(f"{output}: {len(result.skipped)} items of {input_file} left out (listed in its header too)",
                     [f"skipped: {s}" for s in result.skipped])
