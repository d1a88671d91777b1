"""CPU time of the cable base's model on the built-in rig: the tilting base (rigid-body statics,
the rig file's case) beside the level base (com_m None, main's model before the statics), for
the calls a capture makes: inverse statics, forward kinematics, a move's path check and a
viewpoint solve.

    PYTHONPATH=. python bench/statics.py
"""

import dataclasses
import math
import time

import numpy as np

from rig.core.errors import LimitError
from rig.devices.cable.kinematics import base_pose_from_lengths, base_rotation, cable_lengths_m
from rig.devices.cable.trajectory import check_path, plan_line
from rig.devices.config import default_rig_config
from rig.devices.model import RigModel


def cpu_ms(fn, repeat: int) -> float:
    """Mean CPU time (ms) of `fn()` over `repeat` calls (process time: the machine is shared)."""
    t0 = time.process_time()
    for _ in range(repeat):
        fn()
    return (time.process_time() - t0) / repeat * 1000.0


def viewpoints(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """`n` seeded viewpoints over test_model's range (camera 0.15-0.45 m out, 0.05-0.35 m up)."""
    rng = np.random.default_rng(5)
    out = []
    for _ in range(n):
        target = np.array([rng.uniform(0.5, 1.9), rng.uniform(0.4, 1.0), 0.04])
        az, r, h = rng.uniform(-math.pi, math.pi), rng.uniform(0.15, 0.45), rng.uniform(0.05, 0.35)
        out.append((target + [r * math.cos(az), r * math.sin(az), h], target))
    return out


def main() -> None:
    cfg = default_rig_config()
    tilting = RigModel.from_sections(cfg.cable, cfg.arm)
    level = dataclasses.replace(tilting, cable=dataclasses.replace(tilting.cable, com_m=None))
    p = np.array([1.5, 0.8, 0.6])
    points = np.column_stack([np.linspace(0.6, 1.8, 200), np.full(200, 0.7), np.full(200, 0.6)])
    views = viewpoints(40)

    def solve_all(model: RigModel) -> None:
        for c, t in views:
            try:
                model.solve_viewpoint(c, t)
            except LimitError:
                pass

    print(f"{'call':44s} {'tilting':>10s} {'level':>10s}")
    for name, fn, repeat in (
        ("base_rotation, 1 position (ms)", lambda g: base_rotation(g, p), 50),
        ("base_rotation, 200 positions batched (ms)", lambda g: base_rotation(g, points), 5),
        ("forward kinematics, 1 length set (ms)",
         lambda g: base_pose_from_lengths(g, cable_lengths_m(g, p), p + 0.01), 20),
        ("plan_line + check_path, 0.5 m move (ms)",
         lambda g: check_path(g, plan_line(g, p, p - [0.4, 0.2, 0.0], 0.1, 0.2)), 5),
    ):
        row = [cpu_ms(lambda: fn(m.cable), repeat) for m in (tilting, level)]
        print(f"{name:44s} {row[0]:10.2f} {row[1]:10.2f}", flush=True)
    row = [cpu_ms(lambda: solve_all(m), 1) / len(views) for m in (tilting, level)]
    print(f"{'solve_viewpoint, per viewpoint (ms)':44s} {row[0]:10.2f} {row[1]:10.2f}")


if __name__ == "__main__":
    main()
