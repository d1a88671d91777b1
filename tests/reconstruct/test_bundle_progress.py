"""Live progress inside a bundle adjustment: every Levenberg-Marquardt iteration is heard as it
ends (GTSAM's iteration hook), with the error the optimiser itself reports, and a Ctrl-C raised
while it runs ends the optimisation at the next iteration instead of after the last."""

from __future__ import annotations

import numpy as np
import pytest
from sfm_scene import make_scene, perturb_pose, verified_pairs

from reconstruct.bundle import BundleConfig, bundle_adjust, problem_from_landmarks
from reconstruct.progress import iteration_reporter
from reconstruct.tracks import build_tracks
from reconstruct.triangulate import TriangulationConfig, triangulate_tracks


@pytest.fixture(scope="module")
def problem():
    scene = make_scene(0, num_points=300)
    rng = np.random.default_rng(1)
    tags = [perturb_pose(rng, T, 0.01, 1.0) for T in scene.world_T_cams]
    intr = [scene.intrinsics] * len(scene.features)
    lm, _ = triangulate_tracks(build_tracks(verified_pairs(scene)), scene.features, intr, tags,
                               TriangulationConfig(max_reprojection_error_px=40.0))
    return problem_from_landmarks(lm, scene.features, intr, tags, tags)


CFG = BundleConfig(prior_position_sigma_m=0.01, prior_rotation_sigma_deg=1.0)


def test_every_iteration_is_reported_as_it_ends(problem):
    heard = []
    res = bundle_adjust(problem, CFG, lambda k, error, elapsed_s: heard.append((k, error, elapsed_s)))
    rep = res.report
    assert rep.iterations >= 2
    assert [k for k, _, _ in heard] == list(range(1, rep.iterations + 1))
    errors = np.array([e for _, e, _ in heard])
    assert errors[0] < rep.initial_graph_error  # the tags are 1 cm off: the first step already gains
    assert np.all(np.diff(errors) <= 1e-9 * errors[:-1])  # LM keeps only steps that lower the error
    assert errors[-1] == pytest.approx(rep.final_graph_error, rel=1e-9)
    times = [t for _, _, t in heard]
    assert times == sorted(times) and times[-1] <= rep.lap_times_s["optimize"]


def test_the_reporter_names_round_iteration_error_and_time(problem):
    events = []
    on_iteration = iteration_reporter(lambda *event: events.append(event), "bundle", "coarse")
    res = bundle_adjust(problem, CFG, on_iteration)
    assert len(events) == res.report.iterations
    stage, done, total, detail = events[0]
    assert (stage, done, total) == ("bundle", 1, None)
    assert detail.startswith("coarse: iteration 1, error ") and detail.endswith(" s")
    assert iteration_reporter(None, "bundle") is None


def test_an_interrupt_ends_the_optimisation_at_the_next_iteration(problem):
    heard = []

    def interrupt(k, error, elapsed_s):
        heard.append(k)
        if k == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        bundle_adjust(problem, CFG, interrupt)
    assert heard == [1, 2]
