"""`python -m rig.jobs.child`: one job body in a process of its own, started by the local executor.

The request (body reference, payload, work directory, the worker's pid and sys.path) arrives as
JSON on stdin and the `Outcome` leaves as JSON on stdout; the body's own output goes to stderr. The
process asks the kernel to kill it when the worker dies (PR_SET_PDEATHSIG), so a worker killed
mid-job leaves no orphan reconstruction behind to compete with the next attempt; and a sentinel
forked first kills the process group once this process has ended, so that what the body started
(a reconstruction's forkserver and pool workers, which init would inherit) ends with it too.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    _prctl_deathsig(signal.SIGKILL)
    if os.getppid() != parent_pid:  # the worker died before the request was read
        os._exit(1)


def _prctl_deathsig(sig: int) -> bool:
    """Ask for `sig` when the parent ends; False where the kernel has no such request (not Linux)."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0) == 0
    except (OSError, AttributeError):  # not Linux: the lease fencing still keeps the result safe
        return False


def _end_group_after_me() -> None:
    """Fork a sentinel that SIGKILLs this process group (the session the local executor started
    the body in) once this process has ended, however it ended. This process dies with the worker
    (PR_SET_PDEATHSIG), but the processes the body started would outlive it under init: a pool
    worker waits on a pipe whose other end it holds itself. The sentinel holds none of the
    pipes to the worker, ignores SIGTERM and SIGINT, and keeps the group's id from being reused
    while it waits."""
    me = os.getpid()
    if os.getpgrp() != me:  # not leading a group of its own (run by hand): not ours to end
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR1})
    if os.fork() != 0:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGUSR1})
        return
    if not _prctl_deathsig(signal.SIGUSR1):  # it would never hear of the end: no sentinel
        os._exit(0)
    try:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
        devnull = os.open(os.devnull, os.O_RDWR)
        os.dup2(devnull, 0)
        os.dup2(devnull, 1)
        os.closerange(3, 1 << 16)
        if os.getppid() == me:  # else this process has already ended
            signal.sigwait({signal.SIGUSR1})
    finally:
        os.killpg(me, signal.SIGKILL)  # the sentinel too
        os._exit(0)


def main() -> int:
    request = json.loads(sys.stdin.read())
    _die_with_parent(int(request["parent_pid"]))
    _end_group_after_me()
    for entry in request.get("sys_path", []):
        if entry not in sys.path:
            sys.path.append(entry)
    logging.basicConfig(level=request.get("log_level", logging.INFO), stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # anything the body prints goes to the log, not into the outcome
    from rig.jobs.body import run_body

    outcome = run_body(request["ref"], request["payload"], request["work_dir"])
    out.write(json.dumps(outcome.to_json()))
    out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
