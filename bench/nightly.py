"""Benchmark: a night's queue drained by `rig worker`, the way the systemd units run it.

    python bench/nightly.py STACK [--copies 3] [--trees /work/wt/base,.] [--repeat 1] [--work DIR]

Makes `--copies` copies of a complete stack (hard links where the file system allows, so the
images are read from the same blocks), queues them with `rig queue add` in a fresh data
directory, and times `rig worker --drain --nice 0` (each job a `python -m rig.jobs.child`
process, as on the board). Trees take turns (A, B, A, B, ...) so the machine's load reaches them
alike; each tree's code is the one imported (PYTHONPATH, and the tree as the working directory).
Per run it prints the drain's wall time, the mean per job, the jobs done, the reconstruction's
workers and peak RSS from each report, and the 1-minute load before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _rig(tree: Path, data: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(tree), RIG_DATA_DIR=str(data))
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], env=env, cwd=tree, capture_output=True,
                          text=True, check=False)


def _copy_stack(stack: Path, dest: Path) -> None:
    try:
        shutil.copytree(stack, dest, copy_function=os.link, ignore=shutil.ignore_patterns("reconstruction"))
    except OSError:  # another file system: real copies
        shutil.rmtree(dest, ignore_errors=True)
        shutil.copytree(stack, dest, ignore=shutil.ignore_patterns("reconstruction"))


def run_once(tree: Path, stack: Path, work: Path, copies: int) -> dict:
    """One drain of `copies` queued copies of `stack` with `tree`'s code; its figures."""
    shutil.rmtree(work, ignore_errors=True)
    stacks = []
    for k in range(copies):
        dest = work / f"{stack.name}-{k}"
        _copy_stack(stack, dest)
        stacks.append(dest)
    data = work / "data"
    queued = _rig(tree, data, "queue", "add", *map(str, stacks))
    if queued.returncode != 0:
        sys.exit(f"rig queue add failed in {tree}:\n{queued.stderr}")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    drained = _rig(tree, data, "worker", "--drain", "--nice", "0", "--json")
    wall = time.perf_counter() - t0
    if drained.returncode != 0:
        sys.exit(f"rig worker --drain failed in {tree}:\n{drained.stderr[-4000:]}")
    reports = [json.loads((s / "reconstruction" / "report.json").read_text()) for s in stacks]
    return {"wall_s": wall, "done": json.loads(drained.stdout)["done"], "load": (load0, os.getloadavg()[0]),
            "workers": sorted({r["input"]["workers"] for r in reports}),
            "peak_rss_mb": max(r["peak_rss_mb"] for r in reports),
            "points": [r["landmarks"]["num_points"] for r in reports]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stack", type=Path)
    ap.add_argument("--copies", type=int, default=3)
    ap.add_argument("--trees", default=".", help="comma-separated source trees, run in turns")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--work", type=Path, default=Path("/tmp/rig-bench-nightly"))
    args = ap.parse_args()
    trees = [Path(t).resolve() for t in args.trees.split(",")]
    walls: dict[int, list[float]] = {k: [] for k in range(len(trees))}
    for rep in range(args.repeat):
        for k, tree in enumerate(trees):
            r = run_once(tree, args.stack.resolve(), args.work / f"tree{k}", args.copies)
            walls[k].append(r["wall_s"])
            print(f"tree {k} ({tree}) run {rep}: drain {r['wall_s']:.1f} s for {r['done']} jobs "
                  f"({r['wall_s'] / max(r['done'], 1):.1f} s per job), workers {r['workers']}, "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB, points {r['points']}, "
                  f"load {r['load'][0]:.2f} -> {r['load'][1]:.2f}", flush=True)
    for k, tree in enumerate(trees):
        print(f"tree {k} ({tree}): median drain {statistics.median(walls[k]):.1f} s "
              f"({min(walls[k]):.1f}-{max(walls[k]):.1f}) for {args.copies} stacks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
