"""The worker on the local executor: outputs committed whole, retries, dead jobs beside good ones,
a full disk, recovery of a committed-but-unrecorded job, SIGTERM."""

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

import jobs_synthetic as syn
from rig.jobs import outputs
from rig.jobs.db import integrity_check
from rig.jobs.executors import LocalExecutor
from rig.jobs.queue import JobQueue, QueuePolicy
from rig.jobs.worker import Worker, WorkerConfig

FAST = WorkerConfig(lease_s=5, poll_s=0.05, stop_grace_s=5)
REPO = Path(__file__).resolve().parents[3]


def make_worker(db, **kw):
    return Worker(db, LocalExecutor(), {syn.KIND.name: syn.KIND}, kw.pop("config", FAST),
                  queue=JobQueue(db, QueuePolicy(max_attempts=3, backoff_base_s=0.0)), **kw)


def test_drain_commits_every_output_whole(tmp_path):
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        jobs = syn.add_jobs(q, tmp_path, 4, tmp_path / "side.log")
    report = make_worker(db).run("drain")
    assert report.done == 4 and report.failed == report.dead == 0
    with JobQueue(db) as q:
        for job in jobs:
            done = q.get(job.id)
            assert done.state == "done" and done.result["sha256"] == syn.expected_digest(job.payload["seed"], job.payload["size"])
            syn.check_output(Path(job.payload["out"]), job.payload["seed"], job.payload["size"])
    assert sorted((tmp_path / "side.log").read_text().split()) == [f"job-{k:03d}" for k in range(4)]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [f"job-{k:03d}" for k in range(4)]  # no temp dirs left


def test_transient_failures_retry_and_corrupt_jobs_go_dead_while_others_continue(tmp_path):
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        good = syn.add_jobs(q, tmp_path, 2, tmp_path / "side.log")
        flaky, _ = q.add("synthetic", "flaky", {"name": "flaky", "seed": 7, "size": 100, "out": str(tmp_path / "out" / "flaky"),
                                                 "side_log": str(tmp_path / "side.log"),
                                                 "attempt_counter": str(tmp_path / "flaky.count"), "fail_until_attempt": 3})
        corrupt, _ = q.add("synthetic", "corrupt", {"name": "corrupt", "seed": 8, "size": 100, "permanent": True,
                                                     "out": str(tmp_path / "out" / "corrupt"), "side_log": str(tmp_path / "side.log")})
        escaped, _ = q.add("synthetic", "escaped", {"name": "escaped", "seed": 9, "size": 100, "out": str(tmp_path / "out" / ".."),
                                                     "side_log": str(tmp_path / "side.log")})
        unknown, _ = q.add("nonesuch", "unknown", {"out": str(tmp_path / "out" / "u")})
    report = make_worker(db).run("drain")
    assert report.done == 3 and report.failed == 2 and report.dead == 2
    with JobQueue(db) as q:
        assert q.get(flaky.id).state == "done" and q.get(flaky.id).attempts == 3
        assert "simulated I/O error on attempt 2" in " ".join(e["detail"] or "" for e in q.events(flaky.id))
        dead = q.get(corrupt.id)
        assert dead.state == "dead" and dead.last_error == "job corrupt: payload marked corrupt" and dead.attempts == 1
        bad = q.get(escaped.id)
        assert bad.state == "dead" and "output directory name '..' is not a safe name" in bad.last_error
        assert q.get(unknown.id).state == "queued"  # a kind this worker does not run is left for one that does
        assert all(q.get(j.id).state == "done" for j in good)
    assert not (tmp_path / "out" / "corrupt").exists()


def test_full_disk_in_the_body_and_at_the_commit_leaves_the_queue_consistent(tmp_path, monkeypatch):
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        full, _ = q.add("synthetic", "full", {"name": "full", "seed": 1, "size": 10, "enospc": True,
                                               "out": str(tmp_path / "out" / "full"), "side_log": str(tmp_path / "side.log")})
        syn.add_jobs(q, tmp_path, 1, tmp_path / "side.log")
    real_commit = outputs.commit
    calls = []

    def commit_on_full_disk(work, final, job, token, result):
        calls.append(job.id)
        if len(calls) == 1:
            raise OSError(errno.ENOSPC, "No space left on device", str(work / outputs.MARKER))
        return real_commit(work, final, job, token, result)

    monkeypatch.setattr(outputs, "commit", commit_on_full_disk)
    report = make_worker(db).run("drain")
    assert report.dead == 1 and report.done == 1 and report.failed == 5  # 4 + 1: the jobs were queued with 5 attempts
    with JobQueue(db) as q:
        dead = q.get(full.id)
        assert dead.state == "dead" and "No space left on device (simulated)" in dead.last_error
        assert integrity_check(q.conn) == ["ok"]
        other = [j for j in q.list() if j.id != full.id][0]
        assert other.state == "done" and other.attempts == 2
        assert "cannot commit the output" in " ".join(e["detail"] or "" for e in q.events(other.id))
    syn.check_output(Path(other.payload["out"]), other.payload["seed"], other.payload["size"])
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["job-000"]


