"""`rig sim vehicle` as its own process, driven by `rig mission upload` and `verify`."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from missions.mission_source import load_items
from rig.cli import main

ROOT = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sim_vehicle_command(tmp_path):
    port = free_udp_port()
    truth = tmp_path / "truth.json"
    proc = subprocess.Popen([sys.executable, "-c", "from rig.cli import main; main()", "sim", "vehicle", "--connect", f"udpin:127.0.0.1:{port}",
                             "--loss", "0.1", "--seed", "3", "--duration", "20", "--truth", str(truth)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        link = ["--connect", f"udpout:127.0.0.1:{port}", "--item-timeout", "0.25", "--wait-heartbeat", "6"]
        grass = str(ROOT / "missions" / "grass.yaml")
        result = CliRunner().invoke(main, ["mission", "upload", grass, *link], catch_exceptions=False)
        assert result.exit_code == 0, result.output
        result = CliRunner().invoke(main, ["mission", "verify", grass, *link], catch_exceptions=False)
        n = len(load_items(grass))
        assert result.exit_code == 0 and f"verified: all {n} items match" in result.output, result.output
    finally:
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err.decode()
    assert '"shots": []' in truth.read_text()


def test_sim_vehicle_options_out_of_range_are_usage_errors():
    for args, message in [(["--loss", "2"], "'--loss': 2.0 is not in the range 0.0<=x<1.0"),
                          (["--reorder", "-1"], "'--reorder': -1.0 is not in the range"),
                          (["--time-scale", "0"], "'--time-scale': 0.0 is not in the range x>=1.0"),
                          (["--connect", "tcp:127.0.0.1:5760"], "'tcp:127.0.0.1:5760': expected udpin:HOST:PORT"),
                          (["--connect", "udpin:0.0.0.0:99999"], "(port 0..65535)"),
                          (["--home", "95,0,0"], "latitude 95 / longitude 0 out of range"),
                          (["--param", "FENCE_NOPE=1"], "parameter 'FENCE_NOPE' is not one it has"),
                          (["--param", "FENCE_ENABLE"], "expected NAME=VALUE with a finite number")]:
        result = CliRunner().invoke(main, ["sim", "vehicle", *args, "--duration", "0.1"])
        assert result.exit_code == 2 and message in result.output and result.exception is not None \
            and not isinstance(result.exception, (ValueError, OverflowError)), (args, result.output)
