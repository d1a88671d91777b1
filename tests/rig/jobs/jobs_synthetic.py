"""Synthetic job kinds for the queue and worker tests: real bodies that write an output directory.

`write_output` derives `size` pseudo-random bytes from the job's seed, writes them and their
SHA-256 (a reader can tell a half-written output), optionally pausing between the two files so
that kills land mid-job, and can be told to fail (`fail_until_attempt`, `permanent`, `enospc`).
For the overlap tests it notes its start and end in a `timeline` file, can mark that its rest
keeps one core busy (`mark_one_core`), stay until another job's body has started (`wait_for`), and
start a process of its own (`sleeper_pid_file`).
`log_completion` (the kind's on_commit) appends the job's name to a side log with one O_APPEND
write, so the test can count how often each job was committed.
"""

from __future__ import annotations

import errno
import hashlib
import os
import random
import subprocess
import time
from pathlib import Path

from rig.core.atomic import atomic_write_bytes, atomic_write_text
from rig.jobs.body import BESIDE_MB, mark_one_core
from rig.jobs.errors import PermanentJobError
from rig.jobs.worker import JobKind

KIND = JobKind("synthetic", "jobs_synthetic:write_output", "jobs_synthetic:log_completion")


def expected_digest(seed: int, size: int) -> str:
    return hashlib.sha256(random.Random(seed).randbytes(size)).hexdigest()


def write_output(payload: dict, work_dir: Path) -> dict:
    if payload.get("permanent"):
        raise PermanentJobError(f"job {payload['name']}: payload marked corrupt")
    counter = payload.get("attempt_counter")
    if counter:  # count attempts in a file of our own, to fail the first ones
        fd = os.open(counter, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.write(fd, b"x")
        os.close(fd)
        if os.path.getsize(counter) < payload.get("fail_until_attempt", 0):
            raise OSError(errno.EIO, f"simulated I/O error on attempt {os.path.getsize(counter)}")
    if payload.get("enospc"):
        raise OSError(errno.ENOSPC, "No space left on device (simulated)")
    timeline = payload.get("timeline")
    if timeline:
        note(timeline, payload["name"], "start")
    sleeper = payload.get("sleeper_pid_file")
    if sleeper:  # a process of the body's own, as a reconstruction starts its pool
        atomic_write_text(Path(sleeper), str(subprocess.Popen(["sleep", "120"]).pid))
    data = random.Random(payload["seed"]).randbytes(payload["size"])
    atomic_write_bytes(work_dir / "data.bin", data)
    if payload.get("mark_one_core"):
        mark_one_core(work_dir)
    waited_for = payload.get("wait_for")
    if waited_for:  # stay until that job's body has started (or give up), then a little longer
        deadline = time.monotonic() + payload.get("wait_s", 60.0)
        while time.monotonic() < deadline and (waited_for, "start") not in events(timeline):
            time.sleep(0.02)
    time.sleep(payload.get("sleep_s", 0.0))
    digest = hashlib.sha256(data).hexdigest()
    atomic_write_text(work_dir / "sha256.txt", digest + "\n")
    result = {"sha256": digest, "name": payload["name"]}
    if timeline:  # the overlap tests: when it ran, and beside how much memory
        note(timeline, payload["name"], "end")
        result["beside_mb"] = payload.get(BESIDE_MB)
    return result


def note(timeline: str, name: str, event: str) -> None:
    """Append `name event wall-clock time` to the timeline file with one O_APPEND write."""
    fd = os.open(timeline, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, f"{name} {event} {time.time():.6f}\n".encode())
    finally:
        os.close(fd)


def events(timeline: str) -> dict[tuple[str, str], float]:
    """The timeline's (name, event) -> time."""
    try:
        lines = Path(timeline).read_text().splitlines()
    except FileNotFoundError:
        return {}
    return {(name, event): float(t) for name, event, t in (line.split() for line in lines)}


def log_completion(payload: dict, final: Path, recovered: bool) -> None:
    log = Path(payload["side_log"])
    line = f"{payload['name']}\n"
    if recovered and log.exists() and line in log.read_text().splitlines(keepends=True):
        return  # the earlier attempt committed and logged, then died before marking the job done
    fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line.encode())
        os.fsync(fd)
    finally:
        os.close(fd)


def add_jobs(queue, root: Path, n: int, side_log: Path, **extra) -> list:
    """Queue n synthetic jobs whose outputs go to root/out/job-K."""
    jobs = []
    for k in range(n):
        payload = {"name": f"job-{k:03d}", "seed": k, "size": 4096 + 97 * k, "out": str(root / "out" / f"job-{k:03d}"),
                   "side_log": str(side_log), **extra}
        jobs.append(queue.add(KIND.name, f"synthetic:{k}", payload)[0])
    return jobs


def check_output(out: Path, seed: int, size: int) -> None:
    data = (out / "data.bin").read_bytes()
    assert len(data) == size
    assert hashlib.sha256(data).hexdigest() == expected_digest(seed, size)
    assert (out / "sha256.txt").read_text().strip() == expected_digest(seed, size)
    assert (out / ".job.json").is_file()