def test_outputs_on_a_really_full_disk(tmp_path, tiny_tmpfs):
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db, QueuePolicy(max_attempts=2)) as q:
        big, _ = q.add("synthetic", "big", {"name": "big", "seed": 1, "size": 1 << 20, "out": str(tiny_tmpfs / "big"),
                                             "side_log": str(tmp_path / "side.log")})
        small = syn.add_jobs(q, tmp_path, 2, tmp_path / "side.log")
    report = make_worker(db).run("drain")
    assert report.done == 2 and report.dead == 1
    with JobQueue(db) as q:
        dead = q.get(big.id)
        assert dead.state == "dead" and "No space left on device" in dead.last_error and dead.attempts == 2
        assert [q.get(j.id).state for j in small] == ["done", "done"]
        assert integrity_check(q.conn) == ["ok"]
    assert list(tiny_tmpfs.iterdir()) == []  # the partial attempts were removed
    assert os.statvfs(tiny_tmpfs).f_bfree == os.statvfs(tiny_tmpfs).f_blocks


def test_a_committed_but_unrecorded_job_is_recorded_not_run_again(tmp_path):
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        (job,) = syn.add_jobs(q, tmp_path, 1, tmp_path / "side.log")
        claim = q.claim("dying-worker", 0.01)
        final = outputs.output_dir(claim.job)
        work = outputs.prepare_work_dir(final, claim.token)
        result = syn.write_output(job.payload, work)
        outputs.commit(work, final, claim.job, claim.token, result)
        syn.log_completion(job.payload, final, recovered=False)  # ... and the worker died here
    time.sleep(0.05)
    report = make_worker(db).run("drain")
    assert report.done == 1
    assert (tmp_path / "side.log").read_text() == "job-000\n"
    with JobQueue(db) as q:
        assert q.get(job.id).state == "done" and q.get(job.id).result == result
    assert json.loads((final / ".job.json").read_text())["token"] == claim.token


def test_sigterm_gives_the_running_job_back(tmp_path):
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        (job,) = syn.add_jobs(q, tmp_path, 1, tmp_path / "side.log", sleep_s=60)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(Path(__file__).parent)]))
    proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "crash_worker.py"), str(db), "forever", "1"],
                            env=env, stderr=subprocess.PIPE, text=True)
    with JobQueue(db) as q:
        while q.get(job.id).state != "running" or not list((tmp_path / "out").glob(".job-000.tmp-*/data.bin")):
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        back = q.get(job.id)
        assert back.state == "queued" and back.attempts == 0
        assert q.events(job.id)[-1]["event"] == "given-back"
        assert "not finished within 1 s" in q.events(job.id)[-1]["detail"]
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def _gone(pid: int, within_s: float = 5.0) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


def test_a_job_given_back_takes_the_processes_its_body_started_with_it(tmp_path):
    """The body's own processes (a reconstruction's pool and forkserver) end with a cancelled body:
    a worker stopped by SIGTERM left them holding their memory under init."""
    db, pid_file = tmp_path / "jobs.sqlite3", tmp_path / "sleeper.pid"
    with JobQueue(db) as q:
        (job,) = syn.add_jobs(q, tmp_path, 1, tmp_path / "side.log", sleep_s=60, sleeper_pid_file=str(pid_file))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(Path(__file__).parent)]))
    proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "crash_worker.py"), str(db), "forever", "0.5"],
                            env=env, stderr=subprocess.PIPE, text=True)
    while not pid_file.is_file():
        time.sleep(0.05)
    sleeper = int(pid_file.read_text())
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    with JobQueue(db) as q:
        assert q.get(job.id).state == "queued" and q.events(job.id)[-1]["event"] == "given-back"
    assert _gone(sleeper), f"the body's process {sleeper} outlived the cancelled body"


