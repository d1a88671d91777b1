"""The feature store's re-run and the front end's memory: `rig reconstruct` on each INPUT (a stack
or photo folder) twice into the same output folder, the second time with --force (reusing
features.db), each as a child process; prints per run the wall time, the peak RSS of the
largest process, the laps, the SIFT tasks' own time per worker and what came from the store.

    PYTHONPATH=$PWD python bench/feature_store.py STACK [STACK ...] [--workers 2] [--runs 2]
    PYTHONPATH=$PWD python bench/feature_store.py --sim-images 60,240   # simulated circle plans first

--sim-images N captures a circle plan of N/5 stacks of 5 shots at 640x480 on the simulated rig
(into --work) before the runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def sim_stack(n_images: int, work: Path) -> Path:
    """A simulated circle plan of `n_images` (stacks of 5 shots) at 640x480, captured once."""
    sys.path.insert(0, str(REPO / "tests" / "reconstruct"))
    from sim_stack_fixture import capture_sim_stack, sim_config

    dest = work / f"circle{n_images}"
    if not dest.exists():
        plan = work / f"circle{n_images}.yaml"
        shots = "".join(f"  - [{0.10 + 0.04 * k:.2f}, {0.06 - 0.01 * k:.2f}]\n" for k in range(5))
        plan.write_text(f"name: circle{n_images}\npattern: circle\nsector_deg: {360 / (n_images // 5)}\n"
                        f"radius_m: 0.30\nshots:\n{shots}")
        capture_sim_stack(sim_config(width_px=640), str(plan), dest)
    return dest


def run_once(stack: Path, out: Path, workers: int, extra: list[str]) -> dict:
    """One `rig reconstruct` child: wall s, peak RSS MB of its largest process, report figures."""
    cmd = [sys.executable, "-m", "rig.cli", "-q", "reconstruct", str(stack), "--out", str(out), "--force",
           "--workers", str(workers), *extra]
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "PYTHONPATH": str(REPO)})
        _, status, usage = os.wait4(proc.pid, 0)  # this child's tree: the largest process's peak
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode not in (0, 3):
            err.seek(0)
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{err.read()[-2000:].decode()}")
    rep = json.loads((out / "report.json").read_text())
    fe = rep.get("front_end", {})
    return {"wall_s": wall, "peak_rss_mb": usage.ru_maxrss / 1024.0,
            "laps": rep["laps_s"], "front_end": fe, "registered": rep["registration"]["num_registered"],
            "points": rep["landmarks"]["num_points"], "reproj_px": rep["landmarks"]["mean_reprojection_error_px"],
            "sift_per_worker_s": fe.get("extraction_task_s", 0.0) / workers}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("inputs", nargs="*", type=Path)
    ap.add_argument("--sim-images", default="", help="comma-separated image counts of simulated circle plans")
    ap.add_argument("--work", type=Path, default=Path("/tmp/rig-bench-store"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", type=int, default=2, help="runs per input into the same output folder")
    ap.add_argument("--fresh-first", action="store_true", help="start the first run with --fresh")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    inputs = [sim_stack(int(n), args.work) for n in args.sim_images.split(",") if n] + list(args.inputs)
    for stack in inputs:
        out = args.work / f"{stack.name}-out"
        for k in range(args.runs):
            r = run_once(stack, out, args.workers, ["--fresh"] if k == 0 else [])
            laps = " ".join(f"{name} {s:.1f}" for name, s in r["laps"].items())
            fe = r["front_end"]
            print(f"{stack.name:<14} run {k + 1}: wall {r['wall_s']:6.1f} s  peak {r['peak_rss_mb']:6.0f} MB  "
                  f"sift/worker {r['sift_per_worker_s']:5.1f} s  images from store {fe.get('images_from_store')}"
                  f"/{fe.get('images_from_store', 0) + fe.get('images_extracted', 0)}  pairs from store "
                  f"{fe.get('pairs_from_store')}  registered {r['registered']}  points {r['points']}  "
                  f"reproj {r['reproj_px']:.3f} px  laps: {laps}", flush=True)


if __name__ == "__main__":
    main()
