"""`rig reconstruct`'s options reach the engine as the library means them: no --max-image-px is the
library's default downscale, 0 or "full" is full size, a bad value names the option; --front-end,
--pairs and --gps-priors reach the pipeline's settings, and a real run of a small photo folder with
EXIF GPS takes them as position priors."""

import numpy as np
import pytest
from click.testing import CliRunner

import reconstruct.pipeline
from reconstruct.backend import MountOffset
import reconstruct.workers
from reconstruct.image_size import DEFAULT_MAX_IMAGE_PX
from rig.cli import main


class _Landmarks:
    points_world = np.zeros((5, 3))


class _Model:
    image_names = ("a.png", "b.png")
    landmarks = _Landmarks()


class _Result:
    num_registered = 2
    model = _Model()
    files = {"ply": "out/points.ply"}
    mount_offset = MountOffset(np.eye(4), 12.5, 1.25)
    report = {"input": {"prior_kind": "none"}, "pairs": {"selection": "exhaustive"},
              "registration": {"num_registered": 2, "unregistered": []}}


@pytest.fixture
def calls(monkeypatch):
    seen = []

    def fake_run(input_path, out, intrinsics_file, no_priors, max_image_px, workers, hand_eye, front_end, pairs,
                 gps_priors, progress=None, reuse_features=True, memory_budget_mb=None):
        seen.append({"max_image_px": max_image_px, "workers": workers, "hand_eye": hand_eye, "front_end": front_end,
                     "pairs": pairs, "gps_priors": gps_priors, "no_priors": no_priors,
                     "reuse_features": reuse_features, "memory_budget_mb": memory_budget_mb})
        return _Result()

    monkeypatch.setattr(reconstruct.pipeline, "run_reconstruct", fake_run)
    return seen


@pytest.mark.parametrize("args, expected", [((), DEFAULT_MAX_IMAGE_PX), (("--max-image-px", "0"), None),
                                            (("--max-image-px", "full"), None),
                                            (("--max-image-px", "1200"), 1200)])
def test_max_image_px(tmp_path, calls, args, expected):
    result = CliRunner().invoke(main, ["reconstruct", str(tmp_path), "--workers", "1", *args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert calls == [{"max_image_px": expected, "workers": 1, "hand_eye": None, "front_end": "sift", "pairs": "auto",
                      "gps_priors": None, "no_priors": False, "reuse_features": True, "memory_budget_mb": None}]
    assert "registered 2 of 2 images" in result.output
    assert "camera mount offset (hand-eye, tag_T_cam): 12.5 mm, 1.25 deg" in result.output


def test_bad_max_image_px_names_the_option(tmp_path, calls):
    result = CliRunner().invoke(main, ["reconstruct", str(tmp_path), "--workers", "1", "--max-image-px", "big"])
    assert result.exit_code == 2 and "--max-image-px" in result.output and "'big'" in result.output
    # checked before the dataset loads, by the option's name (not PipelineConfig's field)
    result = CliRunner().invoke(main, ["reconstruct", str(tmp_path), "--workers", "1", "--max-image-px", "8"])
    assert result.exit_code == 2 and "max-image-px must be at least 16 pixels" in result.output, result.output
    result = CliRunner().invoke(main, ["reconstruct", str(tmp_path), "--workers", "0"])
    assert result.exit_code == 2 and "'--workers': 0 is not in the range x>=1" in result.output, result.output
    assert calls == []


@pytest.mark.parametrize("args, starts", [(("--max-image-px", "big"), False), (("--no-priors", "--gps-priors"), False),
                                          ((), True)])
def test_the_workers_server_starts_only_once_the_options_hold(tmp_path, calls, monkeypatch, args, starts):
    started = []
    monkeypatch.setattr(reconstruct.workers, "start_forkserver", lambda: started.append(True))
    result = CliRunner().invoke(main, ["reconstruct", str(tmp_path), "--workers", "2", *args])
    assert result.exit_code == (0 if starts else 2), result.output
    assert started == ([True] if starts else [])


@pytest.mark.parametrize("args, expected", [
    (("--front-end", "klt"), {"front_end": "klt"}),
    (("--pairs", "prior"), {"pairs": "priors"}),
    (("--pairs", "sequential", "--front-end", "klt"), {"pairs": "sequential", "front_end": "klt"}),
    (("--pairs", "exhaustive"), {"pairs": "exhaustive"}),
    (("--gps-priors",), {"gps_priors": True}),
    (("--no-gps-priors",), {"gps_priors": False}),
    (("--no-priors",), {"no_priors": True, "gps_priors": None}),
    (("--fresh",), {"reuse_features": False}),
    (("--memory-budget", "900"), {"memory_budget_mb": 900.0, "reuse_features": True}),
])
def test_front_end_pairs_and_gps_flags_reach_the_engine(tmp_path, calls, args, expected):
    result = CliRunner().invoke(main, ["reconstruct", str(tmp_path), "--workers", "1", *args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert {k: calls[0][k] for k in expected} == expected


@pytest.mark.parametrize("args, named", [(("--front-end", "orb"), "--front-end"), (("--pairs", "all"), "--pairs"),
                                         (("--no-priors", "--gps-priors"), "--gps-priors"),
                                         (("--memory-budget", "0"), "--memory-budget")])
def test_bad_front_end_pairs_or_contradicting_priors_are_named(tmp_path, calls, args, named):
    result = CliRunner().invoke(main, ["reconstruct", str(tmp_path), "--workers", "1", *args])
    assert result.exit_code == 2 and named in result.output
    assert calls == []


@pytest.mark.parametrize("out, intrinsics", [("photos", None), (".", None), ("cal", "cal/K.txt")],
                         ids=["out-is-input", "out-holds-input", "out-holds-intrinsics"])
def test_an_output_folder_holding_an_input_is_refused_and_nothing_is_deleted(tmp_path, calls, monkeypatch, out, intrinsics):
    """--out equal to or above the photos (or the --intrinsics file) with --force deleted them."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "a.jpg").write_bytes(b"jpeg")
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "K.txt").write_text("500 0 320\n0 500 240\n0 0 1\n")
    args = ["reconstruct", "photos", "--out", out, "--force", "--workers", "1"]
    result = CliRunner().invoke(main, args + (["--intrinsics", intrinsics] if intrinsics else []))
    assert result.exit_code == 2 and "replacing it would delete the input; choose another --out" in result.output, result.output
    assert (tmp_path / "photos" / "a.jpg").read_bytes() == b"jpeg" and (tmp_path / "cal" / "K.txt").is_file()
    assert calls == []
