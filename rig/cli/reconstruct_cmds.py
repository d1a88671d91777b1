"""`rig reconstruct`, `rig stack import` and `rig frames`."""

from __future__ import annotations

from pathlib import Path

import click

from rig.cli.progress import StageProgress
from rig.cli.exit_codes import exit_error, exit_partial, on_interrupt, warn
from rig.cli.reconstruct_summary import failed_reconstruction, incomplete_stack, print_nothing_registered, \
    print_reconstruction
from rig.cli.params import FiniteFloat
from rig.cli.root import main


# ----------------------------------------------------------------------------- reconstruct


@main.command("reconstruct", short_help="Structure from motion on a stack or photos.")
@click.argument("input_path", metavar="INPUT", type=click.Path(exists=True))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Output folder (default: INPUT/reconstruction for a stack).")
@click.option("--intrinsics", "intrinsics_file", type=click.Path(dir_okay=False, exists=True),
              help="3x3 camera matrix in text (K.txt) or the YAML written by `rig calibrate`.")
@click.option("--no-priors", is_flag=True, help="Ignore the pose tags of a stack.")
@click.option("--max-image-px", metavar="N|full",
              help="Downscale images so that their longer side is at most N px (default: 2000; 0 or 'full': full size).")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
              help="Processes for features and matching (1: in this process).")
@click.option("--hand-eye/--no-hand-eye", default=None,
              help="Estimate a shared camera-mount offset against the pose tags (default: when the stack asks for it, e.g. a ROMI import).")
@click.option("--front-end", type=click.Choice(["sift", "klt"]), default="sift", show_default=True,
              help="sift: SIFT, ratio test, two-set RANSAC. klt: corners, KLT tracks, MSAC on F (image sequences: "
                   "video frames, drone strips).")
@click.option("--pairs", "pairs", type=click.Choice(["auto", "prior", "sequential", "exhaustive"]), default="auto",
              show_default=True,
              help="Which image pairs to match: prior (near each other by the pose or GPS priors), sequential (each "
                   "image with the next few), exhaustive; auto: prior when every image has a prior, else "
                   "sequential for klt and exhaustive for sift.")
@click.option("--gps-priors/--no-gps-priors", default=None,
              help="Use a photo folder's EXIF GPS as camera position priors (default: when every photo has GPS).")
@click.option("--reuse-features/--fresh", default=True, show_default=True,
              help="Reuse the keypoints, descriptors and matches kept in the output folder's features.db by an "
                   "earlier run with the same front-end settings (with --force), or start the store over.")
@click.option("--memory-budget", "memory_budget_mb", type=FiniteFloat(min=1), metavar="MB",
              help="Run only as many feature extractions at once as fit in this much memory (default: 1536, "
                   "for a 2 GB board).")
@click.option("--force", is_flag=True, help="Replace a non-empty output folder (atomically, when the run is done).")
def reconstruct_cmd(input_path, out_dir, intrinsics_file, no_priors, max_image_px, workers, hand_eye, front_end,
                    pairs, gps_priors, reuse_features, memory_budget_mb, force) -> None:
    """Structure from motion on a stack or a folder of photos: PLY, cameras, COLMAP model, report.

    The output folder keeps a feature store (features.db: keypoints, descriptors, matches and
    verified pairs); a re-run into it (--force) with unchanged front-end settings skips feature
    extraction and matching.

    Exit status 0 when every image was registered, 3 when some were skipped or left out (the
    console lists which and why), 2 when nothing could be registered.
    """
    from reconstruct.errors import InputError
    from reconstruct.image_size import parse_max_image_px
    from rig.core.output_dir import check_output_dir, replaced_dir

    try:
        max_px = parse_max_image_px(max_image_px)
    except InputError as exc:
        raise click.BadParameter(str(exc), param_hint="--max-image-px") from None
    if no_priors and gps_priors:
        raise click.UsageError("--no-priors and --gps-priors contradict each other")
    inputs = (input_path,) + ((intrinsics_file,) if intrinsics_file else ())
    out = check_output_dir(Path(out_dir) if out_dir else Path(input_path) / "reconstruction", force, inputs)
    if workers > 1:  # the options hold: the workers' server imports the engine while this process does the same
        from reconstruct.workers import start_forkserver

        start_forkserver()
    incomplete = incomplete_stack(input_path)
    if incomplete:
        warn(incomplete)
    from reconstruct.pipeline import run_reconstruct

    mode = "priors" if pairs == "prior" else pairs
    from reconstruct.feature_store import STORE_FILE

    earlier = out.is_dir() and any(out.iterdir())
    # a fresh run starts its store over: the earlier one stays with the earlier output until the swap
    carried = (STORE_FILE,) if reuse_features else ()
    try:
        with on_interrupt(f"the reconstruction of {input_path} stopped", _untouched(out), "run the same command again"), \
                StageProgress("reconstruct") as progress, replaced_dir(out, force, carried, inputs) as tmp:
            result = run_reconstruct(input_path, tmp, intrinsics_file, no_priors, max_px, workers, hand_eye, front_end,
                                     mode, gps_priors, progress=progress if progress.enabled else None,
                                     reuse_features=reuse_features, memory_budget_mb=memory_budget_mb)
            if earlier and failed_reconstruction(result):  # an empty model must not replace a good one
                raise _NothingRegistered(result)
    except _NothingRegistered as failed:
        print_nothing_registered(failed.result, out)
    print_reconstruction(result, tmp, out, incomplete)


