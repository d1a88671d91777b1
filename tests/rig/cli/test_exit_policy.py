"""The exit-status policy (0 complete, 3 done but partial, 2 error, 130 interrupt) in the command
families the first tests (test_exit_status.py) did not reach: jobs (queue, worker, stack verify is
in tests/rig/jobs/test_stacks.py), plans, missions, analysis, and Ctrl-C in the long commands.
The worker and the simulated vehicle get real signals in a real `rig` process."""

import json
import os
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

from click.testing import CliRunner

import rig.cli.mission_link_cmds
from rig.cli import main

ROOT = Path(__file__).resolve().parents[3]
GRASS = str(resources.files("missions").joinpath("grass.yaml"))


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def rig_process(*args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT), **(env or {})))


def wait_for_line(stream, text: str, timeout_s: float = 60.0) -> list[str]:
    """Lines of `stream` up to the first containing `text` (the process is ready)."""
    seen, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        seen.append(line)
        if text in line:
            return seen
    raise AssertionError(f"{text!r} never printed; got {seen}")


# ----------------------------------------------------------------------------- jobs


def test_queue_add_queues_what_it_can_and_worker_drain_lists_failed_jobs(tmp_path, fast_rig_file, small_plan,
                                                                       monkeypatch):
    monkeypatch.setenv("RIG_DATA_DIR", str(tmp_path / "data"))
    good = tmp_path / "good"
    assert run("capture", "--plan", str(small_plan), "--config", str(fast_rig_file), "--out", str(good)).exit_code == 0
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "manifest.json").write_text((good / "manifest.json").read_text())  # no COMPLETE marker, no images
    r = run("queue", "add", str(good), str(cut))
    assert r.exit_code == 3, r.output
    assert f"queued: job 1 (queued) {good}" in r.output
    assert "rig: partial: 1 of 2 stacks not queued" in r.output and f"cannot queue {cut}: no COMPLETE marker" in r.output
    r = run("queue", "add", str(cut))
    assert r.exit_code == 2 and f"rig: error: cannot queue {cut}" in r.output
    r = run("queue", "add", str(good), str(tmp_path / "nope"))  # a typo'd path refused alone, not the batch
    assert r.exit_code == 3 and f"already queued: job 1 (queued) {good}" in r.output, r.output
    assert f"cannot queue {tmp_path / 'nope'}: no such folder" in r.output

    (good / "images" / "0001.png").unlink()  # the job finds the stack corrupt: dead at once
    r = run("worker", "--drain", "--nice", "0")
    assert r.exit_code == 3, r.output
    assert "worker: 0 done, 0 failed (will retry), 1 dead" in r.output
    assert "rig: partial: worker: 1 jobs did not complete" in r.output
    assert "job 1 dead: corrupt stack" in r.output and "images missing: images/0001.png" in r.output
    r = run("worker", "--drain", "--nice", "0")
    assert r.exit_code == 0, r.output  # nothing left to do

    def interrupted_repair(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("rig.jobs.stacks.repair_stack", interrupted_repair)
    r = run("stack", "verify", str(good), "--repair")
    assert r.exit_code == 130, r.output
    assert f"rig: interrupted: the repair of {good} stopped" in r.output
    assert f"go on with: rig stack verify --repair {good}" in r.output


def test_worker_stops_on_sigterm_with_0_and_on_ctrl_c_with_130(tmp_path):
    for sig, code in ((signal.SIGTERM, 0), (signal.SIGINT, 130)):
        proc = rig_process("-v", "worker", "--nice", "0", env={"RIG_DATA_DIR": str(tmp_path / "data")})
        wait_for_line(proc.stderr, "executor, 1 slot(s), mode forever")  # its handlers are installed
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == code, err
        assert "worker: 0 done" in out
        if code == 130:
            assert "rig: interrupted: the worker stopped taking jobs" in err
            assert "start `rig worker` again to go on" in err
        else:
            assert "rig: interrupted" not in err


# ----------------------------------------------------------------------------- plans


def test_plan_show_partial_and_unreachable(tmp_path, rig_text):
    edge, far = tmp_path / "edge.yaml", tmp_path / "far.yaml"
    edge.write_text(rig_text.replace("{id: plant3, xyz_m: [1.65, 0.7, 0.0]}", "{id: plant3, xyz_m: [2.2, 0.7, 0.0]}"))
    far.write_text(rig_text.replace("{id: plant3, xyz_m: [1.65, 0.7, 0.0]}", "{id: plant3, xyz_m: [5.0, 0.7, 0.0]}"))
    png = str(tmp_path / "p.png")
    r = run("plan", "show", "circle15deg", "--config", str(edge), "--plant", "plant3", "--brief", "--png", png)
    assert r.exit_code == 3, r.output
    assert "rig: partial: plan circle15deg: some shots are unreachable, so `rig capture` would refuse the plan" in r.output
    assert "plant plant3: " in r.output and "shots unreachable (first: shot" in r.output
    assert Path(png).is_file()  # the preview is still written
    r = run("plan", "show", "circle15deg", "--config", str(far), "--plant", "all", "--brief", "--png", png)
    assert r.exit_code == 2, r.output
    assert "rig: error: plan circle15deg: 1 of 3 plants have no reachable shot" in r.output
    assert "plant plant3: 120 of 120 shots unreachable" in r.output
    r = run("plan", "show", "circle15deg", "--brief", "--png", png)
    assert r.exit_code == 0, r.output


# ----------------------------------------------------------------------------- missions


def test_mission_import_skipping_items_is_partial_and_os_errors_are_one_line(tmp_path):
    plan = tmp_path / "g.plan"
    assert run("mission", "export", GRASS, "--format", "plan", "-o", str(plan)).exit_code == 0
    doc = json.loads(plan.read_text())
    doc["mission"]["items"].insert(3, {"autoContinue": True, "command": 177, "doJumpId": 60, "frame": 2,
                                       "params": [1, 2, 0, 0, 0, 0, 0], "type": "SimpleItem"})
    plan.write_text(json.dumps(doc))
    out = tmp_path / "m.yaml"
    r = run("mission", "import", str(plan), "-o", str(out))
    assert r.exit_code == 2 and "MAV_CMD_DO_JUMP (177)" in r.output and not out.exists()
    r = run("mission", "import", str(plan), "-o", str(out), "--skip-unsupported")
    assert r.exit_code == 3, r.output
    assert f"rig: partial: {out}: 1 items of {plan} left out" in r.output and "skipped: " in r.output
    assert "MAV_CMD_DO_JUMP" in r.output and out.is_file()
    r = run("mission", "export", GRASS, "--format", "wpl", "-o", str(plan / "g.txt"))  # under a file
    assert r.exit_code == 2 and f"rig: error: [Errno 20] cannot write {plan / 'g.txt'}: {plan} is a file, not a folder" \
        in r.output, r.output
    assert "Traceback" not in r.output


def test_interrupted_upload_says_what_the_vehicle_may_hold(tmp_path, monkeypatch):
    class Link:
        def close(self):
            pass

    def cut_short(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(rig.cli.mission_link_cmds, "_open", lambda *a: Link())
    monkeypatch.setattr("missions.session.upload", cut_short)
    r = run("mission", "upload", GRASS)
    assert r.exit_code == 130, r.output
    assert "rig: interrupted: the upload was cut short" in r.output
    assert "the vehicle did not confirm the new mission" in r.output and "do not fly it" in r.output


def test_sim_vehicle_ctrl_c_is_130(tmp_path):
    truth = tmp_path / "truth.json"
    proc = rig_process("sim", "vehicle", "--connect", "udpin:127.0.0.1:0", "--truth", str(truth))
    wait_for_line(proc.stderr, "Ctrl-C to stop")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert f"sim vehicle stopped (Ctrl-C): 0 photos, truth in {truth}" in err
    assert json.loads(truth.read_text())["shots"] == []


# ----------------------------------------------------------------------------- analysis


def test_report_without_scans_is_an_error_that_keeps_an_earlier_report(tmp_path):
    (tmp_path / "empty").mkdir()
    r = run("report", "-o", str(tmp_path / "html"), "--data-dir", str(tmp_path / "empty"))
    assert r.exit_code == 2, r.output
    assert f"rig: error: no scans in {tmp_path / 'empty'}: nothing to report" in r.output
    assert not (tmp_path / "html").exists()
    (tmp_path / "html").mkdir()
    (tmp_path / "html" / "index.html").write_text("last night's overview")
    r = run("report", "-o", str(tmp_path / "html"), "--data-dir", str(tmp_path / "empty"))
    assert r.exit_code == 2 and (tmp_path / "html" / "index.html").read_text() == "last night's overview"


# ----------------------------------------------------------------------------- Ctrl-C in long commands


def test_ctrl_c_in_reconstruct_keeps_the_earlier_output(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.ply").write_text("earlier run")

    def interrupted(*args, progress=None, **kwargs):
        progress("features", 0, 3)
        raise KeyboardInterrupt

    monkeypatch.setattr("reconstruct.pipeline.run_reconstruct", interrupted)
    r = run("reconstruct", str(tmp_path), "--out", str(out), "--force", "--workers", "1")
    assert r.exit_code == 130, r.output
    assert f"rig: interrupted: the reconstruction of {tmp_path} stopped" in r.output
    assert f"nothing was written to {out} (its earlier contents are untouched)" in r.output
    assert [p.name for p in out.iterdir()] == ["old.ply"] and (out / "old.ply").read_text() == "earlier run"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_ctrl_c_in_a_fresh_reconstruct_keeps_the_earlier_feature_store(tmp_path, monkeypatch):
    """--fresh starts the store over in the new folder: the earlier one is not carried into it, so
    an interrupted fresh run leaves it as it was (it was moved in, overwritten and moved back)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "features.db").write_bytes(b"earlier store")

    def interrupted(input_path, out_dir, *args, progress=None, **kwargs):
        assert kwargs["reuse_features"] is False
        (Path(out_dir) / "features.db").write_bytes(b"a new store, two images in")
        raise KeyboardInterrupt

    monkeypatch.setattr("reconstruct.pipeline.run_reconstruct", interrupted)
    r = run("reconstruct", str(tmp_path), "--out", str(out), "--force", "--fresh", "--workers", "1")
    assert r.exit_code == 130, r.output
    assert (out / "features.db").read_bytes() == b"earlier store"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_a_reconstruct_that_registers_nothing_keeps_the_earlier_output(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    for k in range(3):
        (photos / f"{k}.jpg").write_bytes(b"not a jpeg")
    out = tmp_path / "out"
    out.mkdir()
    (out / "points.ply").write_text("the earlier good model")
    r = run("reconstruct", str(photos), "--out", str(out), "--force", "--workers", "1")
    assert r.exit_code == 2, r.output
    assert f"rig: error: no image registered of 3; {out} keeps its earlier output (nothing was written)" in r.output
    assert "image 0.jpg skipped:" in r.output
    assert [p.name for p in out.iterdir()] == ["points.ply"] and (out / "points.ply").read_text() == "the earlier good model"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_ctrl_c_in_any_other_command_is_130_with_a_line(tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("rig.devices.camera.calibrate.calibrate", interrupted)
    (tmp_path / "a.png").write_bytes(b"x")
    r = run("calibrate", str(tmp_path / "a.png"), "--board", "9x6", "--square-mm", "25", "--out", str(tmp_path / "i.yaml"))
    assert r.exit_code == 130, r.output
    assert "rig: interrupted (Ctrl-C)" in r.output and not (tmp_path / "i.yaml").exists()
