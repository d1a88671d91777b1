"""`rig`'s help fits and marks what is required, -v/-q do what the README says, every flag the
README's command section documents exists, and outputs are never mixed or lost silently."""

import logging
import re
from pathlib import Path

import click
import cv2
import numpy as np
from click.testing import CliRunner

from rig.cli import main
from rig.cli.progress import StageProgress

README = Path(__file__).resolve().parents[3] / "README.md"


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _commands(group: click.Group, prefix=()):
    for name, cmd in group.commands.items():
        yield prefix + (name,), cmd
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, prefix + (name,))


def test_every_command_has_a_short_help_that_fits():
    for path, cmd in _commands(main):
        assert cmd.short_help and len(cmd.short_help) <= 45 and not cmd.short_help.endswith("..."), path
    r = run("--help")
    listing = r.output.split("Commands:")[1]
    assert r.exit_code == 0 and "..." not in listing
    assert "Exit status: 0 complete, 3 done but partial" in r.output


def test_required_options_are_marked():
    r = run("capture", "--help")
    assert "[required unless --resume]" in r.output
    r = run("calibrate", "camera", "-h")
    assert re.search(r"--square-mm FLOAT\s+Side of one board square \(or circle spacing\)\s+in mm.\s+\[x>0; required\]", r.output), r.output


def test_verbosity_levels(tmp_path, monkeypatch):
    for marker in ("INVOCATION_ID", "JOURNAL_STREAM", "NOTIFY_SOCKET"):  # a console, not a service
        monkeypatch.delenv(marker, raising=False)
    plan = tmp_path / "small.yaml"
    plan.write_text("name: small\nsector_deg: 120\nshots: [[0.15, 0.05]]\n")
    for args, level in (((), logging.WARNING), (("-v",), logging.INFO), (("-vv",), logging.DEBUG), (("-q",), logging.ERROR)):
        r = run(*args, "plan", "show", str(plan), "--brief", "--png", str(tmp_path / "p.png"))
        assert r.exit_code == 0, r.output
        assert logging.getLogger().level == level, args
    monkeypatch.setenv("INVOCATION_ID", "0123")  # under systemd the journal gets INFO by default
    assert run("plan", "show", str(plan), "--brief", "--png", str(tmp_path / "p.png")).exit_code == 0
    assert logging.getLogger().level == logging.INFO
    r = run("-v", "-q", "plan", "show", "zigzag")
    assert r.exit_code == 2 and "-v and -q exclude each other" in r.output


def test_every_documented_flag_exists():
    lines = [ln.strip() for ln in README.read_text().splitlines() if ln.startswith("    rig ")]
    assert len(lines) >= 15
    checked = 0
    for line in lines:
        words = line.split()[1:]
        cmd: click.Command = main
        while isinstance(cmd, click.Group) and len(words) > 1 and words[0] in cmd.commands \
                and isinstance(cmd.commands[words[0]], click.Group) and words[1] in cmd.commands[words[0]].commands:
            cmd = cmd.commands[words.pop(0)]
        for sub, rest in _documented_in(cmd, words):
            names = {o for p in sub.params for o in (*p.opts, *p.secondary_opts)}
            for flag in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", " ".join(rest)):
                if sub is main:
                    assert flag in ("-v", "-vv", "-q"), f"{line}: {flag}"
                    continue
                assert flag in names, f"{line}: {flag} is not an option of {sub.name}"
                checked += 1
    assert checked >= 30


def _documented_in(group: click.Command, words: list[str]):
    """(command, its words) for one README synopsis below `group`; " | "-separated alternatives
    that start with a subcommand (`rig queue add STACK | ls | show ID`) are each their own."""
    if not isinstance(group, click.Group):
        yield group, words
        return
    if not words or words[0] not in group.commands:
        yield group, words
        return
    for alt in " ".join(words).split(" | "):
        alt_words = alt.split()
        if alt_words and alt_words[0] in group.commands:
            current = group.commands[alt_words[0]]
            yield current, alt_words[1:]
        else:  # an alternative of the previous subcommand's options (`--once | --drain`)
            yield current, alt_words


def test_reconstruct_refuses_a_non_empty_output(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.ply").write_text("earlier run")
    r = run("reconstruct", str(tmp_path), "--out", str(out))
    assert r.exit_code == 2
    assert f"output folder {out} is not empty (1 entries): choose another --out, or add --force" in r.output
    assert (out / "old.ply").read_text() == "earlier run"


def _video(path: Path, frames: int = 12) -> None:
    rng = np.random.default_rng(0)
    scene = (rng.random((240, 600, 3)) * 255).astype(np.uint8)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 240))
    for k in range(frames):
        writer.write(scene[:, 20 * k:20 * k + 320].copy())
    writer.release()


