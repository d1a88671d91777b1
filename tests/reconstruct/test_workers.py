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
