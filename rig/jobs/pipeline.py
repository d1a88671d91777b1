"""The job pipeline of a captured stack: what the worker does for each queued stack, and how a
stack gets queued.

A stack job runs its steps in order into the attempt's work directory (which becomes
`STACK/reconstruction` when the worker commits it):

1. `reconstruct_step`: structure from motion on the stack (`reconstruct_stack`, the one adapter to
   the reconstruction's entry point); a run that registers no image fails the job for good, so
   that an empty model never replaces the stack's earlier reconstruction, as does any error of
   the reconstruction but an OS error (a full disk is retried after its backoff);
2. `analysis_step`: plant metrics for a plant's stack, the grass cut share for a survey
   (`rig.analysis.analyze.analyze_reconstruction`), written to `reconstruction/analysis/`; the
   nightly report reads them.

A stack is queued only when its COMPLETE marker exists and its ids are safe names; a corrupt stack
fails its job for good (dead, with the reason) while the other jobs go on.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from capture.errors import StackError
from capture.stack import COMPLETE, read_stack
from reconstruct.errors import ReconstructError
from reconstruct.outcome import FAILED, reconstruction_outcome
from reconstruct.progress import ONE_CORE_STAGES
from rig.analysis.analyze import analyze_reconstruction
from rig.analysis.errors import AnalysisError
from rig.core.ids import check_id
from rig.jobs.body import BESIDE_MB, mark_one_core
from rig.jobs.errors import NotQueueable, PermanentJobError
from rig.jobs.queue import Job, JobQueue
from rig.jobs.worker import JobKind

logger = logging.getLogger(__name__)

RECONSTRUCTION_DIR = "reconstruction"
#: The least memory budget a job started beside others gets, MB; under its own base memory the
#: front end runs one extraction at a time whatever its budget (reconstruct.extraction_budget).
MIN_BUDGET_MB = 256.0


def reconstruct_stack(stack_dir: Path, out_dir: Path, max_image_px: int | None, workers: int | None,
                      beside_mb: float = 0.0) -> dict[str, Any]:
    """The adapter to the reconstruction: reconstruct `stack_dir` into `out_dir` and summarise
    (`max_image_px`, `workers` None: the reconstruction's own defaults, the board's two cores).
    Its memory budget is the default's less `beside_mb`, what the jobs already running on the
    board hold; `out_dir` is marked once the reconstruction's one-core stages begin, so the worker
    may start the next job beside them."""
    from reconstruct.feature_store import StoreConfig
    from reconstruct.pipeline import run_reconstruct

    chosen = {name: value for name, value in (("max_image_px", max_image_px), ("workers", workers)) if value is not None}
    if beside_mb > 0:
        chosen["memory_budget_mb"] = max(StoreConfig().memory_budget_mb - beside_mb, MIN_BUDGET_MB)
    result = run_reconstruct(stack_dir, out_dir, progress=_one_core_marker(out_dir), **chosen)
    outcome = reconstruction_outcome(result.report)
    if outcome.status == FAILED:  # an empty model must not replace the stack's earlier reconstruction
        raise PermanentJobError(f"reconstruction of {stack_dir}: no image registered of {len(result.model.image_names)}"
                                + "".join(f"; {p}" for p in outcome.problems[:5]))
    if outcome.problems:  # done, with what it left out named where `rig queue show` and the journal show it
        logger.warning("reconstruction of %s is partial: %s", stack_dir, "; ".join(outcome.problems))
    files = {kind: str(Path(path).resolve().relative_to(out_dir.resolve())) for kind, path in result.files.items()}
    return {"registered": result.num_registered, "views": len(result.model.image_names), "files": files,
            "status": outcome.status, "problems": list(outcome.problems)}


def _one_core_marker(work_dir: Path) -> Callable[..., None]:
    """A reconstruction progress callback that marks `work_dir` (`rig.jobs.body.mark_one_core`)
    when the first of the reconstruction's one-core stages starts."""
    marked = False

    def progress(stage: str, done: int, total: int | None, detail: str | None = None) -> None:
        nonlocal marked
        if not marked and stage in ONE_CORE_STAGES:
            mark_one_core(work_dir)
            marked = True

    return progress


def reconstruct_step(payload: dict[str, Any], stack_dir: Path, work_dir: Path, results: dict[str, Any]) -> None:
    try:
        workers = payload.get("workers")
        results["reconstruction"] = reconstruct_stack(stack_dir, work_dir, payload.get("max_image_px"),
                                                      None if workers is None else int(workers),
                                                      float(payload.get(BESIDE_MB) or 0.0))
    except ReconstructError as exc:
        if isinstance(exc, OSError):  # the board's disk (full, failing: the feature store's writes), not the stack
            raise  # retried after its backoff
        raise PermanentJobError(f"reconstruction of {stack_dir} failed: {exc}") from None