def test_ctrl_c_at_the_workers_terminal_lets_the_running_job_finish(tmp_path):
    """A terminal's Ctrl-C signals its whole foreground process group. The job's process leads a
    session of its own, so only the worker hears it and finishes the job within its grace: the
    body killed by SIGINT mid-job cost the job an attempt."""
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        (job,) = syn.add_jobs(q, tmp_path, 1, tmp_path / "side.log", sleep_s=2)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(Path(__file__).parent)]))
    proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "crash_worker.py"), str(db), "forever", "30"],
                            env=env, stderr=subprocess.PIPE, text=True, start_new_session=True)  # as a shell's job
    with JobQueue(db) as q:
        while q.get(job.id).state != "running" or not list((tmp_path / "out").glob(".job-000.tmp-*/data.bin")):
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        done = q.get(job.id)
        assert done.state == "done" and done.attempts == 1, (done, err)
    syn.check_output(tmp_path / "out" / "job-000", 0, 4096)


def test_a_stop_signal_that_lands_while_the_main_thread_holds_the_stop_lock_still_stops(tmp_path):
    # A handler runs in the main thread between two bytecodes, here while that thread holds the
    # stop event's lock as Event.wait does: a worker that logged SIGINT and never stopped (CI).
    worker = make_worker(tmp_path / "jobs.sqlite3")
    handler_returned = threading.Event()

    def main_thread_when_the_signal_lands():
        with worker._stop._cond:
            worker.request_stop_from_signal(signal.SIGINT)
            handler_returned.set()

    threading.Thread(target=main_thread_when_the_signal_lands, daemon=True).start()
    assert handler_returned.wait(5), "the handler waits for a lock its own thread holds"
    assert worker._stop.wait(5) and worker.report.stopped_by == "SIGINT"


def chained_jobs(q, root, n, timeline, **extra):
    """n synthetic jobs job-0 .. job-(n-1) noting their start and end in `timeline`, each but the
    last staying until the next one's body has started."""
    return [q.add(syn.KIND.name, f"synthetic:{k}", {
        "name": f"job-{k}", "seed": k, "size": 4096, "out": str(root / "out" / f"job-{k}"),
        "side_log": str(root / "side.log"), "timeline": timeline, "wait_for": f"job-{k + 1}" if k < n - 1 else None,
        **extra})[0] for k in range(n)]


def running_at_once(timeline, n):
    """The most of job-0 .. job-(n-1) running at one time, from their start and end notes."""
    names = [f"job-{k}" for k in range(n)]
    ev = syn.events(timeline)
    edges = sorted([(ev[(n, "start")], 1) for n in names] + [(ev[(n, "end")], -1) for n in names])
    running, most = 0, 0
    for _, step in edges:
        running += step
        most = max(most, running)
    return most


def test_the_next_body_starts_beside_one_whose_rest_keeps_one_core_busy(tmp_path):
    db, timeline = tmp_path / "jobs.sqlite3", str(tmp_path / "timeline.txt")
    with JobQueue(db) as q:  # each stays until the next has started beside it, and a second longer: time for a third
        jobs = chained_jobs(q, tmp_path, 3, timeline, mark_one_core=True, sleep_s=1.0)
    report = make_worker(db).run("drain")
    assert report.done == 3 and report.failed == 0
    ev = syn.events(timeline)
    assert ev[("job-1", "start")] < ev[("job-0", "end")] and ev[("job-2", "start")] < ev[("job-1", "end")]
    assert running_at_once(timeline, 3) == 2  # slots=1, and one more: never three
    with JobQueue(db) as q:
        results = [q.get(job.id).result for job in jobs]
    assert results[0]["beside_mb"] is None  # it started alone
    assert all(r["beside_mb"] > 5 for r in results[1:])  # told the memory of the Python body beside it
    for job in jobs:  # the worker's note is not committed with the output
        assert not (tmp_path / "out" / job.payload["name"] / ".job-one-core").exists()
        syn.check_output(tmp_path / "out" / job.payload["name"], job.payload["seed"], 4096)


@pytest.mark.parametrize("overlap, mark", [(False, True), (True, False)], ids=["overlap-off", "no-mark"])
def test_bodies_run_one_at_a_time_without_the_mark_or_with_overlap_off(tmp_path, overlap, mark):
    db, timeline = tmp_path / "jobs.sqlite3", str(tmp_path / "timeline.txt")
    with JobQueue(db) as q:  # the first waits 1.5 s for the second to start beside it, in vain
        chained_jobs(q, tmp_path, 2, timeline, mark_one_core=mark, wait_s=1.5)
    report = make_worker(db, config=WorkerConfig(lease_s=5, poll_s=0.05, stop_grace_s=5, overlap=overlap)).run("drain")
    assert report.done == 2
    assert running_at_once(timeline, 2) == 1


