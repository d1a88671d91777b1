"""The worker with `--executor dask://`: the same jobs through a Dask LocalCluster give the same
outputs as through the local executor, with the queue's retries and dead state unchanged."""

import filecmp
from dataclasses import replace
from pathlib import Path

import pytest

import jobs_synthetic as syn
from rig.jobs.executors import DaskExecutor, LocalExecutor, make_executor
from rig.jobs.queue import JobQueue, QueuePolicy
from rig.jobs.worker import Worker, WorkerConfig

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c:
        yield c


def run_jobs(root: Path, executor) -> dict:
    db = root / "jobs.sqlite3"
    with JobQueue(db, QueuePolicy(max_attempts=2, backoff_base_s=0.0)) as q:
        jobs = syn.add_jobs(q, root, 6, root / "side.log")
        q.add("synthetic", "corrupt", {"name": "corrupt", "seed": 1, "size": 10, "permanent": True,
                                        "out": str(root / "out" / "corrupt"), "side_log": str(root / "side.log")})
        q.add("synthetic", "enospc", {"name": "enospc", "seed": 1, "size": 10, "enospc": True,
                                       "out": str(root / "out" / "enospc"), "side_log": str(root / "side.log")})
    worker = Worker(db, executor, {syn.KIND.name: syn.KIND}, WorkerConfig(lease_s=10, poll_s=0.05, slots=2),
                    queue=JobQueue(db, QueuePolicy(backoff_base_s=0.0)))
    report = worker.run("drain")
    executor.close()
    with JobQueue(db) as q:
        rows = {j.key: (j.state, j.attempts, j.result, j.last_error) for j in q.list()}
    return {"report": report, "rows": rows, "jobs": jobs}


def problems_by_job(report) -> dict[str, list[str]]:
    """A report's problem lines grouped by job id, each job's lines in their order."""
    grouped: dict[str, list[str]] = {}
    for line in report.problems:
        grouped.setdefault(line.split()[1], []).append(line)
    return grouped


def test_dask_gives_the_local_executors_results(tmp_path, cluster):
    local = run_jobs(tmp_path / "local", LocalExecutor())
    dask = run_jobs(tmp_path / "dask", make_executor(cluster.scheduler_address.replace("tcp://", "dask://")))
    # Two slots finish their jobs in either order, so the problem lines are compared job by job,
    # each job's lines in the order they happened.
    assert replace(local["report"], problems=[]) == replace(dask["report"], problems=[])
    assert problems_by_job(local["report"]) == problems_by_job(dask["report"])
    assert problems_by_job(dask["report"]) == {
        "7": ["job 7 dead: job corrupt: payload marked corrupt"],
        "8": ["job 8 failed (attempt 1 of 2, retried later): OSError: [Errno 28] No space left on device (simulated)",
              "job 8 dead: OSError: [Errno 28] No space left on device (simulated) (2 of 2 attempts used)"]}
    assert local["report"].done == 6 and local["report"].dead == 2
    assert local["rows"] == dask["rows"]
    assert dask["rows"]["corrupt"][0] == "dead" and dask["rows"]["corrupt"][3] == "job corrupt: payload marked corrupt"
    assert dask["rows"]["enospc"][:2] == ("dead", 2) and "No space left on device" in dask["rows"]["enospc"][3]
    for job in dask["jobs"]:
        name = Path(job.payload["out"]).name
        a, b = tmp_path / "local" / "out" / name, tmp_path / "dask" / "out" / name
        syn.check_output(b, job.payload["seed"], job.payload["size"])
        assert filecmp.cmp(a / "data.bin", b / "data.bin", shallow=False)
        assert filecmp.cmp(a / "sha256.txt", b / "sha256.txt", shallow=False)
    assert sorted((tmp_path / "dask" / "side.log").read_text().split()) == [f"job-{k:03d}" for k in range(6)]


def test_an_unreachable_scheduler_is_one_clear_error():
    from rig.jobs.errors import JobsError

    with pytest.raises(JobsError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        DaskExecutor("tcp://127.0.0.1:9", timeout_s=1.0)
    with pytest.raises(JobsError, match="expected 'local' or 'dask://HOST:PORT'"):
        make_executor("ssh://board")
