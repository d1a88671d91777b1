"""Benchmark: `rig reconstruct` on simulated circle stacks of growing size: time, memory and laps.

    python bench/scale.py [--sizes 60,120,240,480,1000,126@1600x1200] [--repeat N] [--cache DIR]
                          [--workers 2]

A size is a shot count, optionally with a camera (`N@WxH`, default the shipped sim rig's
640x480, K scaled with `Intrinsics.scaled`). The plan of N shots is the circle15deg preset with
N / s stacks of s shots (s = 5 when N allows, else the nearest count of 3-9 shots that divides
N), its stacks spread evenly over the circle and its shot heights and aims spread evenly over
the preset's range, written as a plan YAML and captured as `rig capture` does on the shipped
simulated rig (`capture.run`: real drivers against the emulators, device timeouts of 5 s,
resumed when an emulator starves on a loaded machine). A captured stack is cached under --cache
(default: the temp dir's rig-bench-scale) and reused by a rerun. Each reconstruction is
`python -m rig.cli reconstruct STACK` in a child process: its wall time, its peak RSS (os.wait4:
the largest process of the child's tree) and the peak of the tree's summed RSS (sampled with
psutil every 0.2 s). Per size the script prints those, every lap of report.json, every bundle
round (landmarks, observations, iterations, seconds per iteration, landmarks refined with the
cameras fixed), the landmarks and the median camera-centre error against the stack's tags (the
sim rig's encoder noise is off, so they are the true rendering poses to a micrometre); at the end
the least-squares exponent b of value = a * N^b for the wall time, the peak RSS and each lap
over the 640x480 sizes. With --repeat each size runs that many times; the median wall time is
printed with the range, the other figures are the first run's.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import psutil
import yaml

REPO = Path(__file__).resolve().parents[1]
# bench/reconstruct.py is named like the package: keep bench/ off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from capture.plans import PlanParams, load_plan_params, params_to_json  # noqa: E402
from rig.core.atomic import atomic_write_text  # noqa: E402

DEFAULT_SIZES = "60,120,240,480,1000,126@1600x1200"
BASE_PLAN = "circle15deg"
CAPTURE_ATTEMPTS = 20
DEVICE_TIMEOUT_S = 5.0


def parse_size(text: str) -> tuple[int, tuple[int, int] | None]:
    """'480' -> (480, None); '126@1600x1200' -> (126, (1600, 1200))."""
    count, _, camera = text.partition("@")
    if not camera:
        return int(count), None
    w, _, h = camera.partition("x")
    return int(count), (int(w), int(h))


def circle_plan(num_images: int) -> PlanParams:
    """The base preset's circle with `num_images` shots (module docstring)."""
    base = load_plan_params(BASE_PLAN)
    per_stack = next((s for s in (5, 6, 4, 7, 3, 8, 9) if num_images % s == 0), None)
    if per_stack is None:
        raise SystemExit(f"{num_images} shots: no stack of 3-9 shots divides it")
    lo, hi = np.array(base.shots[0]), np.array(base.shots[-1])
    shots = tuple(tuple(float(round(v, 6)) for v in lo + (hi - lo) * k / (per_stack - 1)) for k in range(per_stack))
    return replace(base, name=f"circle{num_images}", sector_deg=360.0 / (num_images // per_stack), shots=shots,
                   description=f"{BASE_PLAN} with {num_images // per_stack} stacks of {per_stack} shots")


def sim_rig(camera: tuple[int, int] | None):
    """The shipped simulated rig, simulated time at 400x, device timeouts of 5 s, the camera resized to
    `camera`."""
    from rig.core.camera import Intrinsics
    from rig.devices.config import default_rig_config

    cfg = default_rig_config()
    slow = {"timeout_s": DEVICE_TIMEOUT_S}  # the emulators share a loaded machine with the renderer
    cfg = replace(cfg, sim=replace(cfg.sim, time_scale=400.0),
                  arm=replace(cfg.arm, backend=replace(cfg.arm.backend, **slow)),
                  cable=replace(cfg.cable, backend=replace(cfg.cable.backend, **slow)))
    if camera is not None:
        cam = cfg.camera
        intr = Intrinsics(np.array(cam.K, dtype=np.float64), np.array(cam.dist, dtype=np.float64), cam.width_px,
                          cam.height_px).scaled(camera[0] / cam.width_px)
        if (intr.width_px, intr.height_px) != camera:
            raise SystemExit(f"camera {camera} does not keep the sim camera's {cam.width_px}x{cam.height_px} aspect")
        cfg = replace(cfg, camera=replace(cam, width_px=intr.width_px, height_px=intr.height_px,
                                          K=tuple(tuple(float(v) for v in row) for row in intr.K)))
    return cfg


def cached_stack(cache: Path, num_images: int, camera: tuple[int, int] | None) -> Path:
    """The stack of `num_images` shots for `camera`, captured into the cache unless it is there:
    `rig capture` on the simulated rig (`capture.run`), resumed from its first missing shot when
    an emulator starved past a driver timeout on the loaded machine."""
    from capture.engine import CaptureFault
    from capture.run import resume_capture, run_capture
    from capture.stack import read_stack

    cfg = sim_rig(camera)
    name = f"circle{num_images}-{cfg.camera.width_px}x{cfg.camera.height_px}"
    done = cache / name
    if done.is_dir():
        return done
    partial = cache / f"{name}.partial"
    plan_file = cache / f"{name}.plan.yaml"
    atomic_write_text(plan_file, yaml.safe_dump(params_to_json(circle_plan(num_images)), sort_keys=False))
    t0 = time.perf_counter()
    for attempt in range(CAPTURE_ATTEMPTS):
        try:
            if attempt == 0 and partial.exists():
                shutil.rmtree(partial)
            if attempt == 0:
                run_capture(cfg, str(plan_file), cfg.plants[0].id, partial)
            else:
                resume_capture(partial)
            break
        except CaptureFault as exc:
            sys.stdout.write(f"capture of {name} stopped (attempt {attempt + 1}), resuming: {exc}\n")
    if not read_stack(partial).complete:
        raise SystemExit(f"{partial}: still incomplete after {CAPTURE_ATTEMPTS} attempts")
    os.rename(partial, done)
    sys.stdout.write(f"captured {name}: {num_images} shots in {time.perf_counter() - t0:.0f} s\n")
    sys.stdout.flush()
    return done


def run_child(stack: Path, out: Path, workers: int) -> dict:
    """`rig reconstruct` on `stack` in a child process: wall, peak RSS, summed tree RSS, report."""
    cmd = [sys.executable, "-m", "rig.cli", "reconstruct", str(stack), "--out", str(out), "--workers", str(workers),
           "--force"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, cwd=REPO, env=env)
        tree_peak = 0
        root = psutil.Process(proc.pid)
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            try:
                procs = [root] + root.children(recursive=True)
                tree_peak = max(tree_peak, sum(p.memory_info().rss for p in procs if p.is_running()))
            except psutil.Error:
                pass
            time.sleep(0.2)
        wall = time.perf_counter() - t0
        fe.seek(0)
        err = fe.read()
    code = os.waitstatus_to_exitcode(status)
    if code not in (0, 3):
        tail = err.strip().splitlines()
        return {"error": tail[-1] if tail else f"exit {code}", "wall_s": wall}
    report = json.loads((out / "report.json").read_text())
    cameras = json.loads((out / "cameras.json").read_text())["cameras"]
    return {"wall_s": wall, "peak_rss_mb": usage.ru_maxrss / 1024.0, "tree_rss_mb": tree_peak / 2**20,
            "report": report, "cameras": cameras}


def centre_error_mm(cameras: list[dict], stack: Path) -> float:
    """Median distance of the registered camera centres from the stack's tags (no alignment: the
    priors fix the frame). The shipped sim rig has no encoder noise, so its tags are the true
    rendering poses to a micrometre."""
    from capture.stack import read_stack

    tags = {Path(im.file).name: im.world_T_cam for im in read_stack(stack).images}
    d = [np.linalg.norm(np.array(c["world_T_cam"])[:3, 3] - tags[c["name"]][:3, 3])
         for c in cameras if c["registered"] and c["name"] in tags]
    return 1000.0 * float(np.median(d)) if d else float("nan")


def describe(label: str, runs: list[dict], stack: Path) -> str:
    """The lines printed for one size."""
    res = runs[0]
    if "error" in res:
        return f"{label}: ERROR {res['error']}"
    walls = sorted(r["wall_s"] for r in runs)
    spread = f" ({len(runs)} runs {walls[0]:.1f}-{walls[-1]:.1f})" if len(runs) > 1 else ""
    rep = res["report"]
    laps = "  ".join(f"{k} {v:.1f}" for k, v in rep["laps_s"].items())
    lines = [f"{label}: wall {walls[len(walls) // 2]:.1f} s{spread}  peak RSS {res['peak_rss_mb']:.0f} MB  "
             f"tree RSS {res['tree_rss_mb']:.0f} MB  registered {rep['registration']['num_registered']}/"
             f"{rep['input']['num_views']}  points {rep['landmarks']['num_points']}  centre err "
             f"{centre_error_mm(res['cameras'], stack):.3f} mm  reproj "
             f"{rep['landmarks']['mean_reprojection_error_px']:.3f} px",
             f"    laps (s): {laps}"]
    for r in rep["reconstruction"].get("bundle_rounds", []):
        per_it = r.get("seconds_per_iteration")
        fixed = r.get("points_refined_fixed_cameras") or 0
        lines.append(f"    bundle {r.get('round', '?'):7s} {r['points']:6d} points {r['observations']:7d} obs  "
                     f"{r['iterations']:3d} iterations  " + (f"{r['optimize_s']:.2f} s, {per_it:.3f} s/iteration"
                                                            if per_it is not None else "(no per-iteration time)")
                     + (f"  + {fixed} points refined with fixed cameras" if fixed else ""))
    return "\n".join(lines)


def exponent(sizes: list[int], values: list[float]) -> float | None:
    """b of the least-squares fit log(value) = log(a) + b log(size)."""
    if len(sizes) < 2:
        return None
    return float(np.polyfit(np.log(sizes), np.log(values), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=DEFAULT_SIZES, help="shot counts, N or N@WxH, comma separated")
    ap.add_argument("--repeat", type=int, default=1, help="runs per size: the median wall time is printed")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "rig-bench-scale"),
                    help="where captured stacks are kept between runs")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    fit: list[tuple[int, float, float, float, dict]] = []
    for text in [s for s in args.sizes.split(",") if s]:
        num, camera = parse_size(text)
        stack = cached_stack(cache, num, camera)
        with tempfile.TemporaryDirectory(prefix="rig-scale-") as tmp:
            runs = [run_child(stack, Path(tmp) / f"run{k}", args.workers) for k in range(max(1, args.repeat))]
        label = f"{num:5d} images {stack.name.split('-')[-1]}"
        sys.stdout.write(describe(label, runs, stack) + "\n")
        sys.stdout.flush()
        if camera is None and "error" not in runs[0]:
            walls = sorted(r["wall_s"] for r in runs)
            fit.append((num, walls[len(walls) // 2], runs[0]["peak_rss_mb"], runs[0]["tree_rss_mb"],
                        runs[0]["report"]["laps_s"]))
    if len(fit) >= 2:
        n = [f[0] for f in fit]
        laps = [k for k in fit[0][4] if all(f[4].get(k, 0) > 0 for f in fit)]
        sys.stdout.write(f"exponents over {n}: wall {exponent(n, [f[1] for f in fit]):.2f}  peak RSS "
                         f"{exponent(n, [f[2] for f in fit]):.2f}  tree RSS {exponent(n, [f[3] for f in fit]):.2f}  "
                         + "  ".join(f"{k} {exponent(n, [f[4][k] for f in fit]):.2f}" for k in laps) + "\n")


if __name__ == "__main__":
    main()
