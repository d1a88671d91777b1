"""The stack job's adapter to the reconstruction: what a queued stack is reconstructed with, the
memory budget of a job started beside another, and the mark of its one-core stages."""

import numpy as np
import pytest

from capture.stack import StackWriter
from reconstruct.feature_store import StoreConfig
from rig.jobs import pipeline
from rig.jobs.body import BESIDE_MB, marked_one_core
from rig.jobs.queue import JobQueue


def complete_stack(path):
    header = {"stack_id": path.name, "plant_id": "plant1", "plan": {"name": "p", "params": {}, "shots": [{"index": 0}]}}
    writer = StackWriter.create(path, header)
    writer.add_image(0, np.zeros((8, 8, 3), np.uint8), {"world_T_cam": np.eye(4).tolist()})
    writer.mark_complete()
    return path


@pytest.fixture
def engine(monkeypatch):
    """run_reconstruct replaced by one that records its options, walks the stages' progress as the
    reconstruction does (noting when the work directory got its mark) and stops."""
    import reconstruct.pipeline

    calls = []

    def run_reconstruct(stack_dir, out_dir, progress, **options):
        marked = []
        for stage in ("features", "matching", "verification", "tracks", "triangulation", "bundle", "export"):
            progress(stage, 0, None)
            marked.append((stage, marked_one_core(out_dir)))
        calls.append((options, marked))
        raise reconstruct.pipeline.ReconstructError("stop here")

    monkeypatch.setattr(reconstruct.pipeline, "run_reconstruct", run_reconstruct)
    return calls


def run_step(job, tmp_path, payload=None, attempt=0):
    work = tmp_path / f"work-{job.id}-{attempt}"
    work.mkdir()
    with pytest.raises(pipeline.PermanentJobError, match="stop here"):
        pipeline.reconstruct_step(payload or job.payload, tmp_path / job.payload["stack_id"], work, {})


def test_a_queued_stack_is_reconstructed_with_the_engines_defaults_unless_the_queue_chose(tmp_path, engine):
    with JobQueue(tmp_path / "jobs.sqlite3") as q:
        default, _ = pipeline.enqueue_stack(q, complete_stack(tmp_path / "a"))
        chosen, _ = pipeline.enqueue_stack(q, complete_stack(tmp_path / "b"), max_image_px=800, workers=1)
    assert default.payload["workers"] is None and default.payload["max_image_px"] is None
    run_step(default, tmp_path)
    run_step(chosen, tmp_path)
    # nothing passed: run_reconstruct's own defaults, two worker processes and 2000 px
    assert [options for options, _ in engine] == [{}, {"max_image_px": 800, "workers": 1}]


def test_the_work_directory_is_marked_when_the_one_core_stages_begin(tmp_path, engine):
    with JobQueue(tmp_path / "jobs.sqlite3") as q:
        job, _ = pipeline.enqueue_stack(q, complete_stack(tmp_path / "a"))
    run_step(job, tmp_path)
    (_, marked), = engine
    assert marked == [("features", False), ("matching", False), ("verification", False), ("tracks", False),
                      ("triangulation", True), ("bundle", True), ("export", True)]


def test_a_job_started_beside_others_takes_their_memory_off_its_budget(tmp_path, engine):
    with JobQueue(tmp_path / "jobs.sqlite3") as q:
        job, _ = pipeline.enqueue_stack(q, complete_stack(tmp_path / "a"))
    default = StoreConfig().memory_budget_mb
    run_step(job, tmp_path, {**job.payload, BESIDE_MB: 400.0})
    run_step(job, tmp_path, {**job.payload, BESIDE_MB: default + 100}, attempt=1)
    assert [options for options, _ in engine] == [{"memory_budget_mb": default - 400.0},
                                                  {"memory_budget_mb": pipeline.MIN_BUDGET_MB}]


def test_a_run_that_registers_nothing_fails_the_job_for_good(tmp_path):
    """The real reconstruction of a stack whose images are unreadable registers nothing: the job
    fails for good (so the worker never commits the empty model over the stack's earlier
    reconstruction), naming the images and why they were skipped."""
    stack = complete_stack(tmp_path / "a")
    writer_images = sorted((stack / "images").iterdir())
    for image in writer_images:
        image.write_bytes(b"not a png")
    with JobQueue(tmp_path / "jobs.sqlite3") as q:
        job, _ = pipeline.enqueue_stack(q, stack, workers=1)
    work = tmp_path / "work"
    work.mkdir()
    with pytest.raises(pipeline.PermanentJobError) as err:
        pipeline.reconstruct_step(job.payload, stack, work, {})
    text = str(err.value)
    assert text.startswith(f"reconstruction of {stack}: no image registered of 1; image ") and "skipped" in text, text


def test_a_full_disk_during_the_reconstruction_is_retried_not_dead(tmp_path, monkeypatch):
    """The feature store's write on a full disk (a StoreError, an OSError of the reconstruction)
    says nothing about the stack: the job is retried after its backoff, once space is freed,
    instead of going dead on its first attempt as a corrupt stack does."""
    import reconstruct.pipeline
    from reconstruct.feature_store import StoreError
    from rig.jobs.body import run_body

    def full_disk(stack_dir, out_dir, progress, **options):
        raise StoreError(f"{out_dir}/features.db: cannot write 0001.png: database or disk is full")

    monkeypatch.setattr(reconstruct.pipeline, "run_reconstruct", full_disk)
    with JobQueue(tmp_path / "jobs.sqlite3") as q:
        job, _ = pipeline.enqueue_stack(q, complete_stack(tmp_path / "a"))
    work = tmp_path / "work"
    work.mkdir()
    outcome = run_body(pipeline.STACK_KIND.body, job.payload, str(work))
    assert not outcome.ok and not outcome.permanent
    assert outcome.error == f"StoreError: {work}/features.db: cannot write 0001.png: database or disk is full"


def test_images_the_reconstruction_skipped_are_named_in_the_jobs_result(tmp_path, monkeypatch, caplog):
    """A stack with a corrupt image reconstructs from the others and its job is done: the image
    it skipped was only in report.json, not in what `rig queue show` and the worker's log say."""
    import types

    import reconstruct.pipeline

    def partial(stack_dir, out_dir, progress, **options):
        (out_dir / "report.json").write_text("{}")
        report = {"images": {"failed": [{"name": "0003.png", "reason": f"cannot decode {stack_dir}/images/0003.png"}]},
                  "registration": {"num_registered": 7, "unregistered": []}}
        return types.SimpleNamespace(report=report, num_registered=7, files={"report": out_dir / "report.json"},
                                     model=types.SimpleNamespace(image_names=[f"{k:04d}.png" for k in range(8)]))

    monkeypatch.setattr(reconstruct.pipeline, "run_reconstruct", partial)
    stack = complete_stack(tmp_path / "a")
    work = tmp_path / "work"
    work.mkdir()
    summary = pipeline.reconstruct_stack(stack, work, None, None)
    problem = f"image 0003.png skipped: cannot decode {stack}/images/0003.png"
    assert summary == {"registered": 7, "views": 8, "files": {"report": "report.json"}, "status": "partial",
                       "problems": [problem]}
    assert f"reconstruction of {stack} is partial: {problem}" in caplog.text
