"""Benchmark: a night's queue drained by `rig worker`, the way the systemd units run it.

    python bench/nightly.py STACK [--copies 3] [--trees /work/wt/base,.,.:--no-overlap] [--repeat 1] [--work DIR]

Makes `--copies` copies of a complete stack (hard links where the file system allows, so the
images are read from the same blocks), queues them with `rig queue add` in a fresh data
directory, and times `rig worker --drain --nice 0` (each job a `python -m rig.jobs.child`
process, as on the board). Trees take turns (A, B, A, B, ...) so the machine's load reaches them
alike; each tree's code is the one imported (PYTHONPATH, and the tree as the working directory).
A tree may carry worker options (TREE:--no-overlap). Per run it prints the drain's wall time, the
mean per job, the jobs done, the reconstruction's workers and the largest job process's peak RSS
from the reports, the peak memory of all the worker's processes together (the sum of their
proportional set sizes, sampled every 0.1 s), the most jobs seen running at once, and the
1-minute load before and after.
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

from rig.core.procfs import proc_field_bytes


def _rig_command(tree: Path, data: Path, *args: str) -> tuple[list[str], dict[str, str]]:
    """`rig ARGS` run with `tree`'s code on the data directory `data`: the command and its environment."""
    return [sys.executable, "-m", "rig.cli", *args], dict(os.environ, PYTHONPATH=str(tree), RIG_DATA_DIR=str(data))


def _rig(tree: Path, data: Path, *args: str) -> subprocess.CompletedProcess:
    command, env = _rig_command(tree, data, *args)
    return subprocess.run(command, env=env, cwd=tree, capture_output=True, text=True, check=False)


def _copy_stack(stack: Path, dest: Path) -> None:
    try:
        shutil.copytree(stack, dest, copy_function=os.link, ignore=shutil.ignore_patterns("reconstruction"))
    except OSError:  # another file system: real copies
        shutil.rmtree(dest, ignore_errors=True)
        shutil.copytree(stack, dest, ignore=shutil.ignore_patterns("reconstruction"))


def _pss_bytes(pid: int) -> int:
    """Process `pid`'s proportional set size (its private pages and its share of shared ones), bytes."""
    return proc_field_bytes(pid, "smaps_rollup", "Pss") or 0


def _sample_tree_memory(proc: subprocess.Popen, every_s: float = 0.1) -> tuple[float, int]:
    """The largest memory of `proc` and all its descendants together (the worker, its job
    processes and their reconstruction workers), as the sum of their proportional set sizes (a
    page shared by forked workers counted once), MB, sampled every `every_s` until it ends; and the
    most job processes seen at once."""
    import psutil

    root, peak, most_jobs = psutil.Process(proc.pid), 0.0, 0
    while proc.poll() is None:
        try:
            members = root.children(recursive=True)
            jobs = sum(1 for p in root.children() if "rig.jobs.child" in " ".join(p.cmdline()))
        except psutil.Error:
            break
        total = _pss_bytes(root.pid) + sum(_pss_bytes(p.pid) for p in members)
        peak, most_jobs = max(peak, total / 2**20), max(most_jobs, jobs)
        time.sleep(every_s)
    return peak, most_jobs


def run_once(tree: Path, stack: Path, work: Path, copies: int, worker_args: list[str]) -> dict:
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
    command, env = _rig_command(tree, data, "worker", "--drain", "--nice", "0", "--json", *worker_args)
    with subprocess.Popen(command, env=env, cwd=tree, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:
        peak_tree_mb, most_jobs = _sample_tree_memory(proc)
        out, err = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"rig worker --drain failed in {tree}:\n{err[-4000:]}")
    reports = [json.loads((s / "reconstruction" / "report.json").read_text()) for s in stacks]
    return {"wall_s": wall, "done": json.loads(out)["done"], "load": (load0, os.getloadavg()[0]),
            "peak_tree_mb": peak_tree_mb, "most_jobs": most_jobs,
            "workers": sorted({r["input"]["workers"] for r in reports}),
            "peak_rss_mb": max(r["peak_rss_mb"] for r in reports),
            "points": [r["landmarks"]["num_points"] for r in reports]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stack", type=Path)
    ap.add_argument("--copies", type=int, default=3)
    ap.add_argument("--trees", default=".", help="comma-separated source trees, run in turns; TREE:ARGS adds "
                                                 "worker options, e.g. .:--no-overlap")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--work", type=Path, default=Path("/tmp/rig-bench-nightly"))
    args = ap.parse_args()
    variants = []
    for spec in args.trees.split(","):
        path, _, extra = spec.partition(":")
        variants.append((Path(path).resolve(), extra.split()))
    walls: dict[int, list[float]] = {k: [] for k in range(len(variants))}
    for rep in range(args.repeat):
        for k, (tree, worker_args) in enumerate(variants):
            r = run_once(tree, args.stack.resolve(), args.work / f"tree{k}", args.copies, worker_args)
            walls[k].append(r["wall_s"])
            print(f"tree {k} ({tree} {' '.join(worker_args)}) run {rep}: drain {r['wall_s']:.1f} s for {r['done']} "
                  f"jobs ({r['wall_s'] / max(r['done'], 1):.1f} s per job), workers {r['workers']}, "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB per job process, {r['peak_tree_mb']:.0f} MB all processes (PSS), "
                  f"{r['most_jobs']} job(s) at once, "
                  f"points {r['points']}, load {r['load'][0]:.2f} -> {r['load'][1]:.2f}", flush=True)
    for k, (tree, worker_args) in enumerate(variants):
        print(f"tree {k} ({tree} {' '.join(worker_args)}): median drain {statistics.median(walls[k]):.1f} s "
              f"({min(walls[k]):.1f}-{max(walls[k]):.1f}) for {args.copies} stacks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
