"""The exit-status policy end to end through the `rig` console script (click's runner on
`rig.cli.main`): 0 complete, 3 partial with what was skipped and why, 2 error, 130 interrupt with
the shot and the resume command; messages name the file, key and line and the fix."""

from click.testing import CliRunner

import rig.cli.capture_cmds
from capture.stack import read_stack
from rig.cli import main


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_unreadable_images_exit_2_with_each_reason(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    for name in ("a.jpg", "b.jpg", "c.png"):
        (photos / name).write_bytes(b"not an image")
    r = run("reconstruct", str(photos), "--out", str(tmp_path / "out"), "--workers", "1")
    assert r.exit_code == 2, r.output
    assert "rig: error: no image registered of 3" in r.output
    assert "image a.jpg skipped: image a.jpg: cannot decode" in r.output
    assert "reconstruct: features: done 3/3 images" in r.output  # a progress line per stage off a terminal
    assert (tmp_path / "out" / "report.json").is_file()  # what was found is still written


def test_capture_prints_the_next_command(tmp_path, fast_rig_file, small_plan):
    out = tmp_path / "stack"
    r = run("capture", "--plan", str(small_plan), "--config", str(fast_rig_file), "--out", str(out))
    assert r.exit_code == 0, r.output
    assert f"next: rig reconstruct {out}" in r.output
    assert "capture: plant1: done 3/3 shots" in r.output


def test_interrupted_capture_exits_130_naming_shot_and_resume(tmp_path, fast_rig_file, small_plan, monkeypatch):
    """Ctrl-C arrives as KeyboardInterrupt in the engine's loop (here raised once shot 1 is written)."""
    def interrupting(progress, label):
        def cb(done, total):
            if done == 2:
                raise KeyboardInterrupt
        return cb

    monkeypatch.setattr(rig.cli.capture_cmds, "shot_progress", interrupting)
    out = tmp_path / "stack"
    r = run("capture", "--plan", str(small_plan), "--config", str(fast_rig_file), "--out", str(out))
    assert r.exit_code == 130, r.output
    assert "rig: interrupted: interrupted after shot 1 (stack 1, 120 deg, shot 0)" in r.output
    assert f"resume with: rig capture --resume {out}" in r.output
    assert read_stack(out).status == "incomplete"
    r = run("reconstruct", str(out), "--workers", "1", "--out", str(tmp_path / "model"))
    assert r.exit_code in (2, 3), r.output  # 2 views 120 deg apart may not register: either way not complete
    hint = (f"stack {out} is incomplete (2 of 3 shots; interrupted after shot 1 (stack 1, 120 deg, shot 0)): "
            f"resume with: rig capture --resume {out}")
    assert f"rig: warning: {hint}" in r.output and f"  {hint}" in r.output
    monkeypatch.undo()
    r = run("capture", "--resume", str(out), "--config", str(fast_rig_file))
    assert r.exit_code == 0, r.output
    assert read_stack(out).complete


def test_config_check_fails_unreachable_plant_and_warns_absent_port(tmp_path, rig_text):
    p = tmp_path / "far.yaml"
    p.write_text(rig_text.replace("{id: plant3, xyz_m: [1.65, 0.7, 0.0]}", "{id: plant3, xyz_m: [5.0, 0.7, 0.0]}")
                 .replace("backend: {kind: sim, baudrate: 115200", "backend: {kind: real, port: /dev/ttyRIGABSENT, baudrate: 115200"))
    r = run("config", "check", str(p))
    assert r.exit_code == 2, r.output
    assert "circle15deg 0/120 shots reachable" in r.output
    assert "1 of 3 plants cannot be captured" in r.output and "x 5.36 m outside [0.05, 2.35] m" in r.output
    assert f"rig: warning: {p}: cable.backend.port: /dev/ttyRIGABSENT is not present on this machine" in r.output


def test_config_check_partial_when_some_shots_unreachable(tmp_path, rig_text):
    p = tmp_path / "edge.yaml"
    p.write_text(rig_text.replace("{id: plant3, xyz_m: [1.65, 0.7, 0.0]}", "{id: plant3, xyz_m: [2.2, 0.7, 0.0]}"))
    r = run("config", "check", str(p))
    assert r.exit_code == 3, r.output
    assert "rig: partial:" in r.output and "plant plant3:" in r.output and "shots unreachable (first: shot" in r.output


def test_nested_key_error_gives_the_key_line(tmp_path, rig_text):
    p = tmp_path / "bad.yaml"
    p.write_text(rig_text.replace("counts_per_m: 80000", "counts_per_m: -5"))
    line = 1 + p.read_text().splitlines().index(next(ln for ln in p.read_text().splitlines() if "counts_per_m" in ln))
    r = run("config", "check", str(p))
    assert r.exit_code == 2
    assert f"{p}: cable.counts_per_m (line {line}): counts_per_m must be > 0, got -5.0" in r.output


def test_missing_intrinsics_file_names_rig_file_and_key(tmp_path, rig_text):
    text = rig_text.replace("  K:\n    - [560.0, 0.0, 319.5]\n    - [0.0, 560.0, 239.5]\n    - [0.0, 0.0, 1.0]\n",
                            "  intrinsics_file: calib/cam.yaml\n")
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    line = 1 + text.splitlines().index("  intrinsics_file: calib/cam.yaml")
    r = run("config", "check", str(p))
    assert r.exit_code == 2
    assert (f"{p}: camera.intrinsics_file (line {line}): 'calib/cam.yaml' is {tmp_path / 'calib/cam.yaml'}, "
            "which does not exist") in r.output


def test_builtin_rig_named_by_its_path():
    r = run("capture", "--plan", "circle15deg", "--plant", "plant9")
    assert r.exit_code == 2
    assert "the built-in simulated rig (rig/devices/presets/sim_rig.yaml; give --config FILE for yours): no plant" in r.output


def test_a_capture_whose_plan_is_refused_leaves_no_stack_behind(tmp_path, rig_text, small_plan):
    """The refused plan left an empty stack stub, and the same --out was then refused as not empty."""
    far = tmp_path / "far.yaml"
    far.write_text(rig_text.replace("{id: plant1, xyz_m: [1.2, 0.7, 0.0]}", "{id: plant1, xyz_m: [5.0, 0.7, 0.0]}"))
    out = tmp_path / "stack"
    for _ in range(2):  # the second run gets the same refusal, not 'not empty'
        r = run("capture", "--plan", str(small_plan), "--config", str(far), "--plant", "plant1", "--out", str(out))
        assert r.exit_code == 2 and "plan refused before any motion" in r.output, r.output
        assert f"{out} was removed: it held no shot" in r.output and not out.exists()
    made = tmp_path / "made"  # a folder the user made (a mount point, say) is never removed
    made.mkdir()
    r = run("capture", "--plan", str(small_plan), "--config", str(far), "--plant", "plant1", "--out", str(made))
    assert r.exit_code == 2 and "was removed" not in r.output and made.is_dir(), r.output