def analysis_step(payload: dict[str, Any], stack_dir: Path, work_dir: Path, results: dict[str, Any]) -> None:
    """Analyse the fresh reconstruction (plant metrics for a plant's stack, the grass cut share for
    a survey) into `work_dir/analysis`, so it is committed with the reconstruction; a cloud that
    cannot be analysed is stated in the analysis, never a failed job."""
    try:
        analysis = analyze_reconstruction(work_dir)
    except AnalysisError as exc:  # unreadable outputs: the same every time
        raise PermanentJobError(f"analysis of {stack_dir} failed: {exc}") from None
    results["analysis"] = {"file": "analysis/analysis.json", "problems": list(analysis.problems)}


Step = Callable[[dict[str, Any], Path, Path, dict[str, Any]], None]
STEPS: tuple[Step, ...] = (reconstruct_step, analysis_step)


def stack_job_body(payload: dict[str, Any], work_dir: Path) -> dict[str, Any]:
    """The body of a stack job (see the module docstring)."""
    stack_dir = Path(payload["stack"])
    try:
        stack = read_stack(stack_dir)
    except StackError as exc:
        raise PermanentJobError(f"corrupt stack: {exc}") from None
    if not stack.complete:  # e.g. `rig stack verify --repair` is re-shooting it: try again later
        raise StackError(f"{stack_dir}: has no {COMPLETE} marker now (being repaired?)")
    missing = [im.file for im in stack.images if not stack.image_path(im).is_file()]
    if missing:
        raise PermanentJobError(f"corrupt stack {stack_dir}: images missing: {', '.join(missing[:5])}")
    results: dict[str, Any] = {"stack": str(stack_dir)}
    for step in STEPS:
        step(payload, stack_dir, work_dir, results)
    return results


STACK_KIND = JobKind("reconstruct", "rig.jobs.pipeline:stack_job_body", makes_parent=False)  # out is in the stack
KINDS = {STACK_KIND.name: STACK_KIND}


def stack_ids(stack_dir: Path) -> tuple[str, str]:
    """(stack id, plant id) of a readable stack, both checked as safe names (NotQueueable otherwise)."""
    try:
        stack = read_stack(stack_dir)
    except StackError as exc:
        raise NotQueueable(f"cannot queue {stack_dir}: {exc}") from None
    where = f"{stack_dir}/manifest.json"
    try:
        check_id(stack_dir.name, "stack id", f"stack directory {stack_dir}")
        check_id(stack.manifest.get("stack_id", stack_dir.name), "stack id", f"{where}: stack_id")
        check_id(stack.manifest.get("plant_id"), "plant id", f"{where}: plant_id")
    except ValueError as exc:
        raise NotQueueable(str(exc)) from None
    if not stack.complete:
        raise NotQueueable(f"cannot queue {stack_dir}: no {COMPLETE} marker (status {stack.status!r}); a stack is "
                           f"queued only once complete: `rig capture --resume {stack_dir}` finishes it")
    return stack_dir.name, stack.manifest["plant_id"]


STACK_KEY_PREFIX = "stack:"


def stack_job_key(stack_dir: str | Path) -> str:
    """The queue key of a stack's job: its resolved path (one job per stack)."""
    return f"{STACK_KEY_PREFIX}{Path(stack_dir).resolve()}"


def stack_job_notes(queue: JobQueue) -> dict[Path, str]:
    """What the queue says of each stack whose job has not finished well, by resolved stack path:
    waiting, running, failed and to be retried, or dead, with the job's last error, for the
    report's failed scans (a stack without a reconstruction was otherwise only 'not reconstructed')."""
    notes = {}
    for job in queue.list(("queued", "running", "failed", "dead")):
        if job.kind != STACK_KIND.name or not job.key.startswith(STACK_KEY_PREFIX):
            continue
        error = job.last_error or "no error recorded"
        notes[Path(job.key.removeprefix(STACK_KEY_PREFIX))] = {
            "queued": f"queued for reconstruction (job {job.id}), not yet reconstructed",
            "running": f"being reconstructed (job {job.id})",
            "failed": f"the reconstruction failed (job {job.id}, attempt {job.attempts} of {job.max_attempts}, "
                      f"to be retried): {error}",
            "dead": f"the reconstruction failed for good (job {job.id}, attempt {job.attempts}): {error}; "
                    f"`rig queue retry {job.id}` queues it again",
        }[job.state]
    return notes


def enqueue_stack(queue: JobQueue, stack_dir: str | Path, requeue: bool = False,
                  max_image_px: int | None = None, workers: int | None = None) -> tuple[Job, bool]:
    """Queue the reconstruction of a complete stack; (job, created). Queuing it again returns the
    existing job (with `requeue`, puts it back to queued: e.g. after a repair). `max_image_px` and
    `workers` None leave them to the reconstruction's defaults when the job runs (workers: its
    processes for features and matching, as `rig reconstruct --workers`)."""
    stack_dir = Path(stack_dir).resolve()
    stack_id, plant_id = stack_ids(stack_dir)
    payload = {"stack": str(stack_dir), "out": str(stack_dir / RECONSTRUCTION_DIR), "stack_id": stack_id,
               "plant_id": plant_id, "max_image_px": max_image_px, "workers": workers}
    return queue.add(STACK_KIND.name, stack_job_key(stack_dir), payload, requeue=requeue)
