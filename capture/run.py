"""Capture jobs: a new stack of a plan around one plant, or resuming an incomplete stack.

These are the entry points that take the whole rig file (`RigConfig`): they hand each part its own
section (the plan its plant, the engine the `capture` section, the devices theirs through
`rig.devices.backends.open_rig`) and record the whole configuration, as plain data, in the stack.
Both always close the devices, and stop once on Ctrl-C or SIGTERM (`capture.signals`; SIGTERM,
what `systemctl stop` sends, is a fault): the engine stops the motion and leaves the stack
resumable instead of dying with winches running, whatever signals follow.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

from capture.engine import CaptureEngine, CaptureResult, mark_incomplete
from capture.plans import Plan, Shot, load_plan_params, make_plan, params_from_json, params_to_json
from capture.signals import stop_signals
from capture.stack import StackWriter, read_stack
from capture.stack_header import StackCamera, StackHeader
from rig.core.atomic import atomic_write_text
from rig.core.configio import to_plain
from rig.devices.backends import open_rig
from rig.devices.config import RigConfig, load_rig_config, rig_config_from_data

logger = logging.getLogger(__name__)

Progress = Callable[[int, int], None]


def stack_header(rig: RigConfig, plan: Plan, stack_id: str) -> StackHeader:
    """The manifest header of a capture of `plan` on `rig`: its plan, the camera's intrinsics,
    the pose-prior sigmas of the `capture` section and the rig configuration itself."""
    intr = rig.camera_intrinsics()
    source = f"calibration:{rig.camera.intrinsics_file}" if rig.camera.intrinsics_file else "config"
    return StackHeader(
        stack_id=stack_id,
        plant_id=plan.plant_id,
        plant_xyz_m=tuple(float(v) for v in rig.plant(plan.plant_id).xyz_m),
        plan={"name": plan.params.name, "params": params_to_json(plan.params), "shots": [s.to_json() for s in plan.shots]},
        rig=to_plain(rig),
        camera=StackCamera(intr.K, intr.dist, intr.width_px, intr.height_px, source),
        pose_prior_sigmas={"position_m": rig.capture.pose_prior_position_m, "rotation_deg": rig.capture.pose_prior_rotation_deg},
    )


POSITION_LOST_FILE = "winch-position-lost.txt"  # in the rig's data directory: why the last capture lost it


def _position_lost(rig: RigConfig) -> str | None:
    """Why the winches' position is lost, if the last capture on this rig left it so (the data
    directory's record; a stack's own `position_lost` is history once another capture homed)."""
    path = rig.data_root() / POSITION_LOST_FILE
    try:
        return path.read_text(encoding="utf-8").strip() or None
    except FileNotFoundError:
        return None
    except OSError as exc:  # unreadable: assume the worst, the operator says --parked
        return f"{path} cannot be read ({exc.strerror or exc})"


def _record_position(rig: RigConfig, writer: StackWriter, engine: CaptureEngine | None) -> None:
    """Keep the data directory's record of a lost winch position: written when this capture lost
    it (grblHAL's Alarm:11 after its reset cannot tell that from a power-up), removed once a
    capture has homed in the fixture."""
    path = rig.data_root() / POSITION_LOST_FILE
    try:
        if writer.manifest.get("position_lost"):
            atomic_write_text(path, f"{writer.path}: {writer.manifest.get('incomplete_reason')}\n")
        elif engine is not None and engine.homed:
            path.unlink(missing_ok=True)
    except OSError as exc:  # the fault itself still goes up
        logger.error("cannot keep the winch position record %s: %s", path, exc)


def _execute(rig: RigConfig, plan: Plan, writer: StackWriter, progress: Progress | None,
             assume_parked: bool = False) -> CaptureResult:
    """Open the devices and run the engine; a stack that ends before the engine marks it (an
    interrupt or a fault while the devices connect or the plan is checked) is marked here, so
    that it always says why it is incomplete."""
    engine = None
    lost = _position_lost(rig)
    with stop_signals():
        try:
            with open_rig(rig) as (hardware, _sims):
                engine = CaptureEngine(hardware, rig.capture, progress=progress, assume_parked=assume_parked,
                                       position_lost=lost)
                return engine.run(plan, writer)
        except BaseException as exc:
            if writer.manifest["status"] == "in_progress" and (engine is None or engine.ended_with is None):
                why = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else f"{type(exc).__name__}: {exc}"
                mark_incomplete(writer, f"{why} before the first move ({len(writer.done_indices)} of "
                                        f"{len(plan.shots)} shots present)", lost is not None)
            raise
        finally:
            _record_position(rig, writer, engine)


def run_capture(rig: RigConfig, plan_name: str, plant_id: str, out_dir: Path, progress: Progress | None = None,
                assume_parked: bool = False) -> CaptureResult:
    """Capture a new stack of `plan_name` (preset or plan file) around `plant_id` into `out_dir`
    (which must not exist or be empty; its name is the stack id). `assume_parked`: the operator
    says the base is in its parking fixture, so homing goes ahead after an alarm that lost the
    winches' position (`rig.devices.cable.robot.PositionLost`)."""
    plant = rig.plant(plant_id)
    plan = make_plan(load_plan_params(plan_name), plant.id, plant.xyz_m)
    settings = rig.capture
    writer = StackWriter.create(out_dir, stack_header(rig, plan, Path(out_dir).name), settings.image_format, settings.jpeg_quality)
    logger.info("capturing %s for %s: %d shots into %s", plan.params.name, plant.id, len(plan.shots), out_dir)
    return _execute(rig, plan, writer, progress, assume_parked)


def resume_capture(stack_dir: Path, config_file: str | None = None, progress: Progress | None = None,
                   assume_parked: bool = False) -> CaptureResult:
    """Continue an incomplete stack from its first missing shot, with the plan (and, unless a rig
    file is given, the rig configuration) recorded in its manifest; `assume_parked` as `run_capture`."""
    m = read_stack(stack_dir).manifest
    if config_file:
        rig = load_rig_config(config_file)
    else:
        data = dict(m["rig"])
        source = data.pop("source", "<manifest>")
        rig = rig_config_from_data(data, f"{stack_dir}/manifest.json: rig", source)
    params = params_from_json(m["plan"]["params"])
    plan = Plan(params, m["plant_id"], tuple(Shot.from_json(s) for s in m["plan"]["shots"]))
    writer = StackWriter.resume(stack_dir, rig.capture.image_format, rig.capture.jpeg_quality)
    logger.info("resuming %s: %d of %d shots present", stack_dir, len(writer.done_indices), len(plan.shots))
    return _execute(rig, plan, writer, progress, assume_parked)