class _NothingRegistered(Exception):
    """Raised inside the output swap to leave the earlier output in place (carries the run's result)."""

    def __init__(self, result) -> None:
        super().__init__("no image registered")
        self.result = result


def _untouched(out: Path) -> str:
    """What an interrupted run left in its output folder (`rig.core.output_dir.replaced_dir` swaps in only at the end)."""
    return f"nothing was written to {out}" + (" (its earlier contents are untouched)" if out.is_dir() and any(out.iterdir())
                                              else "")


# ----------------------------------------------------------------------------- stacks


@main.group("stack", short_help="Image stacks.")
def stack_group() -> None:
    """Image stacks."""


@stack_group.group("import", short_help="Import another tool's scan as a stack.")
def stack_import() -> None:
    """Turn another tool's scan into a rig stack."""


@stack_import.command("romi", short_help="A ROMI Plant Imager scan as a stack.")
@click.argument("scan_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="The stack to write.")
def stack_import_romi(scan_dir, out_dir) -> None:
    """A ROMI Plant Imager scan (images + metadata/images/*.json tags) as a stack with pose priors.

    Only the rgb channel of a scan with several channels per shot is imported; a virtual scan's
    exact camera blocks give the intrinsics and tight pose priors. The import prints what it used.
    """
    from capture.romi import import_romi

    result = import_romi(scan_dir, out_dir)
    click.echo(result.describe())
    click.echo(f"next: rig reconstruct {result.path}")


# ----------------------------------------------------------------------------- frames


@main.command("frames", short_help="Still frames from a video.")
@click.argument("video", type=click.Path(dir_okay=False))
@click.option("--overlap", type=FiniteFloat(0.0, 1.0, min_open=True, max_open=True), help="Keep a frame when the overlap with the last kept one falls to this (0..1).")
@click.option("--rate", "rate_hz", type=FiniteFloat(min=0, min_open=True), help="Keep this many frames per second of video instead.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Folder for the frames.")
@click.option("--format", "image_format", type=click.Choice(["png", "jpg"]), default="png", show_default=True)
@click.option("--force", is_flag=True, help="Replace a non-empty output folder (atomically, when done).")
def frames_cmd(video, overlap, rate_hz, out_dir, image_format, force) -> None:
    """Choose still frames from a video for reconstruction, by target overlap or by rate."""
    from reconstruct.video_frames import VideoFramesConfig, select_frames
    from rig.core.output_dir import check_output_dir, replaced_dir

    check_output_dir(out_dir, force, (video,))
    if (overlap is None) == (rate_hz is None):
        raise click.UsageError("give exactly one of --overlap and --rate")
    earlier = Path(out_dir).is_dir() and any(Path(out_dir).iterdir())
    with on_interrupt(f"the frames of {video} stopped", _untouched(Path(out_dir)), "run the same command again"), \
            StageProgress("frames", unit="frame") as progress, replaced_dir(out_dir, force, inputs=(video,)) as tmp:
        chosen = select_frames(video, tmp, overlap=overlap, rate_hz=rate_hz,
                               config=VideoFramesConfig(image_format=image_format),
                               progress=progress if progress.enabled else None)
        short = (f"the video ended at frame {chosen.frames_read} of the {chosen.frames_listed} its container lists "
                 "(truncated or damaged)") if chosen.short else None
        if short and earlier:  # a damaged copy does not replace the frames of a whole one
            exit_error(f"{short}: the earlier frames in {out_dir} are kept",
                       ["write these to a new --out, or give the whole video"])
    click.echo(f"{len(chosen.paths)} frames written to {out_dir}")
    if short:
        exit_partial(short, [f"frames after {chosen.frames_read} were never read"])