def test_corrupt_stacks_go_dead_with_their_reason_while_other_jobs_finish(tmp_path):
    from capture.stack import StackWriter
    from rig.jobs.pipeline import KINDS, enqueue_stack

    def stack(name, shots):
        header = {"stack_id": name, "plant_id": "plant1", "plan": {"name": "p", "params": {}, "shots": [{"index": k} for k in range(shots)]}}
        w = StackWriter.create(tmp_path / name, header)
        for k in range(shots):
            w.add_image(k, np.zeros((8, 8, 3), np.uint8), {"world_T_cam": np.eye(4).tolist()})
        w.mark_complete()
        return tmp_path / name

    db = tmp_path / "jobs.sqlite3"
    garbled, holed = stack("garbled", 1), stack("holed", 2)
    with JobQueue(db) as q:
        bad_manifest, _ = enqueue_stack(q, garbled)
        missing, _ = enqueue_stack(q, holed)
        good = syn.add_jobs(q, tmp_path, 2, tmp_path / "side.log")
    (garbled / "manifest.json").write_text("{ not json")
    (holed / "images" / "0001.png").unlink()
    worker = Worker(db, LocalExecutor(), {**KINDS, syn.KIND.name: syn.KIND}, FAST)
    report = worker.run("drain")
    assert report.dead == 2 and report.done == 2
    with JobQueue(db) as q:
        dead = q.get(bad_manifest.id)
        assert dead.state == "dead" and dead.attempts == 1
        assert dead.last_error.startswith(f"corrupt stack: {garbled}/manifest.json: cannot read manifest")
        dead = q.get(missing.id)
        assert dead.last_error == f"corrupt stack {holed}: images missing: images/0001.png"
        assert [q.get(j.id).state for j in good] == ["done", "done"]
    assert not (garbled / "reconstruction").exists() and list(garbled.glob(".reconstruction.*")) == []


def test_one_body_at_a_time_by_default(tmp_path):
    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        syn.add_jobs(q, tmp_path, 3, tmp_path / "side.log", sleep_s=0.2, attempt_counter=str(tmp_path / "bodies.log"))
    report = make_worker(db).run("drain")
    assert report.done == 3
    # each body appends 'x' when it starts; outputs were committed one after another, and every
    # body ran exactly once: three starts, three commits in job order
    assert (tmp_path / "bodies.log").read_text() == "xxx"
    assert (tmp_path / "side.log").read_text().split() == ["job-000", "job-001", "job-002"]
    with JobQueue(db) as q:
        events = [(e["at"], e["event"], j.id) for j in q.list() for e in q.events(j.id) if e["event"] in ("claimed", "done")]
    order = [ev for _, ev, _ in sorted(events)]
    assert order == ["claimed", "done"] * 3  # never two claimed before a done


def test_rig_worker_once_cli(tmp_path):
    from capture.stack import StackWriter

    w = StackWriter.create(tmp_path / "s1", {"stack_id": "s1", "plant_id": "p1", "plan": {"name": "p", "params": {}, "shots": [{"index": 0}]}})
    w.add_image(0, np.zeros((8, 8, 3), np.uint8), {"world_T_cam": np.eye(4).tolist()})
    w.mark_complete()
    env = dict(os.environ, PYTHONPATH=str(REPO), RIG_DATA_DIR=str(tmp_path / "data"))
    run = lambda *a: subprocess.run([sys.executable, "-m", "rig.cli", *a], env=env, capture_output=True, text=True, timeout=300)
    assert run("queue", "add", str(tmp_path / "s1")).returncode == 0
    (tmp_path / "s1" / "images" / "0000.png").unlink()
    r = run("worker", "--once", "--json")
    assert r.returncode == 3, r.stderr  # done, but partial: the job went dead
    dead = f"job 1 dead: corrupt stack {tmp_path / 's1'}: images missing: images/0000.png"
    assert json.loads(r.stdout) == {"done": 0, "failed": 0, "dead": 1, "given_back": 0, "lost": 0, "problems": [dead],
                                    "stopped_by": None}
    assert "rig: partial: worker: 1 jobs did not complete" in r.stderr and f"  {dead}" in r.stderr
    shown = json.loads(run("queue", "show", "1", "--json").stdout)
    assert shown["state"] == "dead" and shown["last_error"].endswith("images missing: images/0000.png")
    assert json.loads(run("worker", "--once", "--json").stdout)["dead"] == 0  # nothing left: --once returns at once


