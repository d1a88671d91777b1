"""The worker pool: order of map results, background jobs, in-process fallbacks."""

import math
import os

import pytest

from reconstruct.workers import WorkerPool


def _pid_and_square(x):
    return os.getpid(), x * x


def _fail(message):
    raise ValueError(message)


def test_map_keeps_order_in_worker_processes():
    with WorkerPool(2) as pool:
        out = pool.map(_pid_and_square, [(k,) for k in range(40)])
        assert [sq for _, sq in out] == [k * k for k in range(40)]
        assert all(pid != os.getpid() for pid, _ in out)
        # the same processes serve the next stage: no new worker is started
        first = {pid for pid, _ in out}
        again = {pid for pid, _ in pool.map(_pid_and_square, [(k,) for k in range(40)])}
        assert len(first | again) <= 2
        assert pool.submit(math.sqrt, 16.0).result() == 4.0


def test_one_worker_maps_in_this_process_and_zero_submits_here():
    pool = WorkerPool(1)
    assert {pid for pid, _ in pool.map(_pid_and_square, [(1,), (2,), (3,)])} == {os.getpid()}
    pool.close()
    here = WorkerPool(0)
    assert here.submit(_pid_and_square, 3).result() == (os.getpid(), 9)
    with pytest.raises(ValueError, match="bad input"):
        here.submit(_fail, "bad input").result()


def test_a_worker_error_reaches_the_caller():
    with WorkerPool(2) as pool:
        with pytest.raises(ValueError, match="from a worker"):
            pool.submit(_fail, "from a worker").result()


def _sigint_and_ppid():
    import signal

    return signal.getsignal(signal.SIGINT) is signal.default_int_handler, os.getppid()


PROBE_SCRIPT = """
import reconstruct.workers as workers
from reconstruct.workers import WorkerPool, start_forkserver
import test_workers
workers.PRELOAD = ["sigint_probe"] + workers.PRELOAD
start_forkserver()
with WorkerPool(2) as pool:
    print(pool.submit(test_workers._sigint_and_ppid).result()[0])
"""


def test_the_forkserver_imports_with_ctrl_c_ignored_and_its_workers_raise_it(tmp_path):
    """A Ctrl-C in the first seconds of `rig reconstruct` reached the forkserver in its imports,
    which printed the interrupted import's traceback: the server now starts with SIGINT ignored
    (as its loop runs once the imports are done), and each worker takes Python's KeyboardInterrupt
    handler back. A fresh interpreter, so that this test's forkserver is the one started here."""
    import subprocess
    import sys
    from pathlib import Path

    probe = tmp_path / "probe.txt"
    here = Path(__file__).resolve().parent
    env = dict(os.environ, RIG_SIGINT_PROBE=str(probe),
               PYTHONPATH=os.pathsep.join([str(here.parents[1]), str(here)]))
    out = subprocess.run([sys.executable, "-c", PROBE_SCRIPT], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert probe.read_text() == "ignored", "the forkserver's imports run with Ctrl-C raising KeyboardInterrupt"
    assert out.stdout.strip() == "True", "a worker does not raise KeyboardInterrupt on Ctrl-C"


def test_an_import_interrupted_by_ctrl_c_is_an_interrupt_for_the_command_line():
    from rig.cli.root import _caused_by_interrupt

    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as inner:
            raise ImportError("initialization failed") from inner  # as pybind11's module init reports it
    except ImportError as exc:
        assert _caused_by_interrupt(exc)
    assert not _caused_by_interrupt(ImportError("no module named x"))
