"""Idempotent job outputs: each job writes one directory, `payload["out"]`, and it appears whole or
not at all.

An attempt writes into `.NAME.tmp-TOKEN` beside the output, adds the commit marker `.job.json`
(job id, key, generation, result), and renames the directory into place; a previous output (an
older generation, or a folder left by a manual run) is first renamed aside and removed after. A
worker that finds the marker of the same job and generation already in place knows an earlier
attempt committed and only records it, so a job is never committed twice. Leftover temporary
directories of dead attempts are removed when the next attempt starts.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any

from rig.core.atomic import atomic_write_text, fsync_directory
from rig.core.ids import check_id
from rig.jobs.body import ONE_CORE_MARK
from rig.jobs.errors import PermanentJobError
from rig.jobs.queue import Job

logger = logging.getLogger(__name__)

MARKER = ".job.json"


def output_dir(job: Job) -> Path:
    """The job's output directory: absolute, its name a safe id (PermanentJobError otherwise)."""
    out = job.payload.get("out")
    if not isinstance(out, str) or not os.path.isabs(out):
        raise PermanentJobError(f"job {job.id}: payload 'out' must be an absolute path, got {out!r}")
    path = Path(out)
    try:
        check_id(path.name, "output directory name", f"job {job.id} payload 'out'")
    except ValueError as exc:
        raise PermanentJobError(str(exc)) from None
    return path


def committed_marker(final: Path, job: Job) -> dict[str, Any] | None:
    """The marker in `final` when it is this job's and generation's committed output, else None."""
    try:
        marker = json.loads((final / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if isinstance(marker, dict) and marker.get("key") == job.key and marker.get("generation") == job.generation:
        return marker
    return None


def prepare_work_dir(final: Path, token: str, make_parent: bool = True) -> Path:
    """An empty temporary directory for this attempt beside `final`; dead attempts' ones are
    removed. `final`'s folder is made when missing unless `make_parent` is False, when its absence
    is a PermanentJobError (an input folder that holds the output was deleted or moved)."""
    if make_parent:
        final.parent.mkdir(parents=True, exist_ok=True)
    elif not final.parent.is_dir():
        raise PermanentJobError(f"{final.parent}: the folder its output goes into is gone (deleted or moved?); "
                                "nothing was written")
    for stale in final.parent.glob(f".{final.name}.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    for stale in final.parent.glob(f".{final.name}.old-*"):
        shutil.rmtree(stale, ignore_errors=True)
    work = final.parent / f".{final.name}.tmp-{token}"
    work.mkdir()
    return work


def discard(work: Path) -> None:
    shutil.rmtree(work, ignore_errors=True)


def commit(work: Path, final: Path, job: Job, token: str, result: dict[str, Any] | None) -> bool:
    """Mark `work` and rename it to `final`. False when the same job and generation was already
    committed there by another attempt (ours is discarded)."""
    marker = {"job_id": job.id, "key": job.key, "generation": job.generation, "token": token, "result": result}
    (work / ONE_CORE_MARK).unlink(missing_ok=True)  # the worker's scheduling note, not an output
    atomic_write_text(work / MARKER, json.dumps(marker, indent=1))
    old = None
    if final.exists():
        if committed_marker(final, job) is not None:
            discard(work)
            return False
        old = final.parent / f".{final.name}.old-{token}"
        os.rename(final, old)
    try:
        os.rename(work, final)
    except OSError as exc:
        if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST) or committed_marker(final, job) is None:
            raise
        discard(work)
        return False
    fsync_directory(final.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return True