def test_frames_force_replaces_atomically(tmp_path):
    video = tmp_path / "v.avi"
    _video(video)
    out = tmp_path / "frames"
    out.mkdir()
    (out / "stale.png").write_bytes(b"x")
    r = run("frames", str(video), "--rate", "5", "--out", str(out))
    assert r.exit_code == 2 and "add --force to replace it" in r.output
    assert sorted(p.name for p in out.iterdir()) == ["stale.png"]
    r = run("frames", str(video), "--rate", "5", "--out", str(out), "--force")
    assert r.exit_code == 0, r.output
    assert "frames: frames: done 12/12 frames in " in r.output  # progress off a terminal
    names = sorted(p.name for p in out.iterdir())
    assert "stale.png" not in names and len(names) >= 5 and all(n.endswith(".png") for n in names)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".frames.")]  # no temp folder left


def test_stage_progress_lines_off_a_terminal(tmp_path):
    import io

    stream = io.StringIO()
    progress = StageProgress("reconstruct", enabled=True, tty=False, stream=stream)
    progress("features", 0, 8)
    for k in range(1, 9):
        progress("features", k, 8)
    progress("features", 8, 8)  # the lap's end after the last item
    progress("bundle", 0, None)
    progress("bundle", 1, 1)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "reconstruct: features (8 images) ..."
    assert [ln.split(",")[0] for ln in lines[1:4]] == ["reconstruct: features: 2/8 images", "reconstruct: features: 4/8 images",
                                                         "reconstruct: features: 6/8 images"]
    assert "about" in lines[1] and "s left" in lines[1]
    assert lines[4].startswith("reconstruct: features: done 8/8 images in ")
    assert lines[5:] == ["reconstruct: bundle ...", lines[6]] and lines[6].startswith("reconstruct: bundle: done in ")
    assert "\r" not in stream.getvalue()
    quiet = io.StringIO()
    StageProgress("reconstruct", enabled=False, stream=quiet)("features", 0, 3)
    assert quiet.getvalue() == ""


def test_bundle_iterations_are_shown_as_they_happen():
    """Off a terminal a line at the first and every fifth iteration; on a terminal beside the bar."""
    import io

    stream = io.StringIO()
    progress = StageProgress("reconstruct", enabled=True, tty=False, stream=stream)
    progress("bundle", 0, None)
    for k in range(1, 8):
        progress("bundle", k, None, f"coarse: iteration {k}, error {100 - k}, {0.1 * k:.1f} s")
    progress("bundle", 1, 1)
    lines = stream.getvalue().splitlines()
    assert lines[:3] == ["reconstruct: bundle ...", "reconstruct: bundle: coarse: iteration 1, error 99, 0.1 s",
                         "reconstruct: bundle: coarse: iteration 5, error 95, 0.5 s"]
    assert len(lines) == 4 and lines[3].startswith("reconstruct: bundle: done in ")
    tty = io.StringIO()
    progress = StageProgress("reconstruct", enabled=True, tty=True, stream=tty)
    progress("bundle", 0, None)
    progress("bundle", 3, None, "polish: iteration 3, error 12.5, 0.4 s")
    assert "polish: iteration 3, error 12.5, 0.4 s" in tty.getvalue()
    progress.close()


def test_plan_show_preview_says_what_it_draws(tmp_path):
    plan = tmp_path / "small.yaml"
    plan.write_text("name: small\nsector_deg: 120\nshots: [[0.15, 0.05], [0.2, 0.05]]\n")
    png = tmp_path / "p.png"
    r = run("plan", "show", str(plan), "--brief", "--png", str(png))
    assert r.exit_code == 0, r.output
    assert "note: durations are for the rig's real speeds; this simulated rig runs 20x faster" in r.output
    assert "(path in shot order, stacks numbered, unreachable shots as red crosses)" in r.output
    image = cv2.imread(str(png))
    assert image.shape[1] > 2.5 * image.shape[0]  # 3D view, top view, height by shot side by side


def test_a_folder_named_like_a_calibrate_subcommand_is_pointed_out(tmp_path, monkeypatch):
    """`rig calibrate camera` with a photo folder called camera here: the word is the subcommand
    (as it always was), and the warning says how to mean the folder instead."""
    (tmp_path / "camera").mkdir()
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, ["calibrate", "camera", "--board", "9x6", "--square-mm", "25"])
    assert r.exit_code == 2 and "Missing argument 'IMAGES...'" in r.output
    assert ("'camera' is read as the subcommand 'rig calibrate camera', although a file or folder of that name is "
            "here: to use it as input, write ./camera") in r.output
    r = CliRunner().invoke(main, ["calibrate", "./camera", "--board", "9x6", "--square-mm", "25"])
    assert r.exit_code == 2 and "no image files in ./camera" in r.output and "subcommand" not in r.output
