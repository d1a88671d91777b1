"""The `rig` group's process set-up: a command's process freezes the garbage collector's objects
as it exits, after the command has finished and printed, so that the interpreter's finalization
does not trace every imported module's objects; and a command whose output's reader went away ends
quietly."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

# registered before the command's own handler, so it runs after it (atexit runs last-in first-out)
PROBE = """
import atexit, gc, runpy, sys
atexit.register(lambda: print("frozen at exit:", gc.get_freeze_count() > 0, flush=True))
print("frozen before:", gc.get_freeze_count() > 0, flush=True)
sys.argv = ["rig", *sys.argv[1:]]
runpy.run_module("rig.cli", run_name="__main__")
"""


def test_a_command_process_freezes_the_collector_as_it_exits(tmp_path):
    missing = tmp_path / "missing.yaml"
    proc = subprocess.run([sys.executable, "-c", PROBE, "config", "check", str(missing)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr  # the command ran (and failed on the missing file) as usual
    assert "rig: error:" in proc.stderr and "missing.yaml" in proc.stderr
    assert proc.stdout.splitlines() == ["frozen before: False", "frozen at exit: True"]


def test_a_reader_that_went_away_ends_the_command_quietly_with_141(tmp_path):
    """`rig queue ls | head`: the reader closed its end before rig wrote, so the write fails with
    EPIPE; rig ends as a tool that SIGPIPE ends (status 141), with no 'Broken pipe' error line."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RIG_DATA_DIR": str(tmp_path / "data")}
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "queue", "ls"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # the reader is gone before anything is written
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141 and "Broken pipe" not in err and "Traceback" not in err, err
