"""`rig config check`, `rig plan show`, `rig capture` and `rig calibrate` (`camera`, the default,
and `robot`)."""

from __future__ import annotations

import sys
from datetime import datetime, timezone
from pathlib import Path

import click

from rig.cli.root import load_config, main


# ----------------------------------------------------------------------------- config


@main.group("config")
def config_group() -> None:
    """Rig configuration files."""


@config_group.command("check")
@click.argument("file", type=click.Path(dir_okay=False))
def config_check(file: str) -> None:
    """Validate a rig file: types, keys, kinematics, intrinsics file and plant reachability."""
    from capture.dryrun import plan_summaries

    cfg = load_config(file)
    intr = cfg.camera_intrinsics()
    summaries = plan_summaries(cfg, "circle15deg", "all")  # builds the kinematic model: checks it too
    click.echo(f"{file}: OK: rig {cfg.name!r}, {len(cfg.arm.joints)} joints, camera {intr.width_px}x{intr.height_px}, "
               f"{len(cfg.plants)} plants")
    for plant, s in zip(cfg.plants, summaries):
        click.echo(f"  plant {plant.id} at {list(plant.xyz_m)} m: circle15deg {s.n_reachable}/{len(s.checks)} shots reachable")


# ----------------------------------------------------------------------------- plans


@main.group("plan")
def plan_group() -> None:
    """Capture plans."""


@plan_group.command("show")
@click.argument("name")
@click.option("--config", "config_file", type=click.Path(dir_okay=False), help="Rig file (default: the simulated rig).")
@click.option("--plant", help="Plant id, or 'all' (default: the bed's first plant).")
@click.option("--png", "png_path", type=click.Path(dir_okay=False), help="Where to write the viewpoint plot (default NAME-viewpoints.png).")
@click.option("--brief", is_flag=True, help="Only the summary and the unreachable shots, not the per-shot table.")
def plan_show(name: str, config_file: str | None, plant: str | None, png_path: str | None, brief: bool) -> None:
    """Shot count, path length, duration and reachability of every shot; PNG of the viewpoints."""
    from capture.dryrun import format_shots, format_summary, plan_summaries, write_viewpoints_png

    summaries = plan_summaries(load_config(config_file), name, plant)
    for s in summaries:
        click.echo(format_summary(s))
        if not brief:
            click.echo(format_shots(s))
    if len(summaries) > 1:
        click.echo(f"bed total: {sum(len(s.checks) for s in summaries)} shots, "
                   f"{sum(s.duration_s for s in summaries) / 60:.1f} min")
    out = write_viewpoints_png(summaries, png_path or f"{Path(name).stem}-viewpoints.png")
    click.echo(f"viewpoints: {out}")


# ----------------------------------------------------------------------------- capture


class _progress_bar:
    """Context manager giving a (done, total) callback that drives a tqdm bar (or nothing)."""

    def __init__(self, disabled: bool, label: str):
        self.disabled = disabled
        self.label = label
        self.bar = None

    def __enter__(self):
        if self.disabled:
            return None
        return self._update

    def _update(self, done: int, total: int) -> None:
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=total, initial=done, desc=f"capture {self.label}", unit="shot", file=sys.stderr)
        else:
            self.bar.update(done - self.bar.n)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
        return False


