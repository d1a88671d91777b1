"""`rig queue` and `rig stack ls | show | verify [--repair]` on stacks captured on the simulated rig."""

import json
from importlib import resources

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from capture.stack import read_stack
from rig.cli import main
from rig.jobs.queue import JobQueue


def rig(*args):
    r = CliRunner().invoke(main, list(args), catch_exceptions=False)
    return r


@pytest.fixture
def captured(tmp_path, monkeypatch):
    """A complete 4-shot stack and an incomplete one (cut off after its first shot) under the data directory."""
    data = tmp_path / "data"
    monkeypatch.setenv("RIG_DATA_DIR", str(data))
    text = resources.files("rig.devices.presets").joinpath("sim_rig.yaml").read_text()
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(text.replace("time_scale: 20.0", "time_scale: 400.0"))
    plan = tmp_path / "four.yaml"
    plan.write_text("name: four\nsector_deg: 90\narc_deg: 180\nshots: [[0.15, 0.05], [0.2, 0.04]]\n")
    good = data / "stacks" / "good"
    r = rig("capture", "--config", str(rig_file), "--plan", str(plan), "--out", str(good), "--no-progress")
    assert r.exit_code == 0, r.output
    cut = data / "stacks" / "cut"
    cut.mkdir(parents=True)
    manifest = json.loads((good / "manifest.json").read_text())
    manifest.update(stack_id="cut", status="incomplete", incomplete_reason="PortLost at shot 1", images=manifest["images"][:1])
    (cut / "images").mkdir()
    (cut / "images" / "0000.png").write_bytes((good / "images" / "0000.png").read_bytes())
    (cut / "manifest.json").write_text(json.dumps(manifest))
    return rig_file, good, cut, data


def test_queue_cli_takes_complete_stacks_only(captured):
    rig_file, good, cut, data = captured
    r = rig("queue", "add", str(cut))
    assert r.exit_code == 2
    assert f"cannot queue {cut}: no COMPLETE marker (status 'incomplete')" in r.output
    r = rig("queue", "add", str(good), "--json")
    assert r.exit_code == 0, r.output
    (added,) = json.loads(r.stdout)
    assert added["created"] and added["state"] == "queued" and added["payload"]["out"] == str(good / "reconstruction")
    again = json.loads(rig("queue", "add", str(good), "--json").stdout)[0]
    assert not again["created"] and again["id"] == added["id"]
    listing = json.loads(rig("queue", "ls", "--json").stdout)
    assert listing["counts"]["queued"] == 1 and [j["id"] for j in listing["jobs"]] == [added["id"]]
    shown = json.loads(rig("queue", "show", str(added["id"]), "--json").stdout)
    assert [e["event"] for e in shown["events"]] == ["queued"]
    cancelled = json.loads(rig("queue", "cancel", str(added["id"]), "--json").stdout)
    assert cancelled["state"] == "dead" and cancelled["last_error"] == "cancelled by operator"
    retried = json.loads(rig("queue", "retry", str(added["id"]), "--json").stdout)
    assert retried["state"] == "queued" and retried["generation"] == 1
    r = rig("queue", "retry", str(added["id"]))
    assert r.exit_code == 2 and "only failed or dead jobs can be retried" in r.output
    r = rig("queue", "show", "99")
    assert r.exit_code == 2 and "no job 99" in r.output
    assert json.loads(rig("queue", "purge", "--dead", "--json").stdout) == {"deleted": 0}


def test_stack_ls_and_show(captured):
    _, good, cut, data = captured
    with JobQueue.for_data_dir(data) as q:
        from rig.jobs.pipeline import enqueue_stack

        job, _ = enqueue_stack(q, good)
    stacks = {s["id"]: s for s in json.loads(rig("stack", "ls", "--json").stdout)}
    assert stacks["good"]["status"] == "complete" and stacks["good"]["images"] == stacks["good"]["planned"] == 6
    assert stacks["good"]["job_id"] == job.id and stacks["good"]["job_state"] == "queued"
    assert stacks["cut"]["status"] == "incomplete" and stacks["cut"]["images"] == 1 and stacks["cut"]["job_id"] is None
    assert stacks["cut"]["reason"] == "PortLost at shot 1"
    shown = json.loads(rig("stack", "show", "cut", "--json").stdout)
    assert shown == stacks["cut"]
    r = rig("stack", "ls")
    assert "cut  incomplete  1/6 images  not queued  (PortLost at shot 1)" in r.stdout
    # a hand-edited manifest: listed as unreadable with the reason (the other stacks still listed), shown as an error
    bad = data / "stacks" / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text(json.dumps({**json.loads((cut / "manifest.json").read_text()), "images": "x"}))
    r = rig("stack", "ls")
    assert r.exit_code == 0 and "cut  incomplete" in r.stdout and "bad  unreadable" in r.stdout, r.output
    assert "images: expected a list, got 'x'" in r.stdout
    r = rig("stack", "show", "bad")
    assert r.exit_code == 2 and "rig: error:" in r.output and "images: expected a list, got 'x'" in r.output


def test_verify_names_missing_and_corrupt_images_and_repair_reshoots_only_those(captured):
    rig_file, good, _, data = captured
    r = rig("stack", "verify", str(good))
    assert r.exit_code == 0 and r.stdout.strip().endswith(f"{good}: OK")
    before = {im.index: cv2.imread(str(good / im.file)) for im in read_stack(good).images}
    stamps = {im.index: (good / im.file).stat().st_mtime_ns for im in read_stack(good).images}
    (good / "images" / "0002.png").unlink()
    data_bytes = bytearray((good / "images" / "0004.png").read_bytes())
    data_bytes[len(data_bytes) // 2] ^= 0xFF  # one flipped byte: the chunk CRC no longer matches
    (good / "images" / "0004.png").write_bytes(bytes(data_bytes))
    r = rig("stack", "verify", str(good))
    assert r.exit_code == 3, r.output  # done, but partial: each bad shot named, the repair command given
    assert f"rig: partial: {good}: 2 shots missing or corrupt" in r.output
    assert "shot 2 images/0002.png: missing" in r.output and f"rig stack verify --repair {good}" in r.output
    r = rig("stack", "verify", str(good), "--json")
    assert r.exit_code == 3
    report = json.loads(r.stdout)
    assert not report["ok"] and [(p["index"], p["file"]) for p in report["problems"]] == [(2, "images/0002.png"), (4, "images/0004.png")]
    assert report["problems"][0]["problem"].startswith("missing")
    assert report["problems"][1]["problem"].startswith("corrupt: does not decode")

    r = rig("stack", "verify", str(good), "--repair", "--config", str(rig_file))
    assert r.exit_code == 0, r.output
    assert f"{good}: re-shot 2 shots and queued it again" in r.stdout and r.stdout.strip().endswith(f"{good}: OK")
    stack = read_stack(good)
    assert stack.complete and sorted(im.index for im in stack.images) == list(range(6))
    for im in stack.images:
        changed = (good / im.file).stat().st_mtime_ns != stamps[im.index]
        assert changed == (im.index in (2, 4))
        # the re-shot image is the same view again (the simulated rig is repeatable to the sensor noise)
        diff = np.abs(cv2.imread(str(good / im.file)).astype(float) - before[im.index].astype(float))
        assert diff.mean() < 4.0
    with JobQueue.for_data_dir(data) as q:
        (job,) = q.list()
        assert job.state == "queued" and job.payload["stack"] == str(good)
