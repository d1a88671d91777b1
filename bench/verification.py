"""Benchmark: the two-set RANSAC verification of a stack's real pairs, per pair, in one or more
source trees, with an equality check of their answers.

    python bench/verification.py capture STACK CASES.pkl        # one in-process reconstruction
    python bench/verification.py compare CASES.pkl [--trees /work/wt/integ,.] [--repeat 3]

`capture` runs `reconstruct.pipeline.run_reconstruct` on STACK with one worker (so every pair
task runs in this process) and records the inputs of each `two_set_consensus` call (match sets,
K1, K2, the seeded settings, the prior) as plain arrays. `compare` replays every recorded call
`--repeat` times per tree, the trees taking turns (A, B, A, B, ...) under the same load, each in
a child process importing that tree's code (PYTHONPATH); it prints per tree the CPU seconds of
the verification (sum over the pairs of each pair's best repeat, and the total of all repeats),
the slowest pairs, and against the first tree the largest difference of E (unit Frobenius norm,
up to sign), of the score, and the number of pairs whose inlier masks or iteration counts differ.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# this folder's reconstruct.py would shadow the package of the tree on PYTHONPATH
sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def capture(stack: Path, cases_path: Path) -> None:
    """Record every `two_set_consensus` call of one single-worker reconstruction of `stack`."""
    import reconstruct.two_view as two_view
    from reconstruct.pipeline import run_reconstruct

    cases, original = [], two_view.two_set_consensus

    def recording(sets, K1, K2, config, prior=None):
        cases.append({"sets": {f.name: np.array(getattr(sets, f.name)) for f in dataclasses.fields(sets)},
                      "K1": np.array(K1), "K2": np.array(K2), "config": dataclasses.asdict(config),
                      "prior": None if prior is None else np.array(prior)})
        return original(sets, K1, K2, config, prior)

    two_view.two_set_consensus = recording
    with tempfile.TemporaryDirectory(prefix="rig-verification-") as out:
        result = run_reconstruct(stack, out, workers=1, reuse_features=False)
    with open(cases_path, "wb") as f:
        pickle.dump(cases, f)
    print(f"{len(cases)} pairs recorded into {cases_path} ({result.num_registered} images registered)")


def replay(cases_path: Path, out_path: Path) -> None:
    """Run every recorded call once with this process's `reconstruct`; answers and CPU seconds."""
    from reconstruct.tasks import init_worker
    from reconstruct.two_set_ransac import MatchSets, TwoSetRansacConfig, two_set_consensus

    init_worker()  # single-threaded BLAS and OpenCV, as in the pipeline's workers
    with open(cases_path, "rb") as f:
        cases = pickle.load(f)
    rows = []
    for case in cases:
        sets = MatchSets(**case["sets"])
        config = TwoSetRansacConfig(**case["config"])
        t0 = time.process_time()
        found = two_set_consensus(sets, case["K1"], case["K2"], config, case["prior"])
        cpu = time.process_time() - t0
        rows.append({"E": found.E, "h": found.hypothesis_inliers, "v": found.validation_inliers,
                     "score": found.score, "iterations": found.iterations, "cpu_s": cpu,
                     "size": (len(sets.h1), len(sets.v1))})
    with open(out_path, "wb") as f:
        pickle.dump(rows, f)


def _run_tree(tree: Path, cases: Path, out: Path) -> list[dict]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    subprocess.run([sys.executable, __file__, "replay", str(cases), str(out)], env=env, check=True)
    with open(out, "rb") as f:
        return pickle.load(f)


def _e_diff(a, b) -> float:
    if a is None or b is None:
        return 0.0 if a is None and b is None else np.inf
    return float(min(np.abs(a - b).max(), np.abs(a + b).max()))


def compare(cases: Path, trees: list[Path], repeat: int) -> None:
    """Replay the cases in every tree in turns; print CPU and the differences to the first tree."""
    runs: dict[int, list[list[dict]]] = {k: [] for k in range(len(trees))}
    with tempfile.TemporaryDirectory(prefix="rig-verification-") as work:
        for r in range(repeat):
            for k, tree in enumerate(trees):
                load = os.getloadavg()[0]
                rows = _run_tree(tree, cases, Path(work) / f"t{k}r{r}.pkl")
                runs[k].append(rows)
                print(f"tree {k} ({tree}) repeat {r}: verification CPU {sum(x['cpu_s'] for x in rows):.2f} s over "
                      f"{len(rows)} pairs, load {load:.2f} -> {os.getloadavg()[0]:.2f}", flush=True)
    best = {k: np.min([[x["cpu_s"] for x in rows] for rows in runs[k]], axis=0) for k in runs}
    ref = runs[0][0]
    for k, tree in enumerate(trees):
        rows = runs[k][0]
        e_diff = max(_e_diff(a["E"], b["E"]) for a, b in zip(ref, rows))
        s_diff = max(abs(a["score"] - b["score"]) if np.isfinite(a["score"]) else 0.0 for a, b in zip(ref, rows))
        masks = sum(not (np.array_equal(a["h"], b["h"]) and np.array_equal(a["v"], b["v"])) for a, b in zip(ref, rows))
        iters = sum(a["iterations"] != b["iterations"] for a, b in zip(ref, rows))
        same = all(_e_diff(a["E"], b["E"]) == _e_diff(a["E"], c["E"]) for rr in runs[k][1:] for a, b, c in
                   zip(ref, rows, rr))
        print(f"tree {k} ({tree}): CPU per pair best of {repeat} sum {best[k].sum():.2f} s (mean "
              f"{1000 * best[k].mean():.1f} ms, max {1000 * best[k].max():.0f} ms); against tree 0: max |dE| "
              f"{e_diff:.2e}, max |d score| {s_diff:.2e}, pairs with other inlier masks {masks}, other iteration "
              f"counts {iters}; repeats identical: {same}")
    order = np.argsort(-best[0])[:8]
    print("slowest pairs (hypothesis, validation matches): " + ", ".join(
        f"#{i} ({ref[i]['size'][0]}, {ref[i]['size'][1]}) " + " / ".join(f"{1000 * best[k][i]:.0f}" for k in best)
        + " ms" for i in order))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("capture")
    c.add_argument("stack", type=Path)
    c.add_argument("cases", type=Path)
    r = sub.add_parser("replay")
    r.add_argument("cases", type=Path)
    r.add_argument("out", type=Path)
    m = sub.add_parser("compare")
    m.add_argument("cases", type=Path)
    m.add_argument("--trees", default=".", help="comma-separated source trees, run in turns")
    m.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    if args.command == "capture":
        capture(args.stack, args.cases)
    elif args.command == "replay":
        replay(args.cases, args.out)
    else:
        compare(args.cases.resolve(), [Path(t).resolve() for t in args.trees.split(",")], args.repeat)


if __name__ == "__main__":
    main()
