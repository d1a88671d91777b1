"""Real signals to a real `rig capture` process on the simulated rig: SIGINT (Ctrl-C) and SIGTERM
(`systemctl stop`, a plain `kill`) both stop the motion through the engine's safe stop, leave a
resumable stack naming why, and exit 130 (SIGINT) or 2 (SIGTERM, a fault) printing the resume
command; `rig capture --resume` then completes it."""

import os
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

import pytest

from capture.stack import read_stack

ROOT = Path(__file__).resolve().parents[3]


def rig_file(tmp_path: Path) -> Path:
    """The shipped sim rig (20x), slow enough that a signal lands while the rig is busy; the servos'
    reply timeout is the winch controller's 2 s instead of 0.5 s, since on a loaded machine the
    simulator's thread can be starved that long and the capture would fault before the signal."""
    text = resources.files("rig.devices.presets").joinpath("sim_rig.yaml").read_text(encoding="utf-8")
    slow = "backend: {kind: sim, baudrate: 1000000, timeout_s: 0.5}"
    assert slow in text
    path = tmp_path / "rig.yaml"
    path.write_text(text.replace(slow, slow.replace("0.5", "2.0")))
    return path


def early_exit(proc: subprocess.Popen, out: Path) -> str:
    """Why the capture ended before the signal: its stderr and the stack's reason."""
    _, stderr = proc.communicate()
    reason = read_stack(out).manifest.get("incomplete_reason") if (out / "manifest.json").is_file() else None
    return f"the capture ended by itself (status {proc.returncode}, stack reason {reason!r}):\n{stderr}"


@pytest.fixture
def small_plan_file(tmp_path):
    """8 shots: 4 stacks (every 90 deg) of 2 shots."""
    p = tmp_path / "small.yaml"
    p.write_text("name: small\nsector_deg: 90\nshots: [[0.12, 0.05], [0.22, 0.03]]\n")
    return str(p)


def rig(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.parametrize("sig,reason,code", [(signal.SIGINT, "interrupted", 130), (signal.SIGTERM, "stopped by SIGTERM", 2)],
                         ids=["SIGINT", "SIGTERM"])
def test_signal_stops_a_running_capture_and_the_stack_resumes(sig, reason, code, tmp_path, small_plan_file):
    cfg = rig_file(tmp_path)
    out = tmp_path / "stack"
    proc = rig("capture", "--config", str(cfg), "--plan", small_plan_file, "--out", str(out), "--no-progress")
    deadline = time.monotonic() + 120.0
    while not ((out / "manifest.json").is_file() and read_stack(out).images):  # a first shot recorded
        assert proc.poll() is None, early_exit(proc, out)
        assert time.monotonic() < deadline, "no image written"
        time.sleep(0.05)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr  # SIGTERM is a fault (2), Ctrl-C an interrupt (130)
    assert f"resume with: rig capture --resume {out}" in stderr
    assert "safe stop incomplete" not in stderr  # the winches and the arm were stopped
    stack = read_stack(out)
    assert stack.status == "incomplete" and reason in stack.manifest["incomplete_reason"]
    taken = [im.index for im in stack.images]
    assert 1 <= len(taken) < 8 and taken == list(range(len(taken)))
    done = rig("capture", "--resume", str(out), "--config", str(cfg), "--no-progress")
    stdout, stderr = done.communicate(timeout=300)
    assert done.returncode == 0, stderr
    stack = read_stack(out)
    assert stack.complete and [im.index for im in stack.images] == list(range(8))
