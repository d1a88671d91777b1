"""The systemd units: `systemd-analyze verify` passes, they carry the hardening and signal
settings the README promises, and the worker speaks sd_notify (READY, WATCHDOG, STOPPING) and
stops cleanly on SIGTERM as rig-worker.service expects."""

import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
UNITS = REPO / "systemd"
HARDENING = {"NoNewPrivileges": "yes", "ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes",
             "ProtectKernelTunables": "yes", "ProtectKernelModules": "yes", "ProtectControlGroups": "yes",
             "RestrictSUIDSGID": "yes", "RestrictNamespaces": "yes", "LockPersonality": "yes",
             "CapabilityBoundingSet": "", "SystemCallArchitectures": "native", "SystemCallFilter": "@system-service",
             "StateDirectory": "rig", "LogsDirectory": "rig", "User": "rig", "UMask": "0022",
             "StandardOutput": "journal", "StandardError": "journal"}


def unit(name: str) -> dict[str, list[str]]:
    """KEY -> values (repeatable keys such as DeviceAllow keep every value), comments skipped."""
    out: dict[str, list[str]] = {}
    for line in (UNITS / name).read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")):
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


def test_the_old_nightly_capture_units_are_gone():
    assert sorted(p.name for p in UNITS.iterdir()) == ["rig-report.service", "rig-report.timer", "rig-scan.service",
                                                        "rig-scan.timer", "rig-worker.service"]


@pytest.mark.parametrize("name", ["rig-worker.service", "rig-scan.service", "rig-report.service"])
def test_hardening(name):
    u = unit(name)
    for key, value in HARDENING.items():
        assert u.get(key) == [value], (name, key, u.get(key))
    assert u["ExecStart"][0].startswith("/opt/rig/venv/bin/rig ")
    assert u["KillMode"] == ["mixed"]


def test_worker_unit():
    u = unit("rig-worker.service")
    assert u["Type"] == ["notify"] and u["Restart"] == ["on-failure"] and int(u["WatchdogSec"][0]) >= 60
    assert u["KillSignal"] == ["SIGTERM"] and u["PrivateDevices"] == ["yes"] and u["IOSchedulingClass"] == ["idle"]
    assert "SupplementaryGroups" not in u and "DeviceAllow" not in u


def test_scan_unit_and_timer():
    u = unit("rig-scan.service")
    assert u["Type"] == ["oneshot"] and u["ExecStart"] == ["/opt/rig/venv/bin/rig scan --resume --no-progress"]
    assert u["KillSignal"] == ["SIGINT"]  # the capture's safe stop runs on KeyboardInterrupt (and on SIGTERM)
    assert u["SupplementaryGroups"] == ["dialout video"] and u["DevicePolicy"] == ["closed"]
    assert u["DeviceAllow"] == ["char-ttyUSB rw", "char-ttyACM rw", "char-video4linux rw"]
    assert "PrivateDevices" not in u
    t = unit("rig-scan.timer")
    assert t["OnCalendar"] == ["*-*-* 01:00:00"] and t["Persistent"] == ["false"]


def test_systemd_analyze_verify(tmp_path):
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is absent: apt-get install systemd (CI installs it)")
    rig_script = Path(sys.prefix) / "bin" / "rig"
    if not rig_script.is_file():
        pytest.skip(f"{rig_script} is absent: the units' ExecStart needs an installed rig")
    root = tmp_path / "root"
    (root / "usr/lib/systemd").mkdir(parents=True)
    shutil.copytree("/usr/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
    (root / "etc/systemd/system").mkdir(parents=True)
    (root / "opt/rig/venv/bin").mkdir(parents=True)
    shutil.copy2(rig_script, root / "opt/rig/venv/bin/rig")  # the installed console script, as the README's venv has it
    for p in UNITS.iterdir():
        shutil.copy(p, root / "etc/systemd/system" / p.name)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", "--generators=no", f"--root={root}",
                        *(str(root / "etc/systemd/system" / p.name) for p in sorted(UNITS.iterdir()))],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


def test_worker_notifies_systemd_and_stops_on_sigterm(tmp_path):
    sock_path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(60)
    env = dict(os.environ, PYTHONPATH=str(REPO), RIG_DATA_DIR=str(tmp_path / "data"), NOTIFY_SOCKET=str(sock_path),
               WATCHDOG_USEC="200000")
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "worker", "--json"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        messages = [sock.recv(4096).decode() for _ in range(3)]
        assert messages[0].startswith("READY=1\nSTATUS=worker ") and "local executor, 1 slot(s)" in messages[0]
        assert messages[1:] == ["WATCHDOG=1", "WATCHDOG=1"]  # pinged while idle, every WATCHDOG_USEC / 2
        psutil = pytest.importorskip("psutil")
        p = psutil.Process(proc.pid)
        assert p.nice() == max(10, os.nice(0)) and p.ionice().ioclass == psutil.IOPRIO_CLASS_IDLE  # never slows a capture
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        while (msg := sock.recv(4096).decode()) == "WATCHDOG=1":
            pass
        assert msg == "STOPPING=1"
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, err
    assert "SIGTERM: finishing or giving back the running job, then stopping" in err
    assert (tmp_path / "data" / "jobs.sqlite3").is_file()


def test_the_report_unit_writes_the_report_each_morning(tmp_path):
    """Nothing ran `rig report` unattended: the nightly pipeline ended at the analyses, and the
    README's 'the worker calls build_report' was not so. rig-report.timer starts rig-report.service
    each morning; its command, run with the unit's environment on a data directory, writes the
    pages where the unit says."""
    import numpy as np

    sys.path.insert(0, str(REPO / "tests" / "rig" / "analysis"))
    from synthetic import tray_and_cylinder, write_recon

    t = unit("rig-report.timer")
    assert t["OnCalendar"] == ["*-*-* 07:00:00"] and t["Unit"] == ["rig-report.service"]
    u = unit("rig-report.service")
    assert u["Type"] == ["oneshot"] and u["PrivateNetwork"] == ["yes"] and "DeviceAllow" not in u
    data = tmp_path / "var-lib-rig"
    pts, cols = tray_and_cylinder(np.random.default_rng(0), (1.2, 0.7, 0.0), 0.04, 0.05, n_plant=1500, n_tray=2000)
    write_recon(data / "stacks" / "20261201T020000Z-plant1-circle15deg", pts, cols, "plant1", "2026-12-01T02:00:00Z")
    unit_env = dict(kv.partition("=")[::2] for kv in u["Environment"])
    assert unit_env["RIG_DATA_DIR"] == "/var/lib/rig" and unit_env["RIG_CONFIG"] == "/etc/rig/rig.yaml"
    env = dict(os.environ, PYTHONPATH=str(REPO), RIG_DATA_DIR=str(data), MPLCONFIGDIR=str(tmp_path / "mpl"))
    env.pop("RIG_CONFIG", None)  # /etc/rig/rig.yaml is the board's; the data directory is what the report reads
    (command,) = u["ExecStart"]
    args = command.replace("/var/lib/rig", str(data)).split()
    assert args[0] == "/opt/rig/venv/bin/rig"
    r = subprocess.run([sys.executable, "-m", "rig.cli", *args[1:]], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (data / "report" / "index.html").is_file() and (data / "report" / "night-2026-11-30.html").is_file()
