"""Simulated nights for the growth tests and the bench: a lettuce captured on the simulated rig
(real drivers on the pty emulators) once per night at a growing stage, each stack reconstructed
with its pose priors into STACK/reconstruction, with the renderer's truth recorded per night.

The simulated clock: every stack's manifest `created_utc` is set to 22:00 UTC of its night (the
capture itself runs in seconds), which is what the growth series orders scans by.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "reconstruct"))
from sim_stack_fixture import capture_sim_stack, sim_config  # noqa: E402

from reconstruct.inputs import load_dataset  # noqa: E402
from reconstruct.config import ImagesConfig  # noqa: E402
from reconstruct.pipeline import PipelineConfig, reconstruct  # noqa: E402
from reconstruct.two_view import TwoSetRansacConfig  # noqa: E402
from rig.core.atomic import atomic_write_text  # noqa: E402
from rig.devices.camera.plant_truth import PlantTruth, plant_truth  # noqa: E402

# 12 stacks of 5 shots (every 30 degrees), the paper's heights and aims: about 45 s a night.
SHORT_PLAN = ("name: short30x5\nsector_deg: 30\n"
              "shots: [[0.10, 0.06], [0.14, 0.05], [0.18, 0.04], [0.22, 0.03], [0.26, 0.02]]\n")
FIRST_NIGHT = dt.date(2026, 12, 1)


@dataclass(frozen=True, slots=True)
class Night:
    """One simulated night: the stack, its reconstruction and the plant's true size."""

    night: dt.date
    plant_id: str
    stage: float
    stack_dir: Path
    recon_dir: Path
    truth: PlantTruth
    reconstruction_s: float


def simulate_night(data_dir: Path, night: dt.date, plant_id: str, stage: float, seed: int,
                   plan_path: Path, width_px: int | None = None) -> Night:
    """Capture `plant_id` at growth `stage` on `night` into data_dir and reconstruct it."""
    import time

    cfg = sim_config(width_px)
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, seed=seed))  # other image noise per night
    name = f"{night:%Y%m%d}T220000Z-{plant_id}-short30x5"
    stack = capture_sim_stack(cfg, str(plan_path), data_dir / name, plant_id, growth_stages={plant_id: stage})
    manifest_path = stack.path / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["created_utc"] = f"{night:%Y-%m-%d}T22:00:00Z"
    atomic_write_text(manifest_path, json.dumps(manifest))
    config = PipelineConfig(workers=2, images=ImagesConfig(max_image_px=None), plot=False, ransac=TwoSetRansacConfig(max_iters=500))
    t0 = time.perf_counter()
    reconstruct(load_dataset(stack.path), config, stack.path / "reconstruction")
    seconds = time.perf_counter() - t0
    xyz = cfg.plant(plant_id).xyz_m
    return Night(night, plant_id, stage, stack.path, stack.path / "reconstruction", plant_truth(stack.scene, xyz), seconds)


def simulate_week(data_dir: Path, stages: dict[str, list[float | None]], plan_path: Path) -> list[Night]:
    """stages: plant id -> growth stage per night from FIRST_NIGHT (None: not scanned that night)."""
    out = []
    for plant_id, per_night in stages.items():
        for k, stage in enumerate(per_night):
            if stage is not None:
                out.append(simulate_night(data_dir, FIRST_NIGHT + dt.timedelta(days=k), plant_id, stage,
                                          100 + k, plan_path))
    return out


def truth_table(nights: list[Night]) -> list[dict]:
    return [{"night": n.night.isoformat(), "plant_id": n.plant_id, "stage": n.stage, "recon_dir": str(n.recon_dir),
             "height_m": n.truth.height_m, "hull_volume_m3": n.truth.hull_volume_m3,
             "reconstruction_s": n.reconstruction_s} for n in nights]


if __name__ == "__main__":  # build the week of the slow test once, e.g. for the report or the bench
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    plan = out / "short30x5.yaml"
    plan.write_text(SHORT_PLAN)
    week = simulate_week(out, {"plant1": [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
                               "plant2": [None, None, None, None, 0.7, 0.7, 0.7]}, plan)
    (out / "truth.json").write_text(json.dumps(truth_table(week), indent=1))
