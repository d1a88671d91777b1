"""The SQLite queue: states, leases, attempts, backoff, the operator's calls, a full database."""

import os
import sqlite3

import pytest

from rig.jobs.db import integrity_check
from rig.jobs.errors import LeaseLost, NoSuchJob, QueueError
from rig.jobs.queue import JobQueue, QueuePolicy


class Clock:
    def __init__(self):
        self.t = 1_000_000.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def queue(tmp_path, clock):
    q = JobQueue(tmp_path / "jobs.sqlite3", QueuePolicy(max_attempts=3, backoff_base_s=10, backoff_cap_s=25), clock)
    yield q
    q.close()


def test_wal_mode_and_idempotent_add(queue):
    assert queue.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    job, created = queue.add("k", "key-1", {"a": 1})
    again, created2 = queue.add("k", "key-1", {"a": 2})
    assert created and not created2 and again.id == job.id and again.payload == {"a": 1}
    assert job.state == "queued" and job.attempts == 0 and job.generation == 0


def test_claim_complete_and_fencing(queue, clock):
    job, _ = queue.add("k", "key-1", {})
    claim = queue.claim("w1", lease_s=30)
    assert claim.job.id == job.id and claim.job.state == "running" and claim.job.attempts == 1
    assert queue.claim("w2", lease_s=30) is None  # leased: invisible to others
    clock.t += 20
    queue.renew(claim, 30)
    clock.t += 20  # 40 s after the claim, but renewed: still ours
    assert queue.claim("w2", lease_s=30) is None
    queue.complete(claim, {"ok": 1})
    done = queue.get(job.id)
    assert done.state == "done" and done.result == {"ok": 1} and done.lease_owner is None
    with pytest.raises(LeaseLost):
        queue.renew(claim, 30)


def test_expired_lease_is_taken_again_and_the_old_holder_is_fenced(queue, clock):
    job, _ = queue.add("k", "key-1", {})
    first = queue.claim("w1", lease_s=30)
    clock.t += 31  # w1 died
    second = queue.claim("w2", lease_s=30)
    assert second.job.id == job.id and second.job.attempts == 2 and second.token != first.token
    assert "lease of w1 expired during attempt 1" in second.job.last_error
    with pytest.raises(LeaseLost, match="held by w2"):
        queue.complete(first, {})
    queue.complete(second, {})
    assert queue.get(job.id).state == "done"


def test_backoff_then_dead_at_the_cap(queue, clock):
    job, _ = queue.add("k", "key-1", {})
    c = queue.claim("w", 30)
    failed = queue.fail(c, "EIO")
    assert failed.state == "failed" and failed.not_before == clock.t + 10 and failed.last_error == "EIO"
    assert queue.claim("w", 30) is None  # backing off
    clock.t += 10
    c = queue.claim("w", 30)
    assert queue.fail(c, "EIO").not_before == clock.t + 20
    clock.t += 20
    c = queue.claim("w", 30)
    dead = queue.fail(c, "EIO again")
    assert dead.state == "dead" and dead.attempts == 3
    assert dead.last_error == "EIO again (3 of 3 attempts used)"
    events = [e["event"] for e in queue.events(job.id)]
    assert events == ["queued", "claimed", "failed", "claimed", "failed", "claimed", "dead"]


def test_lease_expiry_on_the_last_attempt_goes_dead(queue, clock):
    job, _ = queue.add("k", "key-1", {})
    for _ in range(3):
        assert queue.claim("w", 30) is not None
        clock.t += 31
    assert queue.claim("w", 30) is None
    dead = queue.get(job.id)
    assert dead.state == "dead" and "3 of 3 attempts used" in dead.last_error and "expired" in dead.last_error


