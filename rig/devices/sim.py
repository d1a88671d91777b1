"""The simulated rig: the devices of the rig file's `cable`, `arm` and `camera` sections simulated
with the `sim` section's settings, each speaking its real protocol, plus the synthetic bed the
simulated camera renders.

- winches: `SimGrblController` (grblHAL protocol on a pty) driven by the real `GrblController`;
- arm: `SimDynamixelBus` (Protocol 2.0 on a pty) driven by the real `DynamixelBus` through the
  unmodified dynamixel-sdk;
- camera: `SimCamera` rendering the bed from the pose the simulated devices really reached: the
  base settled (rigid-body statics) under the cable the winches really paid out, with the
  simulator's own hidden anchors, centre of mass and drum scale (`true_rig_model`), the arm at
  its true servo positions, times the `sim` section's mount error.

Nothing is created at import time; `sim_devices(...)` builds, starts and always stops them.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rig.core.camera import Intrinsics
from rig.core.errors import ConfigError
from rig.core.geometry import make_transform, rot_rpy_deg
from rig.devices.cable.kinematics import base_pose_from_lengths
from rig.devices.cable.sim_grbl import SimGrblController
from rig.devices.camera.scene import Scene, make_lettuce_scene
from rig.devices.camera.sim_camera import SimCamera
from rig.devices.config import ArmConfig, CableConfig, ImuConfig, PlantConfig, SimConfig
from rig.devices.drivers import RigDevices, cable_robot, inclinometer, servo_bus
from rig.devices.dynamixel.sim_bus import SimDynamixelBus
from rig.devices.imu.sim_witmotion import SimWitMotion
from rig.devices.model import RigModel


@dataclass
class SimDevices:
    """Handles on the simulated devices (test hooks are their `sim_*` methods)."""

    grbl: SimGrblController
    bus: SimDynamixelBus
    camera: SimCamera
    scene: Scene
    imu: SimWitMotion | None = None


def merge_scenes(scenes: list[Scene]) -> Scene:
    """One scene holding every patch of `scenes` (texture ids re-indexed)."""
    patches, textures = [], []
    for scene in scenes:
        offset = len(textures)
        textures.extend(scene.textures)
        patches.extend(dataclasses.replace(p, texture_id=p.texture_id + offset) for p in scene.patches)
    return Scene(tuple(patches), tuple(textures))


def make_bed_scene(plants: Sequence[PlantConfig], rng: np.random.Generator,
                   growth_stages: Mapping[str, float] | None = None) -> Scene:
    """Every plant of the bed as a lettuce on its own tray. Trays are sized to the smallest plant
    spacing so neighbouring trays tile instead of overlapping. growth_stages: plant id -> the
    lettuce's growth stage (`make_lettuce_scene`; 1.0 for plants not listed)."""
    stages = dict(growth_stages or {})
    unknown = sorted(set(stages) - {p.id for p in plants})
    if unknown:
        raise ConfigError(f"growth stages for unknown plants {unknown} (plants: {', '.join(p.id for p in plants)})")
    xy = np.array([p.xyz_m[:2] for p in plants])
    tray = 0.6
    if len(xy) > 1:
        d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
        tray = min(tray, float(np.min(d[np.triu_indices(len(xy), 1)])))
    return merge_scenes([make_lettuce_scene(p.xyz_m, rng, tray_size_m=tray, growth_stage=stages.get(p.id, 1.0))
                         for p in plants])


def _child_rng(rng: np.random.Generator, needed: bool = True) -> np.random.Generator | None:
    return np.random.default_rng(rng.integers(2**32)) if needed else None


def true_cable_section(cable: CableConfig, sim: SimConfig) -> CableConfig:
    """The `cable` section as the simulated robot really is: anchors and centre of mass moved by
    the `sim` section's hidden offsets."""
    anchors = tuple(tuple(float(a + d) for a, d in zip(anchor, delta))
                    for anchor, delta in zip(cable.anchors_m, sim.true_anchor_offsets_m))
    com = tuple(float(c + d) for c, d in zip(cable.body.com_xyz_m, sim.true_com_offset_m))
    return dataclasses.replace(cable, anchors_m=anchors, body=dataclasses.replace(cable.body, com_xyz_m=com))


