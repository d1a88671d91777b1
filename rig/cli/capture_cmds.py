"""`rig config check`, `rig plan show`, `rig capture` and `rig calibrate` (`camera`, the default,
and `robot`)."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import click

from rig.cli.exit_codes import exit_error, exit_partial, on_interrupt, warn
from rig.cli.progress import StageProgress, quiet, shot_progress
from rig.cli.params import FiniteFloat, parked_option
from rig.cli.root import load_config, main


# ----------------------------------------------------------------------------- config


@main.group("config", short_help="Rig configuration files.")
def config_group() -> None:
    """Rig configuration files."""


@config_group.command("check", short_help="Validate a rig file.")
@click.argument("file", type=click.Path(dir_okay=False))
def config_check(file: str) -> None:
    """Validate a rig file: types, keys, kinematics, intrinsics file, hardware ports and plant reachability.

    Exit status 2 when the file is invalid or a plant is out of reach of every shot, 3 when some
    shots are unreachable; an absent real port is a warning.
    """
    from capture.dryrun import plan_summaries
    from rig.devices.ports import absent_ports

    cfg = load_config(file)
    intr = cfg.camera_intrinsics()
    with StageProgress("check", unit="shot") as progress:  # builds the kinematic model: checks it too
        summaries = plan_summaries(cfg, "circle15deg", "all", progress if progress.enabled else None)
    click.echo(f"{file}: rig {cfg.name!r}, {len(cfg.arm.joints)} joints, camera {intr.width_px}x{intr.height_px}, "
               f"{len(cfg.plants)} plants")
    unreached, partial = [], []
    for plant, s in zip(cfg.plants, summaries):
        click.echo(f"  plant {plant.id} at {list(plant.xyz_m)} m: circle15deg {s.n_reachable}/{len(s.checks)} shots reachable")
        first_bad = next((c for c in s.checks if not c.reachable), None)
        if s.n_reachable == 0:
            unreached.append(f"plant {plant.id} at {list(plant.xyz_m)} m: no shot of circle15deg is reachable "
                             f"(shot 0: {first_bad.reason}); move the plant inside the workspace or fix plants[].xyz_m")
        elif first_bad is not None:
            partial.append(f"plant {plant.id}: {len(s.checks) - s.n_reachable} of {len(s.checks)} shots unreachable "
                           f"(first: shot {first_bad.shot.index}: {first_bad.reason}); see `rig plan show circle15deg "
                           f"--config {file} --plant {plant.id}`")
    for line in absent_ports(cfg):
        warn(line)
    if unreached:
        exit_error(f"{file}: {len(unreached)} of {len(cfg.plants)} plants cannot be captured", unreached + partial)
    if partial:
        exit_partial(f"{file}: valid, but some shots are unreachable", partial)
    click.echo(f"{file}: OK")


# ----------------------------------------------------------------------------- plans


@main.group("plan", short_help="Capture plans.")
def plan_group() -> None:
    """Capture plans."""


@plan_group.command("show", short_help="Shots, duration, reachability; PNG preview.")
@click.argument("name")
@click.option("--config", "config_file", type=click.Path(dir_okay=False), help="Rig file (default: the simulated rig).")
@click.option("--plant", help="Plant id, or 'all' (default: the bed's first plant).")
@click.option("--png", "png_path", type=click.Path(dir_okay=False), help="Where to write the viewpoint plot (default NAME-viewpoints.png).")
@click.option("--brief", is_flag=True, help="Only the summary and the unreachable shots, not the per-shot table.")
def plan_show(name: str, config_file: str | None, plant: str | None, png_path: str | None, brief: bool) -> None:
    """Shot count, path length, duration and reachability of every shot; PNG of the viewpoints.

    Exit status 3 when some shots are unreachable (a capture would refuse the plan), 2 when a
    plant has no reachable shot; the preview is written either way.
    """
    from capture.dryrun import format_shots, format_summary, plan_summaries, write_viewpoints_png

    cfg = load_config(config_file)
    with StageProgress("plan", unit="shot") as progress:
        summaries = plan_summaries(cfg, name, plant, progress if progress.enabled else None)
    for s in summaries:
        click.echo(format_summary(s))
        if not brief:
            click.echo(format_shots(s))
    if len(summaries) > 1:
        click.echo(f"bed total: {sum(len(s.checks) for s in summaries)} shots, "
                   f"{sum(s.duration_s for s in summaries) / 60:.1f} min")
    if all(getattr(cfg, d).backend.kind == "sim" for d in ("cable", "arm", "camera")):
        click.echo(f"note: durations are for the rig's real speeds; this simulated rig runs {cfg.sim.time_scale:g}x faster")
    out = write_viewpoints_png(summaries, png_path or f"{Path(name).stem}-viewpoints.png")
    click.echo(f"viewpoints: {out} (path in shot order, stacks numbered, unreachable shots as red crosses)")
    lines = []
    for s in summaries:
        first_bad = next((c for c in s.checks if not c.reachable), None)
        if first_bad is not None:
            lines.append(f"plant {s.plan.plant_id}: {len(s.checks) - s.n_reachable} of {len(s.checks)} shots unreachable "
                         f"(first: shot {first_bad.shot.index}: {first_bad.reason})")
    unreached = sum(1 for s in summaries if s.n_reachable == 0)
    if unreached:
        exit_error(f"plan {name}: {unreached} of {len(summaries)} plants have no reachable shot", lines)
    if lines:
        exit_partial(f"plan {name}: some shots are unreachable, so `rig capture` would refuse the plan "
                     "(move the plant or change the plan)", lines)


# ----------------------------------------------------------------------------- capture


def _incomplete_reason(stack_dir: Path) -> str:
    """The reason recorded in an incomplete stack's manifest (or a placeholder if unreadable)."""
    from capture.stack import read_stack

    try:
        return read_stack(stack_dir).manifest.get("incomplete_reason") or "no reason recorded"
    except Exception:  # noqa: BLE001 - the hint must not mask the interrupt
        return "the manifest could not be read"


