"""Nightly scans: capture every plant of the bed with one plan, queue each stack, record the run.

A scan and its plants are rows of the jobs database (`scans`, `scan_plants`). Before a plant's
capture starts its stack path is recorded, so a scan cut off by a reboot or a fault knows what to
continue: `resume=True` takes up the bed's last unfinished scan, skips the plants that are done,
resumes a cut-off stack from its first missing shot (nothing complete is shot again) and tries
the failed plants again. A plant that fails is recorded with its reason and the scan goes on with
the next. One scan at a time holds the rig (a lock file beside the database): two would drive
the same robot.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from capture.errors import CaptureError
from capture.plans import load_plan_params
from capture.engine import loses_position
from capture.run import resume_capture, run_capture
from capture.signals import CaptureStopped, stop_signals
from capture.stack import COMPLETE, MANIFEST
from rig.core.errors import RigError
from rig.core.ids import check_id
from rig.devices.config import RigConfig
from rig.jobs.db import db_path, quick_check, set_aside, write_transaction
from rig.jobs.errors import DamagedDatabase, JobsError, ScanError
from rig.jobs.pipeline import enqueue_stack
from rig.jobs.queue import JobQueue
from rig.jobs.stacks import stacks_root

logger = logging.getLogger(__name__)

LOCK_NAME = "scan.lock"
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class PlantResult:
    plant_id: str
    state: str  # pending | capturing | done | failed
    stack: str | None
    job_id: int | None
    reason: str | None
    started: float | None
    ended: float | None


@dataclass(frozen=True, slots=True)
class ScanRecord:
    id: int
    bed: str
    plan: str
    state: str  # running | done | interrupted
    started: float
    ended: float | None
    runs: int
    plants: tuple[PlantResult, ...]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class _RigLock:
    """The rig's scan lock (flock on a file beside the database); re-entrant within a process, as
    `scan_queue` holds it around the scan that takes it again."""

    _held: set[Path] = set()

    def __init__(self, path: Path):
        self.path = Path(path).resolve()
        self.fd: int | None = None

    def __enter__(self) -> "_RigLock":
        if self.path in _RigLock._held:
            return self
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self.fd, 64, 0).decode(errors="replace").strip() or "another process"
            os.close(self.fd)
            raise ScanError(f"{self.path}: another scan holds the rig (pid {holder})") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)
        _RigLock._held.add(self.path)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            _RigLock._held.discard(self.path)
            os.close(self.fd)
            self.fd = None


@contextlib.contextmanager
def scan_queue(data_dir: Path) -> Iterator[JobQueue]:
    """The jobs database of `data_dir` for a scan, under the rig's scan lock. A damaged one (SQLite
    cannot open it, or `quick_check` finds bad pages) would stop every night's capture until
    someone moved it: it is set aside as jobs.sqlite3.damaged-STAMP (kept, with its -wal and -shm)
    and a new one is begun, so that the capture goes on; the stacks queued before are on disk, not
    in the new queue (logged, with how to queue them again)."""
    data_dir = Path(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    with _RigLock(data_dir / LOCK_NAME):
        path = db_path(data_dir)
        queue: JobQueue | None = None
        try:
            queue = JobQueue(path)
            problem = quick_check(queue.conn, path)
        except DamagedDatabase as exc:
            problem = str(exc)
        if problem is not None:
            if queue is not None:
                queue.close()
            aside = set_aside(path, datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ"))
            logger.error("jobs database %s is damaged (%s): set aside as %s and a new one begun, so that the scan "
                         "goes on; the stacks queued before are not in the new queue: `rig stack ls` lists them, "
                         "`rig queue add` queues them again", path, problem, aside)
            queue = JobQueue(path)
        with queue:
            yield queue


def get_scan(queue: JobQueue, scan_id: int) -> ScanRecord:
    row = queue.conn.execute("SELECT * FROM scans WHERE id = ?", (scan_id,)).fetchone()
    if row is None:
        raise ScanError(f"{queue.path}: no scan {scan_id}")
    plants = tuple(PlantResult(r["plant_id"], r["state"], r["stack"], r["job_id"], r["reason"], r["started"], r["ended"])
                   for r in queue.conn.execute("SELECT * FROM scan_plants WHERE scan_id = ? ORDER BY position", (scan_id,)))
    return ScanRecord(row["id"], row["bed"], row["plan"], row["state"], row["started"], row["ended"], row["runs"], plants)


def list_scans(queue: JobQueue) -> list[ScanRecord]:
    return [get_scan(queue, r[0]) for r in queue.conn.execute("SELECT id FROM scans ORDER BY id")]


def bed_id(cfg: RigConfig, bed: str | None) -> str:
    """The bed of a rig file is its `name`; `--bed` must name it (one rig file describes one bed)."""
    name = check_id(cfg.name, "bed id", f"{cfg.source}: name")
    if bed is not None and check_id(bed, "bed id", "--bed") != name:
        raise ScanError(f"--bed {bed!r}: the rig file {cfg.source} describes bed {name!r}")
    return name


def run_scan(cfg: RigConfig, plan: str, queue: JobQueue, bed: str | None = None, resume: bool = False,
             progress: Progress | None = None, assume_parked: bool = False) -> ScanRecord:
    """Scan the bed (see the module docstring); returns the scan's record. `assume_parked`: the
    operator has put the base back in its fixture after an alarm (`capture.run.run_capture`)."""
    name = bed_id(cfg, bed)
    plan_stem = check_id(Path(plan).stem, "plan name", "--plan")
    load_plan_params(plan)  # an unknown or malformed plan stops the scan before any plant, not once per plant
    data_dir = cfg.data_root()
    data_dir.mkdir(parents=True, exist_ok=True)
    with _RigLock(data_dir / LOCK_NAME):
        scan_id = _open_scan(queue, cfg, name, plan, resume)
        logger.info("scan %d of bed %s with %s: %d plants", scan_id, name, plan, len(cfg.plants))
        try:
            with stop_signals():
                for row in get_scan(queue, scan_id).plants:
                    if row.state != "done":
                        _scan_plant(queue, cfg, plan, plan_stem, scan_id, row, progress, assume_parked)
                        assume_parked = False  # said of the base before the first homing, not after later faults
        except BaseException:
            _set_scan(queue, scan_id, "interrupted")
            raise
        _set_scan(queue, scan_id, "done")
    return get_scan(queue, scan_id)


def _open_scan(queue: JobQueue, cfg: RigConfig, bed: str, plan: str, resume: bool) -> int:
    now = time.time()
    with write_transaction(queue.conn, queue.path):
        last = queue.conn.execute("SELECT id, plan FROM scans WHERE bed = ? AND state != 'done' ORDER BY id DESC LIMIT 1",
                                  (bed,)).fetchone()
        if resume and last is not None:
            if last["plan"] != plan:
                raise ScanError(f"scan {last['id']} of bed {bed} was cut off with plan {last['plan']!r}, not {plan!r}: "
                                f"resume it with --plan {last['plan']}, or start a new scan without --resume")
            queue.conn.execute("UPDATE scans SET state = 'running', runs = runs + 1, ended = NULL WHERE id = ?", (last["id"],))
            logger.info("resuming scan %d of bed %s", last["id"], bed)
            return last["id"]
        if last is not None:
            logger.warning("scan %d of bed %s stays unfinished (%s); a new scan starts", last["id"], bed,
                           "run with --resume to continue it")
            queue.conn.execute("UPDATE scans SET state = 'interrupted' WHERE id = ?", (last["id"],))
        cur = queue.conn.execute("INSERT INTO scans (bed, plan, config, state, started) VALUES (?, ?, ?, 'running', ?)",
                                 (bed, plan, cfg.source, now))
        for k, p in enumerate(cfg.plants):
            queue.conn.execute("INSERT INTO scan_plants (scan_id, position, plant_id, state) VALUES (?, ?, ?, 'pending')",
                               (cur.lastrowid, k, p.id))
        return cur.lastrowid


def _set_scan(queue: JobQueue, scan_id: int, state: str) -> None:
    with write_transaction(queue.conn, queue.path):
        queue.conn.execute("UPDATE scans SET state = ?, ended = ? WHERE id = ?", (state, time.time(), scan_id))


def _set_plant(queue: JobQueue, scan_id: int, plant_id: str, **values: Any) -> None:
    cols = ", ".join(f"{k} = ?" for k in values)
    with write_transaction(queue.conn, queue.path):
        queue.conn.execute(f"UPDATE scan_plants SET {cols} WHERE scan_id = ? AND plant_id = ?",
                           (*values.values(), scan_id, plant_id))


def _ends_the_scan(exc: BaseException) -> bool:
    """SIGTERM, or a winch controller that lost its position away from the parking fixture (an
    alarm mid-move, an e-stop, a refused homing): no further plant is moved to."""
    return any(isinstance(e, CaptureStopped) or loses_position(e) for e in (exc, getattr(exc, "cause", None)))


def _scan_plant(queue: JobQueue, cfg: RigConfig, plan: str, plan_stem: str, scan_id: int, row: PlantResult,
                progress: Progress | None, assume_parked: bool = False) -> None:
    plant_id = row.plant_id
    stack = Path(row.stack) if row.stack else None
    if stack is None or not (stack / MANIFEST).is_file():
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        stack = stacks_root(cfg.data_root()) / f"{stamp}-{plant_id}-{plan_stem}"
    _set_plant(queue, scan_id, plant_id, state="capturing", stack=str(stack), reason=None, started=time.time(), ended=None)
    bar = (lambda done, total: progress(plant_id, done, total)) if progress else None
    try:
        if (stack / COMPLETE).exists():
            logger.info("plant %s: stack %s is already complete", plant_id, stack)
        elif (stack / MANIFEST).is_file():
            resume_capture(stack, cfg.source if cfg.source != "<built-in>" else None, progress=bar,
                           assume_parked=assume_parked)
        else:
            run_capture(cfg, plan, plant_id, stack, progress=bar, assume_parked=assume_parked)
        job, _ = enqueue_stack(queue, stack)
    except (CaptureError, RigError, OSError) as exc:
        if isinstance(exc, JobsError) and not isinstance(exc, ValueError):
            raise  # the database itself failed: the scan cannot record anything more
        reason = f"{type(exc).__name__}: {exc}"
        _set_plant(queue, scan_id, plant_id, state="failed", reason=reason, ended=time.time())
        if _ends_the_scan(exc):
            raise  # the scan stops here (the next run resumes it): no further plant is moved to
        logger.error("plant %s skipped: %s", plant_id, reason)
        return
    _set_plant(queue, scan_id, plant_id, state="done", job_id=job.id, ended=time.time())
    logger.info("plant %s: stack %s queued as job %d", plant_id, stack, job.id)
