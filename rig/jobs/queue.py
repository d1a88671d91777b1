"""The durable job queue: SQLite rows with states, attempts, leases and backoff.

States: `queued` (ready at `not_before`), `running` (a worker holds a lease until `lease_expires`),
`done`, `failed` (the last attempt failed; ready again after its backoff), `dead` (attempts used up,
a permanent error, or cancelled). A worker `claim`s a ready job, or a running one whose lease has
expired (its worker died: no job is lost), renews the lease while it works, and ends the attempt
with `complete`, `fail` or `give_back`. Every call that ends or renews an attempt names the lease
token it was given, so a worker whose lease was taken over changes nothing (`LeaseLost`).

Why not a library: litequeue needs Python 3.12 and has no lease that expires; persist-queue's
SQLiteAckQueue puts unacknowledged items back only when a process calls resume at start-up (a
worker that dies while another keeps running loses its job) and has no attempts, backoff or dead
state; huey's SQLite storage removes a task when a consumer takes it, so a consumer killed mid-task
loses it.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import socket
import sqlite3
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.jobs.db import connect, db_path, reading, write_transaction
from rig.jobs.errors import LeaseLost, NoSuchJob, QueueError

logger = logging.getLogger(__name__)

STATES = ("queued", "running", "done", "failed", "dead")


@dataclass(frozen=True, slots=True)
class QueuePolicy:
    """Retry policy: attempt k (1-based) failing waits min(backoff_base_s * 2**(k-1), backoff_cap_s)."""

    max_attempts: int = 5
    backoff_base_s: float = 30.0
    backoff_cap_s: float = 3600.0

    def backoff_s(self, attempts: int) -> float:
        return min(self.backoff_base_s * 2 ** max(attempts - 1, 0), self.backoff_cap_s)


@dataclass(frozen=True, slots=True)
class Job:
    """One row of the queue (times are Unix seconds)."""

    id: int
    kind: str
    key: str
    payload: dict[str, Any]
    state: str
    attempts: int
    max_attempts: int
    generation: int  # bumped when the job is queued again, so an older committed output is not taken for this run's
    not_before: float
    lease_owner: str | None
    lease_expires: float | None
    created: float
    updated: float
    finished: float | None
    last_error: str | None
    result: dict[str, Any] | None

    def to_json(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__slots__}


@dataclass(frozen=True, slots=True)
class Claim:
    """A worker's hold on one attempt of a job: `token` fences every later call."""

    job: Job
    token: str
    owner: str


def default_owner() -> str:
    """This worker's name in leases: host and pid."""
    return f"{socket.gethostname()}:{os.getpid()}"


def _job(row: sqlite3.Row) -> Job:
    return Job(
        row["id"], row["kind"], row["key"], json.loads(row["payload"]), row["state"], row["attempts"],
        row["max_attempts"], row["generation"], row["not_before"], row["lease_owner"], row["lease_expires"], row["created"],
        row["updated"], row["finished"], row["last_error"], None if row["result"] is None else json.loads(row["result"]),
    )


