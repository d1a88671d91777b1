"""Worker processes of the reconstruction (only multiprocessing here: cheap to import).

Children are forked from a "forkserver": a clean server process, never from the caller, whose
OpenCV / TBB thread pools would deadlock a forked child. The server imports `PRELOAD` once and
every worker is forked from it ready to run. `start_forkserver()` launches it without waiting;
a command line calls it before its own imports, so the server's imports and the caller's run on
both cores at once (bench/RESULTS.md).

`WorkerPool` is one pool for a sequence of parallel stages (`map`, in the calling process when
`workers <= 1`), for tasks scheduled one by one as their inputs become ready (`run` and
`completed`, likewise), and for background jobs (`submit`, in the calling process when
`workers == 0`).
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from multiprocessing import forkserver

logger = logging.getLogger(__name__)

PRELOAD = ["reconstruct.store_tasks"]


def start_forkserver() -> None:
    """Start the forkserver (preloading `PRELOAD`) now, without waiting for its imports.
    Idempotent; a no-op where the platform has no forkserver."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    if threading.current_thread() is not threading.main_thread():  # signal dispositions are the main thread's
        forkserver.ensure_running()
        return
    # The server inherits an ignored Ctrl-C, so that its imports run as its loop then does (a
    # Ctrl-C in the first seconds printed the interrupted import's traceback; the command's own
    # process reports the interrupt). Its workers take the default handler back (`_start_worker`).
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)


def _start_worker(initializer: Callable | None, initargs: tuple) -> None:
    """A pool worker's start: Ctrl-C raises KeyboardInterrupt again (the forkserver it was forked
    from ignores it), then the pool's own initializer."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if initializer is not None:
        initializer(*initargs)


class WorkerPool:
    """A lazily started process pool of `workers` processes, each set up by `initializer(*initargs)`.

    Use as a context manager; `close()` shuts the processes down (their memory goes back to the
    system). `map` keeps the order of its arguments.
    """

    def __init__(self, workers: int, initializer: Callable | None = None, initargs: tuple = ()):
        self.workers = workers
        self._initializer, self._initargs = initializer, initargs
        self._executor: ProcessPoolExecutor | None = None

    def _pool(self) -> ProcessPoolExecutor:
        if self._executor is None:
            start_forkserver()
            ctx = multiprocessing.get_context("forkserver")
            self._executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_start_worker,
                                                 initargs=(self._initializer, self._initargs))
        return self._executor

    def map(self, fn: Callable, args: Sequence[tuple], on_done: Callable[[int], None] | None = None) -> list:
        """[fn(*a) for a in args], spread over the workers when there are more than one of each;
        `on_done(k)` is called as the first k results are in."""
        if self.workers <= 1 or len(args) <= 1:
            results = (fn(*a) for a in args)
        else:
            # small chunks: the pool's tail is one chunk, and a task (an image's SIFT, ~0.1 s; a
            # pair's RANSAC, ~0.02 s) costs far more than its round trip (~0.5 ms)
            chunk = max(1, len(args) // (32 * self.workers))
            results = self._pool().map(fn, *zip(*args), chunksize=chunk)
        out = []
        for r in results:
            out.append(r)
            if on_done is not None:
                on_done(len(out))
        return out

    def submit(self, fn: Callable, *args) -> Future:
        """fn(*args) in a worker process (with workers = 0: in this process, done on return)."""
        return self._pool().submit(fn, *args) if self.workers >= 1 else _done_here(fn, *args)

    def run(self, fn: Callable, *args) -> Future:
        """fn(*args) in a worker when there are more than one, else in this process (done on return)."""
        return self._pool().submit(fn, *args) if self.workers > 1 else _done_here(fn, *args)

    @staticmethod
    def completed(futures: Sequence[Future]) -> list[Future]:
        """The futures of `futures` that are done, after waiting for at least one (all when none is pending)."""
        if not futures:
            return []
        done, _ = wait(futures, return_when=FIRST_COMPLETED)
        return [f for f in futures if f in done]

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _done_here(fn: Callable, *args) -> Future:
    """fn(*args) run in this process, as a finished future: its exception is raised by
    `result()`, as from a worker."""
    future: Future = Future()
    try:
        future.set_result(fn(*args))
    except Exception as exc:  # handed to the caller through the future, as a pool would
        future.set_exception(exc)
    return future