def test_a_stack_deleted_or_moved_after_queuing_goes_dead_and_is_not_made_again(tmp_path):
    """The output of a stack job is inside its stack: a stack folder deleted or moved away before
    the worker reaches it is named as gone, and no empty folder is left at its old path (where
    it would also stop the stack being moved back)."""
    import shutil

    from capture.stack import StackWriter
    from rig.jobs.pipeline import KINDS, enqueue_stack

    db = tmp_path / "jobs.sqlite3"
    with JobQueue(db) as q:
        jobs = {}
        for name in ("deleted", "moved"):
            w = StackWriter.create(tmp_path / name, {"stack_id": name, "plant_id": "plant1",
                                                     "plan": {"name": "p", "params": {}, "shots": [{"index": 0}]}})
            w.add_image(0, np.zeros((8, 8, 3), np.uint8), {"world_T_cam": np.eye(4).tolist()})
            w.mark_complete()
            jobs[name], _ = enqueue_stack(q, tmp_path / name)
    shutil.rmtree(tmp_path / "deleted")
    os.rename(tmp_path / "moved", tmp_path / "elsewhere")
    report = Worker(db, LocalExecutor(), KINDS, FAST).run("drain")
    assert report.dead == 2 and report.done == 0
    with JobQueue(db) as q:
        for name, job in jobs.items():
            dead = q.get(job.id)
            assert dead.state == "dead" and dead.attempts == 1
            assert dead.last_error == (f"{tmp_path / name}: the folder its output goes into is gone (deleted or moved?); "
                                       "nothing was written")
    assert not (tmp_path / "deleted").exists() and not (tmp_path / "moved").exists()
    assert sorted(p.name for p in (tmp_path / "elsewhere").iterdir()) == ["COMPLETE", "images", "manifest.json"]


def test_a_database_locked_by_another_process_does_not_cost_the_running_job(tmp_path, monkeypatch):
    """Beside a body in its one-core part the worker looks for a next job; a claim that found the
    database locked longer than the busy timeout (another process's long write) ended the
    worker's run, and the running job was given back, its work thrown away."""
    import sqlite3

    from rig.jobs import db as jobs_db

    monkeypatch.setattr(jobs_db, "BUSY_TIMEOUT_MS", 200)
    db, timeline = tmp_path / "jobs.sqlite3", str(tmp_path / "timeline.txt")
    with JobQueue(db) as q:
        (job,) = syn.add_jobs(q, tmp_path, 1, tmp_path / "side.log", mark_one_core=True, sleep_s=3.0, timeline=timeline)
    worker = make_worker(db)
    reports = []
    thread = threading.Thread(target=lambda: reports.append(worker.run("drain")))
    thread.start()
    deadline = time.monotonic() + 60
    while ("job-000", "start") not in syn.events(timeline) and time.monotonic() < deadline:
        time.sleep(0.02)
    other = sqlite3.connect(db, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")  # held for 1.5 s: several of the worker's claims time out
    time.sleep(1.5)
    other.execute("COMMIT")
    other.close()
    thread.join(60)
    (report,) = reports
    assert report.done == 1 and report.given_back == 0
    with JobQueue(db) as q:
        done = q.get(job.id)
    assert done.state == "done" and done.attempts == 1
    syn.check_output(tmp_path / "out" / "job-000", 0, 4096)


def test_a_worker_killed_mid_job_leaves_none_of_its_bodys_processes(tmp_path):
    """SIGKILL of the worker (the OOM killer, `kill -9`, a watchdog outside systemd): its job's
    process dies with it (PR_SET_PDEATHSIG), but the processes that body had started (the
    reconstruction's forkserver and pool workers) stayed under init for good, holding their
    memory; a pool worker waits on a pipe whose other end it holds itself."""
    db, pid_file = tmp_path / "jobs.sqlite3", tmp_path / "sleeper.pid"
    with JobQueue(db) as q:
        syn.add_jobs(q, tmp_path, 1, tmp_path / "side.log", sleep_s=60, sleeper_pid_file=str(pid_file))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(Path(__file__).parent)]))
    proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "crash_worker.py"), str(db), "forever", "0.5"],
                            env=env, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not pid_file.is_file() and time.monotonic() < deadline:
        time.sleep(0.05)
    sleeper = int(pid_file.read_text())
    proc.kill()
    proc.wait(10)
    gone = _gone(sleeper)
    if not gone:
        os.kill(sleeper, signal.SIGKILL)
    assert gone, f"the body's process {sleeper} outlived the killed worker"
