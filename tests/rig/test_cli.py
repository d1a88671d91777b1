"""The `rig` console script end to end (click's runner, the simulated rig)."""

import numpy as np
from click.testing import CliRunner

from capture.stack import read_stack
from rig.cli import main


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_config_check_ok_and_bad(tmp_path, fast_rig_file):
    r = run("config", "check", str(fast_rig_file))
    assert r.exit_code == 0, r.output
    assert "OK" in r.output and "circle15deg 120/120 shots reachable" in r.output
    bad = tmp_path / "bad.yaml"
    bad.write_text(fast_rig_file.read_text().replace("counts_per_m: 80000", "counts_per_m: lots"))
    r = run("config", "check", str(bad))
    assert r.exit_code == 2
    assert "bad.yaml: cable.counts_per_m (line" in r.output and "expected a number, got 'lots'" in r.output


def test_plan_show(tmp_path):
    png = tmp_path / "v.png"
    r = run("plan", "show", "circle15deg", "--png", str(png))
    assert r.exit_code == 0, r.output
    assert "120 shots in 24 stacks every 15 deg" in r.output and "reachable: 120/120" in r.output
    assert "estimated duration" in r.output and "base path" in r.output
    rows = [line.split() for line in r.output.splitlines() if line.strip().endswith("yes")]
    assert len(rows) == 120 and [int(row[0]) for row in rows] == list(range(120))
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_plan_show_unknown_plan():
    r = run("plan", "show", "nosuchplan")
    assert r.exit_code == 2 and "unknown plan 'nosuchplan'" in r.output


def test_capture_cli_writes_complete_stack(tmp_path, fast_rig_file, small_plan):
    out = tmp_path / "stack"
    r = run("capture", "--plan", str(small_plan), "--config", str(fast_rig_file), "--out", str(out), "--no-progress")
    assert r.exit_code == 0, r.output
    st = read_stack(out)
    assert st.complete and len(st.images) == 3
    r = run("capture", "--resume", str(out))
    assert r.exit_code == 2 and "already complete" in r.output


def test_capture_default_out_goes_to_data_dir(tmp_path, fast_rig_file, small_plan, monkeypatch):
    monkeypatch.setenv("RIG_DATA_DIR", str(tmp_path / "data"))
    r = run("capture", "--plan", str(small_plan), "--config", str(fast_rig_file), "--plant", "all", "--no-progress")
    assert r.exit_code == 0, r.output
    stacks = sorted((tmp_path / "data" / "stacks").iterdir())
    assert [s.name.split("-")[1] for s in stacks] == ["plant1", "plant2", "plant3"]
    assert all(read_stack(s).complete for s in stacks)


def test_capture_unknown_plant(fast_rig_file):
    r = run("capture", "--plan", "circle15deg", "--config", str(fast_rig_file), "--plant", "plant9")
    assert r.exit_code == 2 and "no plant 'plant9'" in r.output


def test_calibrate_recovers_sim_camera(tmp_path):
    import cv2

    from rig.core.intrinsics_file import read_intrinsics_file
    from rig.devices.camera.calibrate import render_board_views
    from rig.devices.config import default_rig_config

    intr = default_rig_config().camera_intrinsics()
    views = render_board_views(intr, 9, 6, 0.025, 16, np.random.default_rng(4))
    for k, im in enumerate(views):
        cv2.imwrite(str(tmp_path / f"board{k:02d}.png"), im)
    out = tmp_path / "intrinsics.yaml"
    r = run("calibrate", str(tmp_path), "--board", "9x6", "--square-mm", "25", "--out", str(out))
    assert r.exit_code == 0, r.output
    got = read_intrinsics_file(out)
    assert abs(got.K[0, 0] / intr.K[0, 0] - 1) < 0.005 and abs(got.K[1, 1] / intr.K[1, 1] - 1) < 0.005
    assert np.linalg.norm(got.K[:2, 2] - intr.K[:2, 2]) < 2.0


def test_calibrate_bad_board_argument(tmp_path):
    (tmp_path / "a.png").write_bytes(b"x")
    r = run("calibrate", str(tmp_path / "a.png"), "--board", "nine", "--square-mm", "25")
    assert r.exit_code == 2 and "COLSxROWS" in r.output


def test_frames_by_rate_and_errors(tmp_path):
    import cv2

    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    rng = np.random.default_rng(0)
    base = (rng.random((120, 400, 3)) * 255).astype(np.uint8)
    for k in range(30):
        w.write(np.ascontiguousarray(base[:, 4 * k : 4 * k + 160]))
    w.release()
    r = run("frames", str(video), "--rate", "2", "--out", str(tmp_path / "f"))
    assert r.exit_code == 0, r.output
    assert "6 frames written" in r.output
    assert len(list((tmp_path / "f").iterdir())) == 6
    r = run("frames", str(tmp_path / "missing.avi"), "--rate", "2", "--out", str(tmp_path / "g"))
    assert r.exit_code == 2 and f"video {tmp_path / 'missing.avi'} not found" in r.output, r.output
    r = run("frames", str(video), "--out", str(tmp_path / "g"))
    assert r.exit_code == 2 and "exactly one of --overlap and --rate" in r.output
