"""Dry run of a plan without hardware: reachability of every shot, path length, duration
estimate, and a PNG of the viewpoints (`rig plan show`, `rig config check`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.plans import Plan, Shot, load_plan_params, make_plan
from rig.core.errors import LimitError
from rig.devices.config import RigConfig
from rig.devices.model import RigModel, ShotSolution


@dataclass(frozen=True, slots=True)
class ShotCheck:
    """One shot of a dry run: its solution, or why it is unreachable."""

    shot: Shot
    solution: ShotSolution | None
    reason: str | None  # None when reachable

    @property
    def reachable(self) -> bool:
        return self.reason is None


@dataclass(frozen=True, slots=True)
class PlanSummary:
    """A plan's dry run: every shot checked, path lengths (m) and the duration estimate (s)."""

    plan: Plan
    checks: tuple[ShotCheck, ...]
    base_path_m: float  # base travel from home through every reachable shot and back home
    camera_path_m: float
    largest_camera_step_m: float
    duration_s: float  # estimate: moves (trapezoidal profiles) + settle + capture

    @property
    def n_reachable(self) -> int:
        return sum(c.reachable for c in self.checks)


def move_time_s(distance: float, v_max: float, a_max: float) -> float:
    """Time of a rest-to-rest trapezoidal (or triangular) move."""
    if distance <= 0:
        return 0.0
    if distance >= v_max * v_max / a_max:
        return distance / v_max + v_max / a_max
    return 2.0 * math.sqrt(distance / a_max)


def dry_run(
    plan: Plan,
    model: RigModel,
    max_speed_m_s: float,
    max_accel_m_s2: float,
    joint_speed_rad_s: float,
    joint_accel_rad_s2: float,
    settle_s: float,
    capture_s: float = 0.1,
    progress: Callable[[int, int], None] | None = None,
) -> PlanSummary:
    """Check every shot of `plan` against `model` and estimate the run at these speeds (base m/s,
    m/s^2; joints rad/s, rad/s^2) with `settle_s` + `capture_s` per shot; `progress(done, total)`
    after each shot's solve (tens of milliseconds each: a plan of thousands of shots takes minutes)."""
    checks = []
    for k, shot in enumerate(plan.shots):
        try:
            checks.append(ShotCheck(shot, model.solve_viewpoint(shot.camera_centre_m, shot.target_m), None))
        except LimitError as exc:
            checks.append(ShotCheck(shot, None, str(exc)))
        if progress is not None:
            progress(k + 1, len(plan.shots))
    sols = [c.solution for c in checks if c.solution is not None]
    base_pts = [model.home_xyz_m] + [s.base_xyz_m for s in sols] + [model.home_xyz_m]
    base_steps = [float(np.linalg.norm(b - a)) for a, b in zip(base_pts, base_pts[1:])]
    cams = [s.world_T_cam[:3, 3] for s in sols]
    cam_steps = [float(np.linalg.norm(b - a)) for a, b in zip(cams, cams[1:])]
    duration = 0.0
    prev_q = np.zeros(len(model.arm.joints))
    for k, step in enumerate(base_steps):
        q = sols[k].joints_rad if k < len(sols) else np.zeros_like(prev_q)
        arm_t = move_time_s(float(np.max(np.abs(q - prev_q))) if q.size else 0.0, joint_speed_rad_s, joint_accel_rad_s2)
        duration += max(move_time_s(step, max_speed_m_s, max_accel_m_s2), arm_t)
        prev_q = q
    duration += len(sols) * (settle_s + capture_s)
    return PlanSummary(
        plan,
        tuple(checks),
        float(sum(base_steps)),
        float(sum(cam_steps)),
        max(cam_steps, default=0.0),
        duration,
    )


def plan_summaries(rig: RigConfig, plan_name: str, plants: str | None = None,
                   progress: Callable[[str, int, int], None] | None = None) -> list[PlanSummary]:
    """Dry runs of plan `plan_name` (preset or file) for the plants `plants` selects (see
    `RigConfig.select_plants`), with the kinematics and speeds of the rig's `cable` and `arm`
    sections and the `capture` section's settle time; `progress(stage, done, total)` per shot,
    the stage naming the plant."""
    params = load_plan_params(plan_name)
    model = RigModel.from_sections(rig.cable, rig.arm)
    return [
        dry_run(
            make_plan(params, p.id, p.xyz_m),
            model,
            rig.cable.max_speed_m_s,
            rig.cable.max_accel_m_s2,
            math.radians(rig.arm.profile_velocity_deg_s),
            math.radians(rig.arm.profile_acceleration_deg_s2),
            rig.capture.settle_s,
            progress=None if progress is None else lambda done, total, pid=p.id: progress(f"plant {pid}", done, total),
        )
        for p in rig.select_plants(plants)
    ]


def format_shots(summary: PlanSummary) -> str:
    """One line per shot: index, stack, sector, camera height, tilt and reachability."""
    lines = ["  shot stack sector_deg height_m  tilt_deg  pan_deg  reachable"]
    for c in summary.checks:
        s = c.shot
        if c.solution is not None:
            d = s.target_m - s.camera_centre_m
            tilt = math.degrees(math.atan2(-d[2], math.hypot(d[0], d[1])))
            pan = math.degrees(c.solution.joints_rad[0])
            lines.append(f"  {s.index:4d} {s.stack:5d} {s.sector_deg:10.1f} {s.camera_centre_m[2]:8.3f} {tilt:9.1f} {pan:8.1f}  yes")
        else:
            lines.append(f"  {s.index:4d} {s.stack:5d} {s.sector_deg:10.1f} {s.camera_centre_m[2]:8.3f} {'':>9} {'':>8}  NO: {c.reason}")
    return "\n".join(lines)


def format_summary(summary: PlanSummary) -> str:
    """A few lines: shots, reachability, path lengths, duration and every unreachable shot."""
    p = summary.plan
    lines = [
        f"plan {p.params.name} ({p.params.pattern}) for {p.plant_id}: {len(p.shots)} shots in "
        f"{len({s.stack for s in p.shots})} stacks every {p.params.sector_deg:g} deg, radius {p.params.radius_m:g} m",
        f"reachable: {summary.n_reachable}/{len(p.shots)}",
        f"base path: {summary.base_path_m:.2f} m (from home and back); camera path {summary.camera_path_m:.2f} m; "
        f"largest step between shots {summary.largest_camera_step_m * 100:.1f} cm",
        f"estimated duration: {summary.duration_s / 60:.1f} min ({summary.duration_s:.0f} s)",
    ]
    for c in summary.checks:
        if not c.reachable:
            lines.append(f"  UNREACHABLE shot {c.shot.index}: {c.reason}")
    return "\n".join(lines)


def write_viewpoints_png(summaries: list[PlanSummary], path: str | Path) -> Path:
    """The plan preview PNG: shot order as a gradient path, stacks numbered, unreachable shots
    marked (`capture.plan_plot`)."""
    from capture.plan_plot import write_plan_png

    return write_plan_png(summaries, path)