def test_permanent_failure_give_back_retry_cancel_purge(queue, clock):
    a, _ = queue.add("k", "a", {})
    b, _ = queue.add("k", "b", {})
    ca = queue.claim("w", 30)
    assert queue.fail(ca, "corrupt stack", permanent=True).state == "dead"
    cb = queue.claim("w", 30)
    queue.give_back(cb, "stopping")
    assert queue.get(b.id).state == "queued" and queue.get(b.id).attempts == 0
    retried = queue.retry(a.id)
    assert retried.state == "queued" and retried.attempts == 0 and retried.generation == 1
    with pytest.raises(QueueError, match="only failed or dead"):
        queue.retry(b.id)
    cb = queue.claim("w", 30)
    cancelled = queue.cancel(cb.job.id)
    assert cancelled.state == "dead" and cancelled.last_error == "cancelled by operator"
    with pytest.raises(LeaseLost):
        queue.renew(cb, 30)
    ca = queue.claim("w", 30)
    queue.complete(ca, None)
    assert queue.counts() == {"queued": 0, "running": 0, "done": 1, "failed": 0, "dead": 1}
    assert queue.purge() == 1 and queue.purge(include_dead=True) == 1 and queue.list() == []
    with pytest.raises(NoSuchJob):
        queue.get(a.id)


def test_claims_are_exclusive_across_connections(tmp_path, clock):
    path = tmp_path / "jobs.sqlite3"
    queues = [JobQueue(path, clock=clock) for _ in range(3)]
    for k in range(30):
        queues[0].add("k", f"key-{k}", {})
    taken = []
    while True:
        got = [q.claim(f"w{i}", 30) for i, q in enumerate(queues)]
        got = [c for c in got if c is not None]
        if not got:
            break
        taken += [c.job.id for c in got]
    assert sorted(taken) == list(range(1, 31))
    for q in queues:
        q.close()


def test_a_full_database_changes_nothing_and_says_so(tmp_path, clock):
    q = JobQueue(tmp_path / "jobs.sqlite3", clock=clock)
    q.add("k", "first", {})
    pages = q.conn.execute("PRAGMA page_count").fetchone()[0]
    q.conn.execute(f"PRAGMA max_page_count = {pages + 1}")  # the disk is full from here
    with pytest.raises(QueueError, match="write failed, nothing changed: database or disk is full"):
        for k in range(200):
            q.add("k", f"key-{k}" * 50, {"blob": "x" * 2000})
    survivors = q.list()
    assert [j.key for j in survivors][0] == "first"
    assert all(j.state == "queued" for j in survivors)
    c = q.claim("w", 30)
    assert c.job.key == "first"
    q.close()
    reopened = sqlite3.connect(tmp_path / "jobs.sqlite3")
    assert integrity_check(reopened) == ["ok"]
    reopened.close()


def test_a_clock_stepped_back_neither_holds_queued_jobs_nor_a_dead_workers_lease(queue, clock):
    """An NTP step back at boot (a wrong RTC corrected) must not leave a queued job waiting for
    the clock to catch up, nor a job whose worker died holding its lease for as long: the wait
    and the lease that were left are measured from the new time."""
    waiting, _ = queue.add("k", "waiting", {})
    dying, _ = queue.add("k", "dying", {})
    backing_off, _ = queue.add("k", "backing-off", {})
    first = queue.claim("w1", lease_s=30)
    second = queue.claim("w1", lease_s=30)
    third = queue.claim("w1", lease_s=30)
    assert [first.job.id, second.job.id, third.job.id] == [waiting.id, dying.id, backing_off.id]
    queue.give_back(first, "test")  # queued again
    queue.fail(third, "EIO")  # waits 10 s
    clock.t -= 86_400  # w1 died; the board comes back with its clock a day behind
    got = queue.claim("w2", lease_s=30)
    assert got is not None and got.job.id == waiting.id and got.job.not_before == clock.t
    queue.complete(got, None)
    assert queue.claim("w2", lease_s=30) is None  # the dead worker's lease: 30 s from now, not from a day ahead
    assert queue.get(dying.id).lease_expires == clock.t + 30
    assert queue.get(backing_off.id).not_before == clock.t + 10
    clock.t += 31
    retaken = queue.claim("w2", lease_s=30)
    assert retaken.job.id == dying.id and "lease of w1 expired" in retaken.job.last_error
    again = queue.claim("w2", lease_s=30)
    assert again.job.id == backing_off.id and again.job.attempts == 2


