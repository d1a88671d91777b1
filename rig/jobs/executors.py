"""Where job bodies run: `LocalExecutor` (a child process per job on this board) or
`DaskExecutor` (a Dask distributed cluster on the greenhouse network, `dask://HOST:PORT`).

Both only run the body into the attempt's work directory; the worker keeps the lease, decides the
outcome and commits the output itself, so the queue's semantics (lease, retries, idempotent
results) are the same whichever runs the body. With Dask the stack and the work directory must be
reached by the same path on the cluster's machines (a shared mount).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Protocol

import psutil

from rig.core.procfs import proc_field_bytes
from rig.jobs.body import Outcome
from rig.jobs.errors import JobsError

logger = logging.getLogger(__name__)


class Running(Protocol):
    """A body in flight."""

    def wait(self, timeout_s: float) -> Outcome | None:
        """The outcome once the body has ended, None while it still runs after `timeout_s`."""
        ...

    def cancel(self) -> None:
        """Stop the body (its partial work directory is discarded by the worker)."""
        ...

    def resident_mb(self) -> float | None:
        """The memory the body holds on this board, MB (its process's peak so far and its child
        processes' resident sets now); None when it runs elsewhere or has ended."""
        ...


class Executor(Protocol):
    name: str

    def submit(self, ref: str, payload: dict[str, Any], work_dir: Path) -> Running: ...

    def close(self) -> None: ...


class _ChildRun:
    def __init__(self, proc: subprocess.Popen[bytes]):
        self.proc = proc
        self.outcome: Outcome | None = None

    def wait(self, timeout_s: float) -> Outcome | None:
        if self.outcome is not None:
            return self.outcome
        try:
            code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None
        self._signal_group(signal.SIGKILL)  # at once after the reap: what a crashed body left running
        text = ""
        if self.proc.stdout is not None:
            with self.proc.stdout:
                text = self.proc.stdout.read().decode(errors="replace")
        if code == 0 and text:
            self.outcome = Outcome.from_json(json.loads(text))
        elif code < 0:
            self.outcome = Outcome(False, error=f"job process killed by {signal.Signals(-code).name}")
        else:
            self.outcome = Outcome(False, error=f"job process exited with status {code} without an outcome")
        return self.outcome

    def resident_mb(self) -> float | None:
        try:
            body = psutil.Process(self.proc.pid)
            held = proc_field_bytes(self.proc.pid, "status", "VmHWM") or body.memory_info().rss
            children = body.children(recursive=True)
        except psutil.Error:  # ended (or not ours to read): it holds nothing here any more
            return None
        for child in children:  # the reconstruction's workers, forkserver and plot process
            try:
                held += child.memory_info().rss
            except psutil.Error:  # ended since it was listed
                pass
        return held / 2**20

    def cancel(self) -> None:
        """Stop the body and every process it started: its process group (the reconstruction's
        forkserver and pool workers would otherwise outlive it, holding their memory)."""
        if self.outcome is None:  # not reaped by `wait` yet (which swept the group then)
            if self.proc.poll() is None:
                self._signal_group(signal.SIGTERM)
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
            self._signal_group(signal.SIGKILL)
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def _signal_group(self, sig: signal.Signals) -> None:
        """Signal the body's process group. Called only while the body lives or right after it was
        reaped, never later: once its group is empty, its id may be taken by a new session."""
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):  # the group has ended
            pass


class LocalExecutor:
    """Each body in a fresh `python -m rig.jobs.child` process: a crash in native code (OpenCV,
    GTSAM) fails one attempt instead of the worker, and the worker stays responsive to its
    watchdog and to SIGTERM while a reconstruction runs. The child inherits the worker's low
    CPU and I/O priority. It leads a session of its own, so that a Ctrl-C at the worker's
    terminal reaches only the worker (which finishes or gives back the job, as for SIGTERM)
    instead of killing the body mid-job and costing the job an attempt, and so that a cancel can
    stop the processes the body started with it."""

    name = "local"

    def submit(self, ref: str, payload: dict[str, Any], work_dir: Path) -> Running:
        request = {"ref": ref, "payload": payload, "work_dir": str(work_dir), "parent_pid": os.getpid(),
                   "sys_path": [p for p in sys.path if p], "log_level": logging.getLogger().getEffectiveLevel()}
        proc = subprocess.Popen([sys.executable, "-m", "rig.jobs.child"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, close_fds=True, start_new_session=True)
        with proc.stdin:  # type: ignore[union-attr]  (stdin=PIPE always sets it)
            proc.stdin.write(json.dumps(request).encode())  # type: ignore[union-attr]
        return _ChildRun(proc)

    def close(self) -> None:
        pass


class _DaskRun:
    def __init__(self, future: Any):
        self.future = future

    def wait(self, timeout_s: float) -> Outcome | None:
        deadline = time.monotonic() + timeout_s
        while not self.future.done():
            if time.monotonic() >= deadline:
                return None
            time.sleep(min(0.05, timeout_s))
        if self.future.status == "finished":
            return self.future.result()
        try:
            exc = self.future.exception()
        except Exception as e:  # noqa: BLE001 - a cancelled or lost future: report what Dask says
            exc = e
        return Outcome(False, error=f"dask task {self.future.key} {self.future.status}: {type(exc).__name__}: {exc}")

    def cancel(self) -> None:
        self.future.cancel()

    def resident_mb(self) -> float | None:
        return None  # the cluster's memory, not this board's


class DaskExecutor:
    """Bodies submitted to the Dask scheduler at `address` (tcp://HOST:PORT), one task per attempt
    (`pure=False`: a retry is a new task, never a cached result)."""

    name = "dask"

    def __init__(self, address: str, timeout_s: float = 30.0):
        try:
            from distributed import Client
        except ImportError:
            raise JobsError("--executor dask:// needs the 'dask' extra: pip install 'rig[dask]'") from None
        try:
            self.client = Client(address, timeout=timeout_s, set_as_default=False)
        except OSError as exc:
            raise JobsError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        self.address = address

    def submit(self, ref: str, payload: dict[str, Any], work_dir: Path) -> Running:
        from rig.jobs.body import run_body

        key = f"rig-{work_dir.name.lstrip('.')}"
        return _DaskRun(self.client.submit(run_body, ref, payload, str(work_dir), pure=False, key=key, retries=0))

    def close(self) -> None:
        self.client.close()


def make_executor(spec: str) -> Executor:
    """`local` or `dask://HOST:PORT` (also tcp://HOST:PORT) as an executor."""
    if spec == "local":
        return LocalExecutor()
    for prefix in ("dask://", "tcp://"):
        if spec.startswith(prefix):
            return DaskExecutor("tcp://" + spec[len(prefix):])
    raise JobsError(f"--executor {spec!r}: expected 'local' or 'dask://HOST:PORT'")
