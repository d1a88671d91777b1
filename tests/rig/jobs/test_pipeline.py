"""The stack job's adapter to the reconstruction: what a queued stack is reconstructed with."""

import numpy as np
import pytest

from capture.stack import StackWriter
from rig.jobs import pipeline
from rig.jobs.queue import JobQueue


def complete_stack(path):
    header = {"stack_id": path.name, "plant_id": "plant1", "plan": {"name": "p", "params": {}, "shots": [{"index": 0}]}}
    writer = StackWriter.create(path, header)
    writer.add_image(0, np.zeros((8, 8, 3), np.uint8), {"world_T_cam": np.eye(4).tolist()})
    writer.mark_complete()
    return path


def test_a_queued_stack_is_reconstructed_with_the_engines_defaults_unless_the_queue_chose(tmp_path, monkeypatch):
    import reconstruct.pipeline

    calls = []

    def run_reconstruct(stack_dir, out_dir, **options):
        calls.append(options)
        raise reconstruct.pipeline.ReconstructError("stop here")

    monkeypatch.setattr(reconstruct.pipeline, "run_reconstruct", run_reconstruct)
    with JobQueue(tmp_path / "jobs.sqlite3") as q:
        default, _ = pipeline.enqueue_stack(q, complete_stack(tmp_path / "a"))
        chosen, _ = pipeline.enqueue_stack(q, complete_stack(tmp_path / "b"), max_image_px=800, workers=1)
    assert default.payload["workers"] is None and default.payload["max_image_px"] is None
    for job in (default, chosen):
        with pytest.raises(pipeline.PermanentJobError, match="stop here"):
            pipeline.reconstruct_step(job.payload, tmp_path / job.payload["stack_id"], tmp_path / "work", {})
    # nothing passed: run_reconstruct's own defaults, two worker processes and 2000 px
    assert calls == [{}, {"max_image_px": 800, "workers": 1}]
