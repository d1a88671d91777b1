"""Benchmark: the end of `rig reconstruct`, from the last bundle round to the process's exit.

    python bench/tail.py STACK --store DIR [--trees /work/wt/integ,.] [--repeat 4]
    PYTHONPATH=TREE python bench/tail.py STACK --store DIR --exports [--repeat 7]

DIR is the output folder of an earlier run on STACK (its features.db is what makes the runs
here re-runs: the front end is read from it, so only the back end and the outputs run). The
first form runs the console script (`python -m rig.cli -v reconstruct STACK --out COPY --force`)
over a fresh copy of DIR per run, the trees taking turns, and prints from the log's timestamps
the seconds from the polish round's end to the "exported" line (model assembly, PLY, COLMAP
text, cameras.json), from there to the "reconstruction:" line (the wait for the camera plot, the
report) and from there to the process's end (the plot process's shutdown, the output folder
swapped in, the summary, the interpreter's exit), with the load average. The second form runs
the pipeline once in this process (the PYTHONPATH tree's code, no worker processes), prints the
store keys it hashed (`feature_store.settings_hash` calls and their time) and times
`write_colmap_text` and `plot_camera_sets` on its model, `--repeat` calls each.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from wall_timeline import STAMP, _clock_s, _load, _now_clock_s

# this folder's reconstruct.py would shadow the package imported by --exports
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

STEPS = ("polish -> exported", "exported -> report", "report -> end", "polish -> end")


def rerun(tree: Path, stack: Path, store: Path, out: Path) -> dict:
    """One console-script re-run from `tree` over a copy of `store`; the tail's steps in seconds."""
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(store, out)
    log_path = out.with_suffix(".log")
    with open(log_path, "w") as log:
        proc = subprocess.run([sys.executable, "-m", "rig.cli", "-v", "reconstruct", str(stack), "--out", str(out),
                               "--force"], stdout=subprocess.DEVNULL, stderr=log, cwd=tree,
                              env=dict(os.environ, PYTHONPATH=str(tree)), check=False)
    end = _now_clock_s()
    if proc.returncode not in (0, 3):
        raise SystemExit(f"{tree}: rig reconstruct exited with {proc.returncode} (log: {log_path})")
    marks = {}
    for line in log_path.read_text().splitlines():
        if (m := STAMP.match(line)) is None:
            continue
        for key, start in (("polish", "bundle round polish"), ("exported", "exported "), ("report", "reconstruction:")):
            if m.group(3).startswith(start):
                marks[key] = _clock_s(m.group(1))
    if len(marks) < 3:
        raise SystemExit(f"{log_path}: no polish round, export or reconstruction line (a stack without priors?)")
    return dict(zip(STEPS, (marks["exported"] - marks["polish"], marks["report"] - marks["exported"],
                            end - marks["report"], end - marks["polish"])))


def tails(args) -> None:
    trees = [Path(t).resolve() for t in args.trees.split(",")]
    runs: dict[int, list[dict]] = {k: [] for k in range(len(trees))}
    work = Path(tempfile.mkdtemp(prefix="rig-bench-tail-"))
    try:
        for r in range(args.repeat):
            for k, tree in enumerate(trees):
                load = _load()
                res = rerun(tree, args.stack.resolve(), args.store.resolve(), work / f"tree{k}")
                runs[k].append(res)
                print(f"tree {k} ({tree}) run {r}, load {load:.2f}: "
                      + ", ".join(f"{step} {res[step]:.3f} s" for step in STEPS), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    for k, tree in enumerate(trees):
        print(f"tree {k} ({tree}), median of {args.repeat}: "
              + ", ".join(f"{step} {statistics.median(x[step] for x in runs[k]):.3f} s" for step in STEPS))


def exports(args) -> None:
    import reconstruct.feature_store as store
    from reconstruct.export import plot_camera_sets, prepare_plotting, write_colmap_text
    from reconstruct.pipeline import run_reconstruct

    hashing = {"calls": 0, "s": 0.0}
    settings_hash = store.settings_hash

    def counted(*parts):
        t0 = time.perf_counter()
        try:
            return settings_hash(*parts)
        finally:
            hashing["calls"] += 1
            hashing["s"] += time.perf_counter() - t0

    store.settings_hash = counted  # image_key and pair_key look it up in the module at each call
    with tempfile.TemporaryDirectory(prefix="rig-bench-tail-") as tmp:
        out = Path(tmp) / "out"
        shutil.copytree(args.store, out)
        result = run_reconstruct(args.stack, out, workers=1)  # no worker processes: the store has it all
        model, front = result.model, result.report["front_end"]
        print(f"re-run: {front['images_from_store']} images and {front['pairs_from_store']} pairs from the store; "
              f"settings_hash {hashing['calls']} calls, {1000 * hashing['s']:.1f} ms")
        prepare_plotting()  # as the pipeline's plot process has done before it draws
        before = [T for T in model.initial_world_T_cams if T is not None]
        after = [T for T in model.world_T_cams if T is not None]
        for name, call in (("write_colmap_text", lambda: write_colmap_text(model, Path(tmp) / "sparse")),
                           ("plot_camera_sets", lambda: plot_camera_sets(before, model.initial_points_world, after,
                                                                          model.landmarks.points_world,
                                                                          Path(tmp) / "cameras.png"))):
            seconds = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                call()
                seconds.append(time.perf_counter() - t0)
            print(f"{name}: median {statistics.median(seconds):.3f} s ({min(seconds):.3f}-{max(seconds):.3f}, "
                  f"{args.repeat} calls, load {_load():.2f}); {sum(len(f) for f in model.features_px)} keypoints, "
                  f"{model.landmarks.points_world.shape[0]} points", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stack", type=Path)
    ap.add_argument("--store", type=Path, required=True, help="an earlier run's output folder on STACK")
    ap.add_argument("--trees", default=".", help="comma-separated source trees, run in turns")
    ap.add_argument("--repeat", type=int, default=4)
    ap.add_argument("--exports", action="store_true", help="time the exporters in this process instead")
    args = ap.parse_args()
    (exports if args.exports else tails)(args)


if __name__ == "__main__":
    main()
