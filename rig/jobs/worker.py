"""The worker: claims jobs from the queue, runs their bodies on an executor, commits their outputs.

One attempt: claim (lease) -> if an earlier attempt already committed this job's output, just
record it -> else a fresh work directory, the body on the executor while a `LeaseKeeper` renews
the lease -> commit the output (`rig.jobs.outputs`) while the lease is still ours -> the kind's
`on_commit` step -> mark done. A failed body is retried after its backoff, a permanent failure goes
to dead; a lost lease drops the attempt without touching anything. `request_stop()` (SIGTERM,
through `request_stop_from_signal()` in a handler) lets running bodies finish within
`stop_grace_s`, then cancels them and gives their jobs back.
By default one body runs at a time (`slots=1`), and one more only beside bodies that have marked
that the rest of their work keeps one core busy (`overlap`): the next stack's front end then runs
on the core a bundle adjustment leaves idle, told the memory the running bodies hold.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rig.jobs import outputs, sdnotify
from rig.jobs.body import BESIDE_MB, Outcome, marked_one_core, resolve
from rig.jobs.errors import JobsError, LeaseLost, PermanentJobError, QueueError
from rig.jobs.executors import Executor, Running
from rig.jobs.lease import LeaseKeeper
from rig.jobs.queue import Claim, JobQueue, default_owner

logger = logging.getLogger(__name__)

Mode = Literal["forever", "once", "drain"]


@dataclass(frozen=True, slots=True)
class JobKind:
    """A kind of job: its body ("module:function", run on the executor) and an optional `on_commit`
    ("module:function", called in the worker as on_commit(payload, output_dir, recovered) once the
    output is in place; it must be idempotent: it runs again if the worker died before marking the
    job done). `makes_parent`: the folder the output goes into is made when missing; a kind whose
    output lives inside its input (a stack's reconstruction) says False, and a job whose folder
    was deleted or moved goes dead instead of leaving an empty one at the old path."""

    name: str
    body: str
    on_commit: str | None = None
    makes_parent: bool = True


@dataclass(frozen=True, slots=True)
class WorkerConfig:
    lease_s: float = 60.0  # renewed every third of it; a dead worker's job is taken again after this
    poll_s: float = 5.0  # idle wait between looks at an empty queue
    slots: int = 1  # bodies run at once
    # one more body while every running one has marked that the rest of it keeps one core busy
    # (rig.jobs.body.mark_one_core: a reconstruction's bundle adjustment), told their memory
    overlap: bool = True
    stop_grace_s: float = 20.0  # after a stop request, running bodies get this long to finish
    owner: str = field(default_factory=default_owner)


@dataclass
class WorkerReport:
    """What a worker's run did: job counts, one line per failed or dead job (`problems`), and the
    signal that stopped it (`stopped_by`, None when it ended on its own)."""

    done: int = 0
    failed: int = 0
    dead: int = 0
    given_back: int = 0
    lost: int = 0
    problems: list[str] = field(default_factory=list)
    stopped_by: str | None = None


@dataclass
class _Attempt:
    claim: Claim
    kind: JobKind
    final: Path
    work: Path
    keeper: LeaseKeeper
    running: Running


class Worker:
    def __init__(self, db: Path, executor: Executor, kinds: Mapping[str, JobKind], config: WorkerConfig = WorkerConfig(),
                 queue: JobQueue | None = None):
        self.db = Path(db)
        self.executor = executor
        self.kinds = dict(kinds)
        self.config = config
        self.queue = queue if queue is not None else JobQueue(self.db)
        self.report = WorkerReport()
        self._stop = threading.Event()
        self._stop_at: float | None = None
        self._active: list[_Attempt] = []
        self._last_ping = 0.0

    def request_stop(self, by: str | None = None) -> None:
        """Stop taking jobs; running ones may finish within stop_grace_s, then are given back.
        `by` (e.g. the signal's name) is recorded in the report."""
        if not self._stop.is_set():
            self.report.stopped_by = by
            self._stop_at = time.monotonic()
            self._stop.set()

    def request_stop_from_signal(self, signum: int) -> None:
        """`request_stop()` for a signal handler, from a new thread: Python runs a handler in the
        main thread between two bytecodes, possibly while that thread holds the stop event's lock
        inside `Event.wait`, and taking that non-reentrant lock again there would wait forever.
        The new thread takes it as soon as the main thread lets go."""
        threading.Thread(target=self._stop_by_signal, args=(signal.Signals(signum).name,),
                         name="rig-worker-stop", daemon=True).start()

    def _stop_by_signal(self, name: str) -> None:
        logger.info("%s: finishing or giving back the running job, then stopping", name)
        self.request_stop(name)

    def run(self, mode: Mode = "forever") -> WorkerReport:
        """Work until stopped (`forever`), after one job (`once`) or when nothing is ready (`drain`)."""
        sdnotify.notify(f"READY=1\nSTATUS=worker {self.config.owner}: {self.executor.name} executor, {self.config.slots} slot(s)")
        claimed = 0
        try:
            while True:
                self._ping()
                if not self._stop.is_set() and not (mode == "once" and claimed):
                    while len(self._active) < self._room():
                        try:
                            started = self._start_next()
                        except QueueError as exc:  # locked past the busy timeout, a full disk: the database's, for now
                            if not self._active:
                                raise  # nothing running: the worker ends saying why (systemd starts it again)
                            logger.warning("no next job beside the running one for now: %s", exc)
                            break
                        if started is None:
                            break
                        claimed += 1
                        if mode == "once":
                            break
                if not self._active:
                    if self._stop.is_set() or mode == "once" or (mode == "drain" and not self._ready_soon()):
                        break
                    self._stop.wait(self.config.poll_s if mode == "forever" else min(self.config.poll_s, 0.5))
                    continue
                self._tend(timeout_s=min(0.5, self.config.lease_s / 6))
        finally:
            for attempt in list(self._active):
                self._give_back(attempt, "worker exiting")
            sdnotify.notify("STOPPING=1")
        return self.report

    # ------------------------------------------------------------------ one attempt
    def _start_next(self) -> bool | None:
        """Claim and start one job; None when nothing is ready. Jobs resolved on the spot (already
        committed, unknown kind) return False."""
        claim = self.queue.claim(self.config.owner, self.config.lease_s, kinds=self.kinds)
        if claim is None:
            return None
        job = claim.job
        logger.info("job %d (%s %s): attempt %d of %d", job.id, job.kind, job.key, job.attempts, job.max_attempts)
        sdnotify.notify(f"STATUS=job {job.id}: {job.kind} {job.key}")
        try:
            kind = self.kinds[job.kind]
            final = outputs.output_dir(job)
            marker = outputs.committed_marker(final, job)
            if marker is not None:
                logger.info("job %d: output %s was committed by attempt %s; recording it", job.id, final, marker.get("token"))
                self._committed(claim, kind, final, marker.get("result"), recovered=True)
                return False
            work = outputs.prepare_work_dir(final, claim.token, kind.makes_parent)
        except PermanentJobError as exc:
            self._fail(claim, str(exc), permanent=True)
            return False
        except OSError as exc:
            self._fail(claim, f"cannot prepare the output directory: {exc}")
            return False
        payload = job.payload
        beside = [mb for mb in (a.running.resident_mb() for a in self._active) if mb is not None]
        if beside:
            held_mb = sum(beside)
            payload = {**payload, BESIDE_MB: round(held_mb, 1)}
            logger.info("job %d starts beside %d running job(s) holding %.0f MB", job.id, len(self._active), held_mb)
        keeper = LeaseKeeper(self.db, claim, self.config.lease_s, clock=self.queue.clock).__enter__()
        try:
            running = self.executor.submit(kind.body, payload, work)
        except Exception as exc:  # noqa: BLE001 - an executor that cannot take the job fails the attempt, not the worker
            keeper.__exit__()
            outputs.discard(work)
            self._fail(claim, f"executor {self.executor.name} refused the job: {type(exc).__name__}: {exc}")
            return False
        self._active.append(_Attempt(claim, kind, final, work, keeper, running))
        return True

    def _tend(self, timeout_s: float) -> None:
        for attempt in list(self._active):
            outcome = attempt.running.wait(timeout_s / max(len(self._active), 1))
            if attempt.keeper.lost.is_set():
                attempt.running.cancel()
                self._drop(attempt)
                outputs.discard(attempt.work)
                self.report.lost += 1
                logger.warning("job %d: attempt abandoned: %s", attempt.claim.job.id, attempt.keeper.reason)
            elif outcome is not None:
                self._drop(attempt)
                self._finish(attempt, outcome)
            elif self._stop_at is not None and time.monotonic() - self._stop_at > self.config.stop_grace_s:
                self._give_back(attempt, f"worker stopping: not finished within {self.config.stop_grace_s:.0f} s")

    def _finish(self, attempt: _Attempt, outcome: Outcome) -> None:
        claim = attempt.claim
        if not outcome.ok:
            outputs.discard(attempt.work)
            self._fail(claim, outcome.error or "failed", outcome.permanent)
            return
        try:
            self.queue.renew(claim, self.config.lease_s)  # still ours right before the output goes in place
            outputs.commit(attempt.work, attempt.final, claim.job, claim.token, outcome.result)
        except LeaseLost as exc:
            outputs.discard(attempt.work)
            self.report.lost += 1
            logger.warning("job %d: finished but not committed: %s", claim.job.id, exc)
            return
        except (OSError, QueueError) as exc:
            outputs.discard(attempt.work)
            self._fail(claim, f"cannot commit the output to {attempt.final}: {exc}")
            return
        self._committed(claim, attempt.kind, attempt.final, outcome.result, recovered=False)

    def _committed(self, claim: Claim, kind: JobKind, final: Path, result: Any, recovered: bool) -> None:
        try:
            if kind.on_commit:
                resolve(kind.on_commit)(claim.job.payload, final, recovered)
            job = self.queue.complete(claim, result)
        except LeaseLost as exc:
            self.report.lost += 1
            logger.warning("job %d: committed but not recorded: %s", claim.job.id, exc)
            return
        except (OSError, JobsError) as exc:  # the output stays committed; the next attempt records it
            self._fail(claim, f"output committed to {final} but not recorded: {type(exc).__name__}: {exc}")
            return
        self.report.done += 1
        logger.info("job %d done: %s%s", claim.job.id, final,
                    "; it was queued again while it ran, and runs again" if job.state == "queued" else "")

    def _fail(self, claim: Claim, reason: str, permanent: bool = False) -> None:
        try:
            job = self.queue.fail(claim, reason, permanent)
        except LeaseLost as exc:
            self.report.lost += 1
            logger.warning("job %d: failure not recorded: %s", claim.job.id, exc)
            return
        except QueueError as exc:  # the lease lapses and the job is taken again: nothing is lost
            logger.error("job %d: cannot record its failure (%s): %s", claim.job.id, reason, exc)
            return
        if job.state == "queued":  # queued again while it ran (a repaired stack): not this attempt's failure
            logger.info("job %d: attempt failed (%s), but it was queued again while it ran: runs again", job.id, reason)
        elif job.state == "dead":
            self.report.dead += 1
            self.report.problems.append(f"job {job.id} dead: {job.last_error}")
            logger.error("job %d dead: %s", job.id, job.last_error)
        else:
            self.report.failed += 1
            self.report.problems.append(f"job {job.id} failed (attempt {job.attempts} of {job.max_attempts}, "
                                        f"retried later): {reason}")
            logger.warning("job %d failed (attempt %d of %d): %s", job.id, job.attempts, job.max_attempts, reason)

    def _give_back(self, attempt: _Attempt, reason: str) -> None:
        attempt.running.cancel()
        self._drop(attempt)
        outputs.discard(attempt.work)
        try:
            self.queue.give_back(attempt.claim, reason)
        except QueueError as exc:
            logger.error("job %d: cannot give it back (its lease will lapse): %s", attempt.claim.job.id, exc)
        self.report.given_back += 1
        logger.info("job %d given back: %s", attempt.claim.job.id, reason)

    def _drop(self, attempt: _Attempt) -> None:
        attempt.keeper.__exit__()
        self._active.remove(attempt)

    # ------------------------------------------------------------------ helpers
    def _room(self) -> int:
        """How many bodies may run now: `slots`, and one more while every running body has
        marked that the rest of its work keeps one core busy (`overlap`), so that a board's other
        core starts the next stack's front end beside a bundle adjustment."""
        one_core = self.config.overlap and bool(self._active) and all(marked_one_core(a.work) for a in self._active)
        return self.config.slots + int(one_core)

    def _ready_soon(self) -> bool:
        """In drain mode: a job still running elsewhere may come back (its worker may have died and
        its lease lapse), so a draining worker waits for it; jobs waiting out a backoff do not hold it."""
        return self.queue.counts()["running"] > 0

    def _ping(self) -> None:
        interval = sdnotify.watchdog_interval_s()
        now = time.monotonic()
        if interval is not None and now - self._last_ping >= interval:
            sdnotify.notify("WATCHDOG=1")
            self._last_ping = now
