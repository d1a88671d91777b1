"""Capture plans: data, executed by the engine.

A plan file (YAML) holds `PlanParams`; presets ship in capture/presets/NAME.yaml and are loaded by
name (`circle15deg`, `zigzag`). `make_plan(params, plant)` turns the parameters into the ordered
list of `Shot`s for one plant; `make_bed_plan` does it for every plant of the bed.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from capture.errors import PlanError
from capture.patterns import circle_stacks, order_stacks
from rig.core.configio import build, load_yaml, load_yaml_text
from rig.core.errors import ConfigError


MAX_SHOTS = 10_000  # shots a plan may have (circle15deg has 120; a stack of 1000 is a large one)
MAX_RADIUS_M = 100.0


@dataclass(frozen=True, slots=True)
class PlanParams:
    """Parameters of a stacked plan around a plant.

    shots: per shot in a stack, [camera height above the plant base, aim height above the plant
    base] in metres; different heights and aim points give different tilts (small baselines).
    """

    name: str
    pattern: Literal["circle", "zigzag"] = "circle"
    sector_deg: float = 15.0
    radius_m: float = 0.30
    start_deg: float = 0.0
    arc_deg: float = 360.0
    shots: tuple[tuple[float, float], ...] = ((0.10, 0.06), (0.14, 0.05), (0.18, 0.04), (0.22, 0.03), (0.26, 0.02))
    description: str = ""

    def __post_init__(self) -> None:
        if not 0 < self.sector_deg <= 180:
            raise ValueError(f"sector_deg must be in (0, 180], got {self.sector_deg}")
        if not 0 < self.arc_deg <= 360:
            raise ValueError(f"arc_deg must be in (0, 360], got {self.arc_deg}")
        if not 0 < self.radius_m <= MAX_RADIUS_M:
            raise ValueError(f"radius_m must be in (0, {MAX_RADIUS_M:g}] m, got {self.radius_m}")
        if not self.shots:
            raise ValueError("shots must list at least one [height_m, aim_height_m]")
        n = round(self.arc_deg / self.sector_deg) * len(self.shots)
        if n > MAX_SHOTS:  # a typo'd sector would plan (and check) millions of shots
            raise ValueError(f"sector_deg {self.sector_deg:g} over arc_deg {self.arc_deg:g} with {len(self.shots)} "
                             f"shots per stack makes about {n} shots, more than {MAX_SHOTS}")


@dataclass(frozen=True, slots=True)
class Shot:
    """One shot of a plan. index: position in execution order (0-based)."""

    index: int
    plant_id: str
    stack: int
    shot_in_stack: int
    sector_deg: float
    camera_centre_m: np.ndarray  # (3,) world
    target_m: np.ndarray  # (3,) world

    def to_json(self) -> dict:
        return {
            "index": self.index,
            "plant_id": self.plant_id,
            "stack": self.stack,
            "shot_in_stack": self.shot_in_stack,
            "sector_deg": self.sector_deg,
            "camera_centre_m": self.camera_centre_m.tolist(),
            "target_m": self.target_m.tolist(),
        }

    @classmethod
    def from_json(cls, d: dict) -> "Shot":
        return cls(
            int(d["index"]),
            str(d["plant_id"]),
            int(d["stack"]),
            int(d["shot_in_stack"]),
            float(d["sector_deg"]),
            np.array(d["camera_centre_m"], dtype=np.float64),
            np.array(d["target_m"], dtype=np.float64),
        )


@dataclass(frozen=True, slots=True)
class Plan:
    params: PlanParams
    plant_id: str
    shots: tuple[Shot, ...]


def preset_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("capture.presets").iterdir() if p.name.endswith(".yaml"))


def load_plan_params(name_or_path: str) -> PlanParams:
    """A preset by name (`circle15deg`) or a plan YAML file by path."""
    path = Path(name_or_path)
    try:
        if path.suffix in (".yaml", ".yml") or path.exists():
            data = load_yaml(path)
            source = str(path)
        else:
            res = resources.files("capture.presets").joinpath(f"{name_or_path}.yaml")
            if not res.is_file():
                raise PlanError(
                    f"unknown plan {name_or_path!r}: not a file, and not a preset (presets: {', '.join(preset_names())})"
                )
            source = f"<preset {name_or_path}>"
            data = load_yaml_text(res.read_text(encoding="utf-8"), source)
        return build(PlanParams, data, source)
    except ConfigError as exc:
        raise PlanError(str(exc)) from None


def make_plan(params: PlanParams, plant_id: str, plant_xyz_m) -> Plan:
    stacks = circle_stacks(
        np.asarray(plant_xyz_m, dtype=np.float64), params.radius_m, params.sector_deg, params.shots, params.start_deg, params.arc_deg
    )
    ordered = order_stacks(stacks, params.pattern)
    shots = tuple(
        Shot(i, plant_id, v.stack, v.shot_in_stack, v.sector_deg, v.camera_centre_m, v.target_m) for i, v in enumerate(ordered)
    )
    return Plan(params, plant_id, shots)


def make_bed_plan(params: PlanParams, plants) -> list[Plan]:
    """One plan per plant of the bed, in the bed's order."""
    return [make_plan(params, p.id, p.xyz_m) for p in plants]


def params_to_json(params: PlanParams) -> dict:
    from rig.core.configio import to_plain

    return to_plain(params)


def params_from_json(d: dict) -> PlanParams:
    return build(PlanParams, d, "<manifest plan>")


__all__ = [
    "Plan",
    "PlanParams",
    "Shot",
    "load_plan_params",
    "make_bed_plan",
    "make_plan",
    "params_from_json",
    "params_to_json",
    "preset_names",
]
