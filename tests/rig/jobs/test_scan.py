"""`rig scan` on the simulated rig: a bed of 4 plants, one arm servo failing on the second plant;
the other 3 are captured and queued, the failure is recorded with its reason, `rig worker --drain`
reconstructs the 3; a cut-off scan resumes without re-shooting what is complete (and retries the
plants that failed)."""

import json
import os
import signal
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest
from click.testing import CliRunner

from capture.stack import read_stack
from rig.cli import main
from rig.devices.dynamixel.sim_bus import SimDynamixelBus
from rig.jobs.queue import JobQueue

REPO = Path(__file__).resolve().parents[3]
PLAN = "name: tiny\nsector_deg: 15\narc_deg: 45\nshots: [[0.12, 0.05], [0.20, 0.03]]\n"
PLANTS = ("  - {id: plant1, xyz_m: [0.75, 0.7, 0.0]}\n  - {id: plant2, xyz_m: [1.05, 0.7, 0.0]}\n"
          "  - {id: plant3, xyz_m: [1.35, 0.7, 0.0]}\n  - {id: plant4, xyz_m: [1.65, 0.7, 0.0]}\n")


def bed_rig_file(tmp_path: Path) -> Path:
    """The shipped sim rig as a 4-plant bed, a 320x240 camera (K scaled by 1/2) and fast simulated time."""
    text = resources.files("rig.devices.presets").joinpath("sim_rig.yaml").read_text()
    start = text.index("plants:\n") + len("plants:\n")
    end = text.index("\n\n", start) + 1
    text = text[:start] + PLANTS + text[end:]
    for old, new in (("time_scale: 20.0", "time_scale: 400.0"), ("width_px: 640", "width_px: 320"),
                     ("height_px: 480", "height_px: 240"), ("[560.0, 0.0, 319.5]", "[280.0, 0.0, 159.75]"),
                     ("[0.0, 560.0, 239.5]", "[0.0, 280.0, 119.75]"), ("name: sim-bed-1", "name: bed-a")):
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "bed.yaml"
    path.write_text(text)
    return path


@pytest.fixture
def bed(tmp_path, monkeypatch):
    data = tmp_path / "data"
    monkeypatch.setenv("RIG_DATA_DIR", str(data))
    plan = tmp_path / "tiny.yaml"
    plan.write_text(PLAN)
    return bed_rig_file(tmp_path), plan, data


def fail_arm_on_open(monkeypatch, which: int, servo_id: int = 2, bits: int = 0x04):
    """The `which`-th simulated arm bus opened (1-based) comes up with a hardware error on one servo."""
    real_start = SimDynamixelBus.start
    opened = []

    def start(self):
        bus = real_start(self)
        opened.append(bus)
        if len(opened) == which:
            bus.sim_set_hardware_error(servo_id, bits)
        return bus

    monkeypatch.setattr(SimDynamixelBus, "start", start)


