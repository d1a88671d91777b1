"""`rig worker` as a service: low CPU and I/O priority, signals, the executor and the job kinds.

The worker lowers its own priority before anything else (nice 10 unless told, idle I/O class) so
a reconstruction never slows a capture on the same board; SIGTERM (systemd's stop) and SIGINT ask
it to stop: running bodies may finish within the grace period, then go back to the queue.
"""

from __future__ import annotations

import logging
import os
import signal
from pathlib import Path

from rig.jobs.executors import make_executor
from rig.jobs.pipeline import KINDS
from rig.jobs.worker import Mode, Worker, WorkerConfig, WorkerReport

logger = logging.getLogger(__name__)


def lower_priority(nice: int) -> None:
    """Raise this process's niceness to at least `nice` and put its I/O in the idle class (psutil)."""
    current = os.nice(0)
    if nice > current:
        os.nice(nice - current)
    try:
        import psutil

        psutil.Process().ionice(psutil.IOPRIO_CLASS_IDLE)
    except (ImportError, AttributeError, OSError) as exc:  # not Linux, or no permission: CPU niceness still holds
        logger.info("I/O priority unchanged: %s", exc)


def serve(db: Path, executor: str = "local", mode: Mode = "forever", config: WorkerConfig = WorkerConfig(),
          nice: int = 10) -> WorkerReport:
    """Run a worker on the jobs database `db` until stopped, one job, or drained."""
    lower_priority(nice)
    ex = make_executor(executor)
    worker = Worker(db, ex, KINDS, config)
    previous = {sig: signal.signal(sig, lambda signum, _frame: worker.request_stop_from_signal(signum))
                for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        logger.info("worker %s on %s: %s executor, %d slot(s), mode %s", config.owner, db, ex.name, config.slots, mode)
        return worker.run(mode)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        ex.close()

