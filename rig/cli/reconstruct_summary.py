"""The console end of `rig reconstruct`: what was made, where, what was skipped and why, and
the exit status that says it (`rig.cli.exit_codes`: 0 complete, 3 partial, 2 nothing registered)."""

from __future__ import annotations

from pathlib import Path

import click

from rig.cli.exit_codes import exit_error, exit_partial, warn


def incomplete_stack(input_path: str | Path) -> str | None:
    """For a stack whose capture stopped short: what is missing, where it stopped and the resume
    command (warned before the run, listed after it); None for a complete stack or a photo folder."""
    from capture.stack import MANIFEST, read_stack

    path = Path(input_path)
    if not (path / MANIFEST).is_file():
        return None
    st = read_stack(path)
    if st.complete:
        return None
    planned = len(st.manifest.get("plan", {}).get("shots", [])) or len(st.images)
    reason = st.manifest.get("incomplete_reason") or st.status
    return (f"stack {path} is incomplete ({len(st.images)} of {planned} shots; {reason}): "
            f"resume with: rig capture --resume {path}")


def print_reconstruction(result, written_dir: Path, out: Path, incomplete: str | None = None) -> None:
    """Print the outcome of `result` (a `reconstruct.pipeline.ReconstructionResult` written into
    `written_dir`, now at `out`) and end the command with its exit status; `incomplete` (from
    `incomplete_stack`) makes a complete model partial."""
    from reconstruct.outcome import COMPLETE, FAILED, reconstruction_outcome

    n_views = result.report.get("images", {}).get("num_images", len(result.model.image_names))  # with skipped files
    click.echo(f"registered {result.num_registered} of {n_views} images, "
               f"{result.model.landmarks.points_world.shape[0]} points; outputs in {out}")
    inputs, pairs = result.report.get("input", {}), result.report.get("pairs", {})
    click.echo(f"  {inputs.get('front_end', 'sift')} front end, pairs {pairs.get('selection', '?')}, "
               f"priors: {inputs.get('prior_kind', 'none')}")
    store = result.report.get("front_end")
    if store:
        click.echo(f"  feature store: {store['images_from_store']} images and {store['pairs_from_store']} pairs "
                   f"reused, {store['images_extracted']} extracted, {store['pairs_computed']} pairs computed; "
                   f"peak memory {result.report.get('peak_rss_mb', 0):.0f} MB (largest worker "
                   f"{store['peak_rss_mb']['worker']:.0f} MB, budget {store['memory_budget_mb']:.0f} MB)")
    georef = result.report.get("georeference")
    if georef and georef.get("applied"):
        click.echo(f"  aligned to the GPS positions: median camera centre residual "
                   f"{georef['centre_residual_median_m']:.2f} m over {georef['cameras']} cameras")
    for r in result.report.get("reconstruction", {}).get("bundle_rounds", []):
        click.echo(f"  bundle {r.get('round', '')}: {r['cameras']} cameras, {r['points']} points, {r['iterations']} iterations, "
                   f"RMSE {r['rmse_before_px']:.2f} -> {r['rmse_after_px']:.2f} px")
    frame = result.report.get("frame")
    if frame:
        click.echo(f"  model frame: {frame.get('description', frame.get('name'))}")
    if result.mount_offset is not None:
        click.echo(f"  camera mount offset (hand-eye, tag_T_cam): {result.mount_offset.translation_mm:.1f} mm, "
                   f"{result.mount_offset.rotation_deg:.2f} deg")
    for kind, path in sorted(result.files.items()):
        click.echo(f"  {kind}: {_moved(path, written_dir, out)}")
    outcome = reconstruction_outcome(result.report)
    for note in outcome.notes:
        click.echo(f"  note: {note}")
    for warning in result.report.get("warnings", []):
        warn(warning)
    if outcome.status == COMPLETE and incomplete is None:
        return
    details = ([incomplete] if incomplete else []) + list(outcome.problems) + [f"details: {out / 'report.json'}"]
    if outcome.status == FAILED:
        exit_error(f"no image registered of {n_views}", details)
    exit_partial(f"{n_views - result.num_registered} of {n_views} images not in the model"
                 + ("; the stack is incomplete" if incomplete else ""), details)


def failed_reconstruction(result) -> bool:
    """No image of `result` (a `reconstruct.pipeline.ReconstructionResult`) was registered."""
    from reconstruct.outcome import FAILED, reconstruction_outcome

    return reconstruction_outcome(result.report).status == FAILED


def print_nothing_registered(result, out: Path) -> None:
    """End a run that registered nothing and was not swapped in: `out` keeps its earlier output."""
    from reconstruct.outcome import reconstruction_outcome

    n_views = result.report.get("images", {}).get("num_images", len(result.model.image_names))
    exit_error(f"no image registered of {n_views}; {out} keeps its earlier output (nothing was written)",
               list(reconstruction_outcome(result.report).problems))


def _moved(path: str, written_dir: Path, out: Path) -> Path:
    """`path` (under `written_dir`) as it is now, under `out`."""
    p = Path(path)
    try:
        return out / p.relative_to(written_dir)
    except ValueError:
        return p
