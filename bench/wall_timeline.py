"""Benchmark: where the wall time of `rig reconstruct` goes, and how it compares with the SIFT stage.

    python bench/wall_timeline.py STACK [--trees /work/wt/integ,.] [--repeat 3] [--work DIR]

Runs the console script (`python -m rig.cli -v reconstruct STACK --out ... --fresh`) `--repeat`
times per source tree, the trees taking turns (A, B, A, B, ...) so that the machine's changing
load reaches both alike; each tree's code is the one imported (PYTHONPATH, and the tree as the
working directory, which `python -m` puts first on the path). Per run it prints
the wall time, the report's "features" lap (from the first extraction submitted until the last
one is in: the pair work that runs beside the extractions is inside it), the extraction tasks'
own seconds over the workers (the SIFT stage alone on the cores), both ratios, the time from
the process start to the first extraction, the time after the last extraction, and the 1-minute
load average before and after; then the stage timeline of each tree's first run, from the log's
timestamps and the laps.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

STAMP = re.compile(r"^\S+ (\d\d:\d\d:\d\d,\d{3}) INFO (\S+): (.*)$")


def _clock_s(text: str) -> float:
    """Seconds since midnight of a log timestamp HH:MM:SS,mmm (the log's local time)."""
    h, m, rest = text.split(":")
    return int(h) * 3600 + int(m) * 60 + float(rest.replace(",", "."))


def _now_clock_s() -> float:
    now = datetime.now()
    return now.hour * 3600 + now.minute * 60 + now.second + now.microsecond / 1e6


def _load() -> float:
    return os.getloadavg()[0]


def run_once(tree: Path, stack: Path, out: Path, workers: int) -> dict:
    """One console-script run from `tree`; its figures and log events (seconds after the start)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    log_path = out.with_suffix(".log")
    load0, start = _load(), _now_clock_s()
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        proc = subprocess.run([sys.executable, "-m", "rig.cli", "-v", "reconstruct", str(stack), "--out", str(out),
                               "--fresh", "--force", "--workers", str(workers)],
                              stdout=subprocess.DEVNULL, stderr=log, env=env, cwd=tree, check=False)
    wall = time.perf_counter() - t0
    load1 = _load()
    if proc.returncode not in (0, 3):
        raise SystemExit(f"{tree}: rig reconstruct exited with {proc.returncode} (log: {log_path})")
    report = json.loads((out / "report.json").read_text())
    laps = report["laps_s"]
    events = [(_clock_s(m.group(1)) - start, m.group(2), m.group(3)) for line in log_path.read_text().splitlines()
              if (m := STAMP.match(line))]
    last_extraction = next((t for t, who, msg in events if msg.startswith("features: the last of")), None)
    if last_extraction is None:  # a tree from before that log line: the late self-calibration follows it
        calib = next(t for t, who, _ in events if who == "reconstruct.focal")
        last_extraction = calib - laps.get("self_calibration", 0.0) - laps.get("matching", 0.0)
    sift_s = report["front_end"]["extraction_task_s"] / max(1, report["input"]["workers"])
    return {"wall": wall, "features": laps["features"], "sift": sift_s,
            "to_first": last_extraction - laps["features"], "after_last": wall - last_extraction,
            "load": (load0, load1), "laps": laps, "events": events + [(wall, "process", "end")],
            "result": (report["registration"]["num_registered"], report["landmarks"]["num_points"],
                       report["reconstruction"]["bundle_rounds"][-1]["rmse_after_all_px"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stack", type=Path)
    ap.add_argument("--trees", default=".", help="comma-separated source trees, run in turns")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("/tmp/rig-bench-timeline"))
    args = ap.parse_args()
    trees = [Path(t).resolve() for t in args.trees.split(",")]
    args.work.mkdir(parents=True, exist_ok=True)
    runs: dict[int, list[dict]] = {k: [] for k in range(len(trees))}
    for r in range(args.repeat):
        for k, tree in enumerate(trees):
            res = run_once(tree, args.stack.resolve(), args.work / f"tree{k}-run{r}", args.workers)
            runs[k].append(res)
            print(f"tree {k} ({tree}) run {r}: wall {res['wall']:.1f} s, features lap {res['features']:.1f} s "
                  f"(wall / lap {res['wall'] / res['features']:.2f}), SIFT tasks / workers {res['sift']:.1f} s "
                  f"(wall / that {res['wall'] / res['sift']:.2f}), start -> first extraction {res['to_first']:.2f} s, "
                  f"after the last extraction {res['after_last']:.1f} s, load {res['load'][0]:.2f} -> "
                  f"{res['load'][1]:.2f}; registered {res['result'][0]}, points {res['result'][1]}, "
                  f"rmse {res['result'][2]:.4f} px", flush=True)
    for k, tree in enumerate(trees):
        med = {key: statistics.median(x[key] for x in runs[k]) for key in ("wall", "features", "sift", "after_last")}
        ratios = [x["wall"] / x["features"] for x in runs[k]]
        print(f"tree {k} ({tree}): median wall {med['wall']:.1f} s, features lap {med['features']:.1f} s, "
              f"wall / lap median {statistics.median(ratios):.2f} ({min(ratios):.2f}-{max(ratios):.2f}), "
              f"SIFT tasks / workers {med['sift']:.1f} s, after the last extraction {med['after_last']:.1f} s")
    for k, tree in enumerate(trees):
        first = runs[k][0]
        print(f"\ntimeline of tree {k}'s first run (s after the process start; laps {json.dumps(first['laps'])}):")
        marks = [(first["to_first"], "pipeline", "first extraction submitted (imports, dataset, store before it)"),
                 (first["to_first"] + first["features"], "pipeline", "last extraction in (the features lap)")]
        for t, who, msg in sorted(first["events"] + marks, key=lambda e: e[0]):
            print(f"  {t:7.2f}  {who}: {msg[:100]}")


if __name__ == "__main__":
    main()