@main.command("capture")
@click.option("--plan", "plan_name", help="Plan preset name (circle15deg, zigzag) or plan YAML file.")
@click.option("--config", "config_file", type=click.Path(dir_okay=False), help="Rig file (default: the simulated rig).")
@click.option("--plant", help="Plant id, or 'all' for one stack per plant (default: the bed's first plant).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Stack directory (default: under the data directory).")
@click.option("--resume", "resume_dir", type=click.Path(file_okay=False, exists=True), help="Continue an incomplete stack.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def capture_cmd(plan_name, config_file, plant, out_dir, resume_dir, no_progress) -> None:
    """Drive the rig through a plan and write pose-tagged image stacks."""
    from capture.run import resume_capture, run_capture

    if resume_dir:
        if plan_name or plant or out_dir:
            raise click.UsageError("--resume takes the plan, plant and directory from the stack; drop --plan/--plant/--out")
        with _progress_bar(no_progress, "resume") as bar:
            result = resume_capture(Path(resume_dir), config_file, progress=bar)
        click.echo(f"stack complete: {result.stack_path} ({result.shots_taken}/{result.shots_total} images)")
        return
    if not plan_name:
        raise click.UsageError("give --plan NAME (or --resume DIR)")
    cfg = load_config(config_file)
    plants = cfg.select_plants(plant)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    for p in plants:
        if out_dir and len(plants) == 1:
            target = Path(out_dir)
        else:
            base = Path(out_dir) if out_dir else cfg.data_root() / "stacks"
            target = base / f"{stamp}-{p.id}-{Path(plan_name).stem}"
        with _progress_bar(no_progress, p.id) as bar:
            result = run_capture(cfg, plan_name, p.id, target, progress=bar)
        click.echo(f"stack complete: {result.stack_path} ({result.shots_taken}/{result.shots_total} images)")


# ----------------------------------------------------------------------------- calibrate


class _DefaultCommandGroup(click.Group):
    """A group whose arguments go to its `default` command when they do not start with one of
    its command names: `rig calibrate IMAGES...` stays `rig calibrate camera IMAGES...`."""

    default = "camera"

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = [self.default, *args]
        return super().parse_args(ctx, args)


@main.group("calibrate", cls=_DefaultCommandGroup)
def calibrate_group() -> None:
    """Calibrate the camera (`camera`, the default: `rig calibrate IMAGES...`) or the robot's
    kinematics from reconstructions (`robot`)."""


@calibrate_group.command("camera")
@click.argument("images", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--board", required=True, help="Inner corners COLSxROWS, e.g. 9x6.")
@click.option("--square-mm", required=True, type=float, help="Side of one board square in mm.")
@click.option("--out", "out_file", default="intrinsics.yaml", show_default=True, type=click.Path(dir_okay=False),
              help="Intrinsics file to write (point the rig file's camera.intrinsics_file at it).")
def calibrate_cmd(images, board, square_mm, out_file) -> None:
    """Estimate camera intrinsics and distortion from checkerboard photos (files or folders)."""
    from rig.core.images import image_files
    from rig.devices.camera.calibrate import calibrate, write_calibration as write_intrinsics_file

    try:
        cols, rows = (int(v) for v in board.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected COLSxROWS such as 9x6, got {board!r}", param_hint="--board") from None
    paths: list[Path] = []
    for item in images:
        p = Path(item)
        if p.is_dir():
            paths += image_files(p)
        else:
            paths.append(p)
    result = calibrate([str(p) for p in paths], cols, rows, square_mm)
    write_intrinsics_file(result, out_file)
    K = result.intrinsics.K
    click.echo(f"fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px, "
               f"dist {[round(float(d), 5) for d in result.intrinsics.dist]}, RMS {result.rms_reprojection_px:.3f} px "
               f"from {len(result.used_images)} of {len(paths)} images")
    for name, reason in result.rejected_images:
        click.echo(f"  rejected {name}: {reason}")
    click.echo(f"wrote {out_file}")


@calibrate_group.command("robot")
@click.argument("recon_dirs", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--config", "config_file", type=click.Path(dir_okay=False, exists=True),
              help="Rig file whose kinematics to correct (default: the built-in simulated rig).")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), help="Corrected rig file to write.")
def calibrate_robot_cmd(recon_dirs, config_file, out_file) -> None:
    """Fit the robot's anchors, centre of mass, drum scale and camera mount to reconstructions'
    refined camera poses against their stacks' encoder readings; print the residuals."""
    import numpy as np

    from rig.devices.calibration.robot import calibrate_robot, load_observations, write_rig_file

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
    if out_file:
        write_rig_file(result.corrected, out_file)
        click.echo(f"wrote {out_file}")