def rig(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.mark.slow
def test_scan_skips_the_failing_plant_and_the_worker_reconstructs_the_rest(bed, monkeypatch):
    rig_file, plan, data = bed
    fail_arm_on_open(monkeypatch, which=2)
    r = rig("scan", "--config", str(rig_file), "--plan", str(plan), "--bed", "bed-a", "--no-progress", "--json")
    assert r.exit_code == 3, r.output  # partial: one plant of four failed
    record = json.loads(r.stdout)
    assert record["state"] == "done" and record["bed"] == "bed-a" and record["ended"] >= record["started"]
    states = {p["plant_id"]: p["state"] for p in record["plants"]}
    assert states == {"plant1": "done", "plant2": "failed", "plant3": "done", "plant4": "done"}
    failed = record["plants"][1]
    assert failed["reason"] == ("CaptureFault: HardwareFault before the first shot: servo 2 hardware error: overheating "
                                "(status 0x04, during ping)")
    assert failed["job_id"] is None and not (Path(failed["stack"]) / "COMPLETE").exists()
    with JobQueue.for_data_dir(data) as q:
        jobs = q.list()
        assert sorted(j.payload["plant_id"] for j in jobs) == ["plant1", "plant3", "plant4"]
        assert {j.state for j in jobs} == {"queued"}

    env = dict(os.environ, PYTHONPATH=str(REPO), RIG_DATA_DIR=str(data))
    done = subprocess.run([sys.executable, "-m", "rig.cli", "worker", "--drain", "--config", str(rig_file), "--json"],
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"done": 3, "failed": 0, "dead": 0, "given_back": 0, "lost": 0,
                                      "problems": [], "stopped_by": None}
    with JobQueue.for_data_dir(data) as q:
        for job in q.list():
            assert job.state == "done" and job.result["reconstruction"]["registered"] == 8
            out = Path(job.payload["out"])
            assert out == Path(job.payload["stack"]) / "reconstruction"
            report = json.loads((out / job.result["reconstruction"]["files"]["report"]).read_text())
            assert report["input"]["workers"] == 2  # the board's two cores, as `rig reconstruct`
            assert read_stack(job.payload["stack"]).complete
            analysis = json.loads((out / job.result["analysis"]["file"]).read_text())  # the worker's analysis step
            assert analysis["plant_id"] == job.payload["plant_id"] and analysis["plant"] is not None


def test_an_interrupted_scan_resumes_without_reshooting(bed, monkeypatch, tmp_path):
    """Cut the scan off in plant 2's capture (a KeyboardInterrupt, as SIGINT from systemd's stop):
    the resumed scan keeps plant 1, continues plant 2's stack from its first missing shot."""
    rig_file, _, data = bed
    plan = tmp_path / "two.yaml"
    plan.write_text("name: two\nsector_deg: 180\nshots: [[0.15, 0.05], [0.2, 0.04]]\n")  # 4 shots a plant
    import capture.engine as engine

    real_add = engine.StackWriter.add_image
    calls = []

    def add_image(self, index, image, record):
        calls.append(index)
        if len(calls) == 6:  # plant 2's second shot
            raise KeyboardInterrupt
        return real_add(self, index, image, record)

    monkeypatch.setattr(engine.StackWriter, "add_image", add_image)
    r = CliRunner().invoke(main, ["scan", "--config", str(rig_file), "--plan", str(plan), "--no-progress"])
    assert r.exit_code == 130 and f"resume with: rig scan --resume --config {rig_file}" in r.output
    with JobQueue.for_data_dir(data) as q:
        (scan,) = q.conn.execute("SELECT * FROM scans").fetchall()
        assert scan["state"] == "interrupted"
        rows = q.conn.execute("SELECT plant_id, state, stack FROM scan_plants ORDER BY position").fetchall()
        assert [r_["state"] for r_ in rows] == ["done", "capturing", "pending", "pending"]
    cut = Path(rows[1]["stack"])
    assert [im.index for im in read_stack(cut).images] == [0]
    first = (Path(rows[0]["stack"]) / "manifest.json").read_bytes()
    calls.clear()
    monkeypatch.setattr(engine.StackWriter, "add_image", real_add)
    monkeypatch.setattr(engine.StackWriter, "add_image", lambda self, i, im, rec: calls.append(i) or real_add(self, i, im, rec))
    r = rig("scan", "--config", str(rig_file), "--plan", str(plan), "--resume", "--no-progress")
    assert r.exit_code == 0, r.output
    assert calls == [1, 2, 3] + [0, 1, 2, 3] * 2  # plant 2's missing shots, then plants 3 and 4
    assert (Path(rows[0]["stack"]) / "manifest.json").read_bytes() == first
    assert read_stack(cut).complete and len(read_stack(cut).images) == 4
    with JobQueue.for_data_dir(data) as q:
        assert len(q.list()) == 4
        assert q.conn.execute("SELECT state, runs FROM scans").fetchone()[:] == ("done", 2)


def test_sigterm_ends_the_whole_scan_not_just_the_plant(bed, monkeypatch, tmp_path):
    """A real SIGTERM (`systemctl stop`, `kill`) in plant 1's capture: the engine's safe stop
    runs, plant 1 is recorded as stopped, and no further plant is started (before, the scan went
    on to move the rig for plant 2); `scan --resume` then completes the bed."""
    rig_file, _, data = bed
    plan = tmp_path / "two.yaml"
    plan.write_text("name: two\nsector_deg: 180\nshots: [[0.15, 0.05], [0.2, 0.04]]\n")
    import capture.engine as engine

    real_add = engine.StackWriter.add_image
    calls = []

    def add_image(self, index, image, record):
        calls.append(index)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return real_add(self, index, image, record)

    monkeypatch.setattr(engine.StackWriter, "add_image", add_image)
    before = signal.getsignal(signal.SIGTERM)
    r = CliRunner().invoke(main, ["scan", "--config", str(rig_file), "--plan", str(plan), "--no-progress"])
    assert r.exit_code != 0 and signal.getsignal(signal.SIGTERM) is before
    with JobQueue.for_data_dir(data) as q:
        assert q.conn.execute("SELECT state FROM scans").fetchone()[0] == "interrupted"
        rows = q.conn.execute("SELECT state, reason, stack FROM scan_plants ORDER BY position").fetchall()
    assert [row["state"] for row in rows] == ["failed", "pending", "pending", "pending"], [tuple(r_) for r_ in rows]
    assert "stopped by SIGTERM" in rows[0]["reason"]
    assert read_stack(Path(rows[0]["stack"])).status == "incomplete"
    monkeypatch.setattr(engine.StackWriter, "add_image", real_add)
    r = rig("scan", "--config", str(rig_file), "--plan", str(plan), "--resume", "--no-progress")
    assert r.exit_code == 0, r.output
    with JobQueue.for_data_dir(data) as q:
        assert len(q.list()) == 4


def test_a_second_scan_cannot_take_the_rig(bed):
    import fcntl

    rig_file, plan, data = bed
    data.mkdir()
    with open(data / "scan.lock", "w") as f:
        f.write("4242\n")
        f.flush()
        fcntl.flock(f, fcntl.LOCK_EX)
        r = rig("scan", "--config", str(rig_file), "--plan", str(plan))
    assert r.exit_code == 2 and "another scan holds the rig (pid 4242)" in r.output


def test_an_unknown_plan_stops_the_scan_before_any_plant(bed):
    rig_file, _, data = bed
    r = rig("scan", "--config", str(rig_file), "--plan", "nonesuch", "--no-progress")
    assert r.exit_code == 2 and "nonesuch" in r.output
    assert not (data / "stacks").exists()


def test_a_winch_alarm_that_loses_the_position_ends_the_scan(bed, monkeypatch, tmp_path):
    """ALARM:1 (hard limit) mid-move in plant 1: the scan went on to home and capture plants 2-4
    with the base hanging where the alarm left it. No further plant is moved to now, and the
    record names the alarm (homing again is refused until the base is parked: --parked)."""
    from rig.devices.cable.sim_grbl import SimGrblController

    rig_file, _, data = bed
    plan = tmp_path / "two.yaml"
    plan.write_text("name: two\nsector_deg: 180\nshots: [[0.15, 0.05], [0.2, 0.04]]\n")
    import capture.engine as engine

    controllers = []
    real_start = SimGrblController.start
    monkeypatch.setattr(SimGrblController, "start", lambda self: controllers.append(real_start(self)) or controllers[-1])
    real_add = engine.StackWriter.add_image

    def add_image(self, index, image, record):
        if index == 1:
            controllers[0].sim_raise_alarm(1)
        return real_add(self, index, image, record)

    monkeypatch.setattr(engine.StackWriter, "add_image", add_image)
    r = CliRunner().invoke(main, ["scan", "--config", str(rig_file), "--plan", str(plan), "--no-progress"])
    assert r.exit_code == 2 and "ALARM:1" in r.output, r.output
    assert len(controllers) == 1  # no other capture opened the rig
    with JobQueue.for_data_dir(data) as q:
        assert q.conn.execute("SELECT state FROM scans").fetchone()[0] == "interrupted"
        rows = q.conn.execute("SELECT state, reason FROM scan_plants ORDER BY position").fetchall()
    assert [row["state"] for row in rows] == ["failed", "pending", "pending", "pending"], [tuple(r_) for r_ in rows]
    assert "ALARM:1 (hard limit" in rows[0]["reason"]


def test_a_damaged_jobs_database_is_set_aside_and_the_night_is_still_captured(bed, damage_jobs_database):
    """A page of the jobs database overwritten (an SD card after a power cut): every `rig scan`
    exited 2 and no plant was captured, night after night, until someone moved the file. The scan
    now keeps the damaged file aside (with its name in the log) and captures and queues into a
    new one."""
    rig_file, plan, data = bed
    path = damage_jobs_database(data / "jobs.sqlite3")
    r = rig("scan", "--config", str(rig_file), "--plan", str(plan), "--no-progress")
    assert r.exit_code == 0, r.output
    (aside,) = data.glob("jobs.sqlite3.damaged-*Z")  # beside its -wal and -shm, if it had them
    assert aside.stat().st_size > 4096 * 6  # the old file, kept whole
    assert f"ERROR rig.jobs.scan: jobs database {path} is damaged (" in r.output, r.output  # in the journal
    assert f"set aside as {aside} and a new one begun" in r.output and "`rig queue add` queues them again" in r.output
    with JobQueue(path) as q:
        jobs = q.list()
    assert len(jobs) == 4 and {j.state for j in jobs} == {"queued"}  # tonight's 4 plants, in the new queue