def true_rig_model(cable: CableConfig, arm: ArmConfig, sim: SimConfig) -> RigModel:
    """The simulator's physics: the rig's model built from `true_cable_section`."""
    return RigModel.from_sections(true_cable_section(cable, sim), arm)


@contextlib.contextmanager
def sim_devices(
    cable: CableConfig,
    arm: ArmConfig,
    intrinsics: Intrinsics,
    plants: Sequence[PlantConfig],
    sim: SimConfig,
    scene: Scene | None = None,
    imu: ImuConfig | None = None,
) -> Iterator[tuple[RigDevices, SimDevices]]:
    """Start the simulated winches, servos and camera of these sections, build the real drivers
    on their ptys, yield (drivers, simulated devices); the simulators stop on exit. `scene`
    replaces the bed of `plants` (seeded from `sim.seed`) when given; an `imu` section adds the
    simulated inclinometer, reading the base's true orientation."""
    rng = np.random.default_rng(sim.seed)
    fw = cable.firmware
    grbl = SimGrblController(
        (cable.counts_per_m / 1000.0,) * 4,
        max_rate_mm_min=(fw.max_rate_mm_min,) * 4,
        accel_mm_s2=(fw.accel_mm_s2,) * 4,
        max_travel_mm=(fw.max_travel_mm,) * 4,
        soft_limits=fw.soft_limits,
        homing_pulloff_mm=fw.homing_pulloff_mm,
        force_set_origin=fw.force_set_origin,
        time_scale=max(1.0, sim.time_scale),
        homing_time_s=2.0,
        encoder_noise_mm=sim.cable_encoder_noise_mm,
        rng=_child_rng(rng, sim.cable_encoder_noise_mm > 0),
    )
    ids = tuple(j.id for j in arm.joints)
    bus = SimDynamixelBus(
        ids,
        time_scale=sim.time_scale,
        present_position_noise_counts=sim.servo_encoder_noise_counts,
        rng=_child_rng(rng, sim.servo_encoder_noise_counts > 0),
    )
    scene = scene if scene is not None else make_bed_scene(plants, _child_rng(rng))
    mount = make_transform(rot_rpy_deg(*sim.camera_mount_rpy_deg), np.array(sim.camera_mount_xyz_m))
    truth = true_rig_model(cable, arm, sim)
    last_base = [np.array(cable.home_xyz_m, dtype=np.float64)]
    with contextlib.ExitStack() as stack:
        grbl.start()
        stack.callback(grbl.close)
        bus.start()
        stack.callback(bus.close)
        robot = cable_robot(cable, grbl.port_name)

        def true_base() -> tuple[np.ndarray, np.ndarray]:
            # the winches' physical state: the cable really paid out beyond the parking lengths
            # (the drums' true radius turns the emulator's motor mm into cable)
            lengths = robot.park_lengths_m + sim.true_drum_scale * grbl.sim_true_payout_mm() / 1000.0
            joints = np.array([bus.sim_true_position_rad(i) for i in ids])
            base, R = base_pose_from_lengths(truth.geometry_for(joints), lengths, last_base[0], residual_tol_m=1.0)
            last_base[0] = base
            return make_transform(R, base), joints

        def true_world_T_cam() -> np.ndarray:
            world_T_base, joints = true_base()
            return world_T_base @ truth.arm.base_T_cam(joints)

        sensor = None
        if imu is not None:
            sensor = SimWitMotion(lambda: true_base()[0][:3, :3], _child_rng(rng), sim.imu_noise_deg)
            sensor.start()
            stack.callback(sensor.close)

        camera = SimCamera(scene, intrinsics, true_world_T_cam, _child_rng(rng), noise_sigma=sim.image_noise_sigma,
                           sim_mount_offset=mount)
        devices = RigDevices(robot, servo_bus(arm, bus.port_name), camera, sim.time_scale,
                             inclinometer(imu, sensor.port_name) if sensor is not None else None)
        yield devices, SimDevices(grbl, bus, camera, scene, sensor)