@pytest.mark.parametrize("command", ["show", "retry", "cancel"])
def test_a_job_id_beyond_sqlites_integers_is_no_such_job(tmp_path, monkeypatch, command):
    """`rig queue show 99999999999999999999` ended in an OverflowError traceback."""
    from click.testing import CliRunner

    from rig.cli import main

    monkeypatch.setenv("RIG_DATA_DIR", str(tmp_path))
    r = CliRunner().invoke(main, ["queue", command, "99999999999999999999"])
    assert r.exit_code == 2 and r.output == f"rig: error: {tmp_path / 'jobs.sqlite3'}: no job 99999999999999999999\n", r.output


def test_a_damaged_database_is_one_error_naming_the_file_for_every_command(tmp_path, monkeypatch, damage_jobs_database):
    """A page of the file overwritten (an SD card after a power cut): `rig queue show` ended in a
    sqlite3.DatabaseError traceback; every command now says which file is damaged and what to do."""
    from click.testing import CliRunner

    from rig.cli import main

    path = damage_jobs_database(tmp_path / "jobs.sqlite3")
    (tmp_path / "stacks" / "a").mkdir(parents=True)
    (tmp_path / "stacks" / "a" / "manifest.json").write_text("{}")
    monkeypatch.setenv("RIG_DATA_DIR", str(tmp_path))
    hint = ("the file is damaged: move it aside with its -wal and -shm files and queue the stacks again "
            "(rig queue add)")
    for args in (["queue", "show", "150"], ["queue", "cancel", "150"], ["worker", "--once"]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2 and r.output.startswith(f"rig: error: {path}: "), (args, r.output)
        assert r.output.endswith(f"database disk image is malformed; {hint}\n") and r.output.count("\n") == 1, (args, r.output)


def test_a_full_disk_is_named_as_such_when_the_database_cannot_be_opened(tiny_tmpfs, monkeypatch):
    """On a full disk SQLite cannot make the WAL's -shm file and says 'disk I/O error' to every
    command, `rig queue ls` too, which reads like a failing SD card: the error now says the disk
    holding the database is full."""
    from click.testing import CliRunner

    from rig.cli import main

    with JobQueue(tiny_tmpfs / "jobs.sqlite3") as q:
        q.add("k", "a", {})
    fd = os.open(tiny_tmpfs / "fill", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:  # the disk is full
        pass
    finally:
        os.close(fd)
    monkeypatch.setenv("RIG_DATA_DIR", str(tiny_tmpfs))
    r = CliRunner().invoke(main, ["queue", "ls"])
    assert r.exit_code == 2 and r.output.count("\n") == 1, r.output
    assert r.output.startswith(f"rig: error: {tiny_tmpfs / 'jobs.sqlite3'}: cannot open the jobs database: ")
    assert r.output.endswith("; the disk holding it is full (0 kB free)\n"), r.output


def test_a_job_queued_again_while_it_runs_runs_again_after(queue, clock):
    """`rig stack verify --repair` re-shoots a stack and queues it again (requeue); when the
    worker was reconstructing it meanwhile, the requeue changed nothing: the job ended done (or
    dead: 'images missing' while the repair deleted them) with the pre-repair images, and the
    repaired stack was never reconstructed, though the command said 'queued it again'."""
    job, _ = queue.add("k", "stack", {"v": 1})
    first = queue.claim("w", 30)
    again, created = queue.add("k", "stack", {"v": 2}, requeue=True)
    assert not created and again.state == "running" and again.generation == 1
    queue.complete(first, {"from": "old images"})
    rerun = queue.get(job.id)
    assert rerun.state == "queued" and rerun.attempts == 0 and rerun.payload == {"v": 2}
    assert queue.events(job.id)[-1]["event"] == "requeued"
    second = queue.claim("w", 30)
    assert second.job.generation == 1
    queue.add("k", "stack", {"v": 3}, requeue=True)
    assert queue.fail(second, "corrupt stack: images missing", permanent=True).state == "queued"
    third = queue.claim("w", 30)
    queue.complete(third, {"from": "repaired images"})
    done = queue.get(job.id)
    assert done.state == "done" and done.generation == 2 and done.result == {"from": "repaired images"}