class JobQueue:
    """The queue in one jobs database; safe to use from several processes at once."""

    def __init__(self, path: str | Path, policy: QueuePolicy = QueuePolicy(), clock: Callable[[], float] = time.time):
        self.path = Path(path)
        self.policy = policy
        self.clock = clock
        self.conn = connect(self.path)

    @classmethod
    def for_data_dir(cls, data_dir: str | Path, **kw: Any) -> "JobQueue":
        return cls(db_path(data_dir), **kw)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "JobQueue":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ producers
    def add(self, kind: str, key: str, payload: dict[str, Any], requeue: bool = False) -> tuple[Job, bool]:
        """Queue a job unless one with `key` exists; returns (job, created). With `requeue` an
        existing job is put back to `queued` with its attempts reset and the new payload; a running
        one keeps running and is queued again when its attempt ends (its generation is bumped now,
        so the output that attempt commits is not taken for the new run's)."""
        now = self.clock()
        text = json.dumps(payload, sort_keys=True)
        with write_transaction(self.conn, self.path):
            row = self.conn.execute("SELECT * FROM jobs WHERE key = ?", (key,)).fetchone()
            if row is None:
                cur = self.conn.execute(
                    "INSERT INTO jobs (kind, key, payload, state, max_attempts, not_before, created, updated) "
                    "VALUES (?, ?, ?, 'queued', ?, ?, ?, ?)", (kind, key, text, self.policy.max_attempts, now, now, now))
                self._event(cur.lastrowid, now, "queued", None)
                return self._get(cur.lastrowid), True
            if requeue and row["state"] != "running":
                self.conn.execute(
                    "UPDATE jobs SET state = 'queued', attempts = 0, generation = generation + 1, not_before = ?, payload = ?, "
                    "last_error = NULL, finished = NULL, updated = ? WHERE id = ?", (now, text, now, row["id"]))
                self._event(row["id"], now, "requeued", None)
            elif requeue:
                self.conn.execute("UPDATE jobs SET generation = generation + 1, payload = ?, updated = ? WHERE id = ?",
                                  (text, now, row["id"]))
                self._event(row["id"], now, "requeued", "while running: runs again when this attempt ends")
            return self._get(row["id"]), False

    # ------------------------------------------------------------------ workers
    def claim(self, owner: str, lease_s: float, kinds: Iterable[str] | None = None) -> Claim | None:
        """Take the oldest ready job (queued or failed past its backoff, or running with an expired
        lease) and lease it to `owner` for `lease_s`; None when nothing is ready. A job whose
        expired lease was its last allowed attempt goes to dead instead."""
        token = secrets.token_hex(8)
        kinds = tuple(kinds) if kinds is not None else None
        with write_transaction(self.conn, self.path):
            now = self.clock()  # read once the write lock is held: no other writer's time is later
            self._reanchor(now)
            for row in self.conn.execute(
                    "SELECT id, attempts, max_attempts, lease_owner FROM jobs WHERE state = 'running' AND lease_expires < ?",
                    (now,)).fetchall():
                reason = f"lease of {row['lease_owner']} expired during attempt {row['attempts']} (worker died or stalled)"
                if row["attempts"] >= row["max_attempts"]:
                    self._finish(row["id"], "dead", now, f"{reason}; {row['attempts']} of {row['max_attempts']} attempts used")
                else:
                    self.conn.execute("UPDATE jobs SET state = 'queued', lease_owner = NULL, lease_token = NULL, "
                                      "lease_expires = NULL, last_error = ?, updated = ? WHERE id = ?", (reason, now, row["id"]))
                    self._event(row["id"], now, "lease-expired", reason)
            sql = "SELECT * FROM jobs WHERE state IN ('queued', 'failed') AND not_before <= ?"
            args: list[Any] = [now]
            if kinds is not None:
                sql += f" AND kind IN ({', '.join('?' * len(kinds))})"
                args += kinds
            row = self.conn.execute(sql + " ORDER BY not_before, id LIMIT 1", args).fetchone()
            if row is None:
                return None
            self.conn.execute(
                "UPDATE jobs SET state = 'running', attempts = attempts + 1, lease_owner = ?, lease_token = ?, "
                "lease_expires = ?, updated = ? WHERE id = ?", (owner, token, now + lease_s, now, row["id"]))
            self._event(row["id"], now, "claimed", f"attempt {row['attempts'] + 1} by {owner}")
            return Claim(self._get(row["id"]), token, owner)

    def renew(self, claim: Claim, lease_s: float) -> None:
        """Extend the lease; LeaseLost when the job is no longer this claim's."""
        now = self.clock()
        with write_transaction(self.conn, self.path):
            cur = self.conn.execute("UPDATE jobs SET lease_expires = ?, updated = ? WHERE id = ? AND lease_token = ? "
                                    "AND state = 'running'", (now + lease_s, now, claim.job.id, claim.token))
            if cur.rowcount != 1:
                raise LeaseLost(f"job {claim.job.id}: lease of {claim.owner} is gone ({self._state_text(claim.job.id)})")

    def complete(self, claim: Claim, result: dict[str, Any] | None = None) -> Job:
        """End the attempt as done, or queued again when the job was queued again while it ran."""
        now = self.clock()
        with write_transaction(self.conn, self.path):
            self._check(claim)
            self.conn.execute("UPDATE jobs SET result = ? WHERE id = ?", (json.dumps(result), claim.job.id))
            if not self._run_again(claim, now):
                self._finish(claim.job.id, "done", now, None)
            return self._get(claim.job.id)

    def fail(self, claim: Claim, reason: str, permanent: bool = False) -> Job:
        """End the attempt as failed: retried after its backoff, or dead when `permanent` or the
        attempts are used up. Returns the job as it now stands."""
        now = self.clock()
        with write_transaction(self.conn, self.path):
            self._check(claim)
            attempts = self._get(claim.job.id).attempts
            if self._run_again(claim, now):
                return self._get(claim.job.id)
            if permanent or attempts >= claim.job.max_attempts:
                why = reason if permanent else f"{reason} ({attempts} of {claim.job.max_attempts} attempts used)"
                self._finish(claim.job.id, "dead", now, why)
            else:
                delay = self.policy.backoff_s(attempts)
                self.conn.execute("UPDATE jobs SET state = 'failed', not_before = ?, last_error = ?, lease_owner = NULL, "
                                  "lease_token = NULL, lease_expires = NULL, updated = ? WHERE id = ?",
                                  (now + delay, reason, now, claim.job.id))
                self._event(claim.job.id, now, "failed", f"{reason}; retry in {delay:.0f} s")
            return self._get(claim.job.id)

    def give_back(self, claim: Claim, reason: str) -> None:
        """Return the job untouched (the worker is stopping): queued again, this attempt not counted."""
        now = self.clock()
        with write_transaction(self.conn, self.path):
            cur = self.conn.execute(
                "UPDATE jobs SET state = 'queued', attempts = MAX(attempts - 1, 0), lease_owner = NULL, lease_token = NULL, "
                "lease_expires = NULL, updated = ? WHERE id = ? AND lease_token = ? AND state = 'running'",
                (now, claim.job.id, claim.token))
            if cur.rowcount == 1:
                self._event(claim.job.id, now, "given-back", reason)

    # ------------------------------------------------------------------ operators
    def get(self, job_id: int) -> Job:
        with reading(self.path, f"job {job_id}"):
            return self._get(job_id)

    def list(self, states: Iterable[str] | None = None) -> list[Job]:
        sql, args = "SELECT * FROM jobs", ()
        if states:
            args = tuple(states)
            sql += f" WHERE state IN ({', '.join('?' * len(args))})"
        with reading(self.path, "the jobs"):
            return [_job(r) for r in self.conn.execute(sql + " ORDER BY id", args)]

    def events(self, job_id: int) -> list[dict[str, Any]]:
        with reading(self.path, f"the history of job {job_id}"):
            return [dict(r) for r in self.conn.execute(
                "SELECT at, event, detail FROM job_events WHERE job_id = ? ORDER BY rowid", (job_id,))]

    def counts(self) -> dict[str, int]:
        out = dict.fromkeys(STATES, 0)
        with reading(self.path, "the job counts"):
            out.update({r[0]: r[1] for r in self.conn.execute("SELECT state, COUNT(*) FROM jobs GROUP BY state")})
        return out

    def job_of_key(self, key: str) -> tuple[int, str] | None:
        """(id, state) of the job with `key`, None when there is none."""
        with reading(self.path, f"the job of {key}"):
            row = self.conn.execute("SELECT id, state FROM jobs WHERE key = ?", (key,)).fetchone()
        return None if row is None else (row["id"], row["state"])

    def retry(self, job_id: int) -> Job:
        """Put a failed or dead job back to queued with its attempts reset."""
        now = self.clock()
        with write_transaction(self.conn, self.path):
            job = self._get(job_id)
            if job.state not in ("failed", "dead"):
                raise QueueError(f"job {job_id} is {job.state}; only failed or dead jobs can be retried")
            self.conn.execute("UPDATE jobs SET state = 'queued', attempts = 0, generation = generation + 1, not_before = ?, "
                              "finished = NULL, updated = ? WHERE id = ?", (now, now, job_id))
            self._event(job_id, now, "retry", "by operator")
            return self._get(job_id)

    def cancel(self, job_id: int) -> Job:
        """Send a job that is not done to dead; a worker running it loses its lease and commits nothing."""
        now = self.clock()
        with write_transaction(self.conn, self.path):
            job = self._get(job_id)
            if job.state in ("done", "dead"):
                raise QueueError(f"job {job_id} is already {job.state}")
            self._finish(job_id, "dead", now, "cancelled by operator")
            return self._get(job_id)

    def purge(self, include_dead: bool = False) -> int:
        """Delete finished jobs (done, and dead too with `include_dead`); returns how many."""
        states = ("done", "dead") if include_dead else ("done",)
        with write_transaction(self.conn, self.path):
            cur = self.conn.execute(f"DELETE FROM jobs WHERE state IN ({', '.join('?' * len(states))})", states)
            return cur.rowcount

    # ------------------------------------------------------------------ internals
    def _get(self, job_id: int) -> Job:
        job_id = int(job_id)
        row = None if job_id >= 2 ** 63 else self.conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:  # an id beyond SQLite's integers names no job either
            raise NoSuchJob(f"{self.path}: no job {job_id}")
        return _job(row)

    def _check(self, claim: Claim) -> None:
        row = self.conn.execute("SELECT 1 FROM jobs WHERE id = ? AND lease_token = ? AND state = 'running'",
                                (claim.job.id, claim.token)).fetchone()
        if row is None:
            raise LeaseLost(f"job {claim.job.id}: lease of {claim.owner} is gone ({self._state_text(claim.job.id)})")

    def _reanchor(self, now: float) -> None:
        """Rows of unfinished jobs last written later than `now` were written before the clock
        stepped back (an NTP correction at boot, a wrong RTC): their backoff and lease are kept
        as long as they were, counted from now. Otherwise a queued job would wait for the clock to
        catch up, and a job whose worker died would stay leased for as long as the step."""
        rows = self.conn.execute("SELECT id, updated FROM jobs WHERE updated > ? AND state IN ('queued', 'running', "
                                 "'failed')", (now,)).fetchall()
        if not rows:
            return
        logger.warning("the clock is %.0f s behind the queue's last write to %d unfinished jobs (it was stepped back); "
                       "their waits and leases now count from the present", max(r["updated"] for r in rows) - now, len(rows))
        self.conn.execute(
            "UPDATE jobs SET not_before = ? + MAX(not_before - updated, 0), "
            "lease_expires = CASE WHEN lease_expires IS NULL THEN NULL ELSE ? + MAX(lease_expires - updated, 0) END, "
            "updated = ? WHERE updated > ? AND state IN ('queued', 'running', 'failed')", (now, now, now, now))

    def _run_again(self, claim: Claim, now: float) -> bool:
        """Queue the claimed job again, attempts reset, when it was queued again (`add(requeue=True)`)
        while this attempt ran; False when it was not."""
        if self._get(claim.job.id).generation == claim.job.generation:
            return False
        self.conn.execute("UPDATE jobs SET state = 'queued', attempts = 0, not_before = ?, last_error = NULL, "
                          "lease_owner = NULL, lease_token = NULL, lease_expires = NULL, updated = ? WHERE id = ?",
                          (now, now, claim.job.id))
        self._event(claim.job.id, now, "requeued", f"attempt {claim.job.attempts} ended; queued again while it ran")
        return True

    def _state_text(self, job_id: int) -> str:
        row = self.conn.execute("SELECT state, lease_owner FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            return "job deleted"
        return f"now {row['state']}" + (f", held by {row['lease_owner']}" if row["lease_owner"] else "")

    def _finish(self, job_id: int, state: str, now: float, error: str | None) -> None:
        self.conn.execute("UPDATE jobs SET state = ?, finished = ?, last_error = COALESCE(?, last_error), lease_owner = NULL, "
                          "lease_token = NULL, lease_expires = NULL, updated = ? WHERE id = ?", (state, now, error, now, job_id))
        self._event(job_id, now, state, error)

    def _event(self, job_id: int, now: float, event: str, detail: str | None) -> None:
        self.conn.execute("INSERT INTO job_events (job_id, at, event, detail) VALUES (?, ?, ?, ?)", (job_id, now, event, detail))
