"""A worker process for the tests: `crash_worker.py DB MODE [STOP_GRACE_S]` runs the synthetic
kind on the local executor (SIGTERM and SIGINT stop it cleanly)."""

import logging
import signal
import sys

import jobs_synthetic as syn
from rig.jobs.executors import LocalExecutor
from rig.jobs.queue import JobQueue, QueuePolicy
from rig.jobs.worker import Worker, WorkerConfig


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(process)d %(levelname)s %(name)s: %(message)s")
    db, mode = sys.argv[1], sys.argv[2]
    grace = float(sys.argv[3]) if len(sys.argv) > 3 else 5.0
    queue = JobQueue(db, QueuePolicy(max_attempts=10, backoff_base_s=0.0))
    worker = Worker(db, LocalExecutor(), {syn.KIND.name: syn.KIND},
                    WorkerConfig(lease_s=3.0, poll_s=0.05, stop_grace_s=grace), queue=queue)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, _frame: worker.request_stop_from_signal(signum))
    worker.run(mode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