def _remove_if_shotless(stack_dir: Path) -> bool:
    """Remove the stack this command created when it holds no shot (a plan refused before any
    motion): it has nothing to keep, and it would make the same --out refused as not empty."""
    import shutil

    from capture.errors import StackError
    from capture.stack import read_stack

    try:
        if read_stack(stack_dir).images:
            return False
    except StackError:
        return False
    shutil.rmtree(stack_dir)
    return True


def _captured(run, stack_dir: Path, label: str, show_progress: bool, created: bool = False):
    """Run one capture (`run(progress)`); a fault or an interrupt ends the command naming the
    shot and the resume command (exit status 2 or 130). A stack the command `created` that a
    refused plan left without a shot is removed."""
    from capture.engine import CaptureFault

    progress = StageProgress("capture", enabled=show_progress and not quiet(), unit="shot")
    resume = f"stack {stack_dir} is marked incomplete; resume with: rig capture --resume {stack_dir}"
    try:
        with on_interrupt(lambda: _incomplete_reason(stack_dir), resume), progress:
            return run(shot_progress(progress, label))
    except CaptureFault as exc:
        if exc.shot_index is None and "plan refused" in str(exc):
            removed = created and _remove_if_shotless(stack_dir)
            exit_error(str(exc), ["no shot was taken: fix the plan or the plant (see `rig plan show`)"]
                       + ([f"{stack_dir} was removed: it held no shot"] if removed else []))
        exit_error(str(exc), [resume])


def _done(result) -> None:
    click.echo(f"stack complete: {result.stack_path} ({result.shots_taken}/{result.shots_total} images)")


@main.command("capture", short_help="Run a plan and write pose-tagged stacks.")
@click.option("--plan", "plan_name", help="Plan preset name (circle15deg, zigzag) or plan YAML file [required unless --resume].")
@click.option("--config", "config_file", type=click.Path(dir_okay=False), help="Rig file (default: the simulated rig).")
@click.option("--plant", help="Plant id, or 'all' for one stack per plant (default: the bed's first plant).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Stack directory (default: under the data directory).")
@click.option("--resume", "resume_dir", type=click.Path(file_okay=False, exists=True), help="Continue an incomplete stack.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@parked_option
def capture_cmd(plan_name, config_file, plant, out_dir, resume_dir, no_progress, parked) -> None:
    """Drive the rig through a plan and write pose-tagged image stacks.

    A fault or Ctrl-C stops all motion, marks the stack incomplete (naming the shot) and prints
    the `rig capture --resume DIR` that continues it (exit status 2, or 130 for Ctrl-C).
    """
    from capture.run import resume_capture, run_capture

    if resume_dir:
        if plan_name or plant or out_dir:
            raise click.UsageError("--resume takes the plan, plant and directory from the stack; drop --plan/--plant/--out")
        result = _captured(lambda bar: resume_capture(Path(resume_dir), config_file, progress=bar, assume_parked=parked), Path(resume_dir),
                           "resume", not no_progress)
        _done(result)
        click.echo(f"next: rig reconstruct {result.stack_path}")
        return
    if not plan_name:
        raise click.UsageError("give --plan NAME (or --resume DIR)")
    cfg = load_config(config_file)
    plants = cfg.select_plants(plant)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    stacks = []
    for p in plants:
        if out_dir and len(plants) == 1:
            target = Path(out_dir)
        else:
            base = Path(out_dir) if out_dir else cfg.data_root() / "stacks"
            target = base / f"{stamp}-{p.id}-{Path(plan_name).stem}"
        new = not target.exists()  # an empty folder the user made (a mount point, say) is never removed
        result = _captured(lambda bar, p=p, target=target: run_capture(cfg, plan_name, p.id, target, progress=bar,
                                                                       assume_parked=parked),
                           target, p.id, not no_progress, created=new)
        _done(result)
        stacks.append(result.stack_path)
    for path in stacks:
        click.echo(f"next: rig reconstruct {path}")


# ----------------------------------------------------------------------------- calibrate


class _DefaultCommandGroup(click.Group):
    """A group whose arguments go to its `default` command when they do not start with one of
    its command names: `rig calibrate IMAGES...` stays `rig calibrate camera IMAGES...`."""

    default = "camera"

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = [self.default, *args]
        elif args and args[0] in self.commands and Path(args[0]).exists():  # as git warns of an ambiguous name
            warn(f"'{args[0]}' is read as the subcommand 'rig {ctx.info_name} {args[0]}', although a file or folder "
                 f"of that name is here: to use it as input, write ./{args[0]}")
        return super().parse_args(ctx, args)


@main.group("calibrate", cls=_DefaultCommandGroup, short_help="Camera intrinsics or robot kinematics.")
def calibrate_group() -> None:
    """Calibrate the camera (`camera`, the default: `rig calibrate IMAGES...`) or the robot's
    kinematics from reconstructions (`robot`)."""


@calibrate_group.command("camera", short_help="Camera intrinsics from board photos.")
@click.argument("images", nargs=-1, required=True, type=click.Path())  # a dangling link is named below
@click.option("--board", required=True, help="COLSxROWS: inner corners (chessboard), circles (circles, acircles: "
              "circles per row) or squares (charuco), e.g. 9x6.")
@click.option("--square-mm", required=True, type=FiniteFloat(min=0, min_open=True), metavar="FLOAT", help="Side of one board square (or circle spacing) in mm.")
@click.option("--pattern", type=click.Choice(["chessboard", "acircles", "circles", "charuco"]), default="chessboard",
              show_default=True, help="The printed target.")
@click.option("--marker-mm", type=FiniteFloat(min=0, min_open=True), metavar="FLOAT", help="ChArUco marker side in mm (default: 0.75 of --square-mm).")
@click.option("--dictionary", default="DICT_4X4_50", show_default=True, help="ChArUco marker dictionary (cv2.aruco name).")
@click.option("--k3", "fit_k3", is_flag=True, help="Also fit the third radial term (wide-angle lenses); fixed at 0 otherwise.")
@click.option("--out", "out_file", default="intrinsics.yaml", show_default=True, type=click.Path(dir_okay=False),
              help="Intrinsics file to write (point the rig file's camera.intrinsics_file at it).")
def calibrate_cmd(images, board, square_mm, pattern, marker_mm, dictionary, fit_k3, out_file) -> None:
    """Estimate camera intrinsics and distortion from photos of a printed target (files or folders).

    Prints each parameter with its standard deviation, every view's reprojection error, and a
    warning when the views do not constrain the model; exit status 3 when views were rejected.
    """
    from rig.core.file_kind import not_a_regular_file
    from rig.core.images import image_files
    from rig.devices.camera.calibrate import calibrate, write_calibration as write_intrinsics_file
    from rig.devices.camera.targets import TargetSpec

    try:
        cols, rows = (int(v) for v in board.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected COLSxROWS such as 9x6, got {board!r}", param_hint="--board") from None
    if marker_mm is not None and pattern != "charuco":
        raise click.BadParameter(f"a {pattern} has no markers: --marker-mm is for --pattern charuco",
                                 param_hint="--marker-mm")
    try:
        target = TargetSpec(pattern, cols, rows, square_mm, marker_mm or (0.75 * square_mm if pattern == "charuco" else None),
                            dictionary)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--board/--pattern") from None
    paths: list[Path] = []
    for item in images:
        p = Path(item)
        problem = None if p.is_dir() else not_a_regular_file(p)  # a named pipe would block the read for ever
        if problem is not None:
            raise click.BadParameter(f"{item} {problem} (give image files or folders of them)", param_hint="IMAGES")
        paths += image_files(p) if p.is_dir() else [p]
    unique = {p.resolve(): p for p in paths}  # the same photo twice is not two views
    if len(unique) < len(paths):
        warn(f"calibration: {len(paths) - len(unique)} of {len(paths)} images given more than once: each is used once")
    paths = list(unique.values())
    if not paths:
        raise click.UsageError(f"no image files in {', '.join(images)}")
    if Path(out_file).resolve() in unique:
        raise click.BadParameter(f"{out_file} is one of the input images: writing the intrinsics there would "
                                 "replace it", param_hint="--out")
    result = calibrate([str(p) for p in paths], cols, rows, square_mm, target=target, fix_k3=not fit_k3)
    write_intrinsics_file(result, out_file)
    K, d, sd = result.intrinsics.K, result.intrinsics.dist, result.std_dev
    click.echo(f"{pattern} {cols}x{rows}: RMS {result.rms_reprojection_px:.3f} px from {len(result.used_images)} of "
               f"{len(paths)} images")
    values = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "k1": d[0], "k2": d[1], "p1": d[2], "p2": d[3],
              "k3": d[4]}
    for name, value in values.items():
        spread = f" +- {sd[name]:.4g}" if name in sd else " (fixed; --k3 to fit it)" if name == "k3" else ""
        click.echo(f"  {name} {value:.6g}{spread}" + (" px" if name in ("fx", "fy", "cx", "cy") else ""))
    click.echo("per-view RMS (px): " + ", ".join(f"{Path(n).name} {e:.2f}" for n, e in zip(result.used_images,
                                                                                           result.per_view_rms_px)))
    for w in result.warnings:
        warn(f"calibration: {w}")
    click.echo(f"wrote {out_file}")
    if result.rejected_images:
        exit_partial(f"{len(result.rejected_images)} of {len(paths)} images not used",
                     [f"{name}: {reason}" for name, reason in result.rejected_images])


@calibrate_group.command("robot", short_help="Robot kinematics from reconstructions.")
@click.argument("recon_dirs", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--config", "config_file", type=click.Path(dir_okay=False, exists=True),
              help="Rig file whose kinematics to correct (default: the built-in simulated rig).")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), help="Corrected rig file to write.")
def calibrate_robot_cmd(recon_dirs, config_file, out_file) -> None:
    """Fit the robot's anchors, centre of mass, drum scale and camera mount to reconstructions'
    refined camera poses against their stacks' encoder readings; print the residuals."""
    import numpy as np

    from rig.devices.calibration.robot import calibrate_robot, implausible, load_observations, write_rig_file

    cfg = load_config(config_file)
    obs = load_observations([Path(d) for d in recon_dirs])
    result = calibrate_robot(cfg, obs)
    for label, pos, rot in (("before", result.before_position_m, result.before_rotation_deg),
                            ("after", result.after_position_m, result.after_rotation_deg)):
        click.echo(f"{label}: {len(pos)} images, position median {1000 * float(np.median(pos)):.2f} mm "
                   f"max {1000 * float(pos.max()):.2f} mm, rotation median {float(np.median(rot)):.3f} deg "
                   f"max {float(rot.max()):.3f} deg")
    prm = result.params
    for i, (new, old) in enumerate(zip(prm.anchors_m, cfg.cable.anchors_m)):
        click.echo(f"anchor {i}: {np.round(new, 4).tolist()} m (moved {1000 * float(np.linalg.norm(new - old)):.1f} mm)")
    click.echo(f"centre-of-mass offset {np.round(1000 * prm.com_offset_m, 1).tolist()} mm, drum scale {prm.drum_scale:.5f}, "
               f"mount {np.round(1000 * prm.mount_xyz_m, 1).tolist()} mm / {np.round(np.degrees(prm.mount_rotvec), 3).tolist()} deg")
    weak = [name for name, s in result.sensitivity.items() if s < 1e-3 * max(result.sensitivity.values())]
    if weak:
        click.echo(f"weakly identified: {', '.join(weak)}")
    problems = implausible(result, cfg)
    if problems:
        exit_error("the fit does not describe this rig" + (f": {out_file} was not written" if out_file else ""),
                   problems + ["check that the reconstructions are of these stacks, at metric scale (with priors)"])
    if out_file:
        write_rig_file(result.corrected, out_file)
        click.echo(f"wrote {out_file}")
