"""Which implementation drives the rig: an explicit registry from the rig file's `backend.kind`
to a factory of the devices, and `open_rig`, which builds them and opens the facade over them.

`real`: the drivers on the ports the `cable`, `arm` and `camera` sections name. `sim`: the same
drivers on the simulators of those sections, with the `sim` section's settings (`rig.devices.sim`).
The simulated camera renders the pose of the simulated winches and arm, so the three devices
share one kind.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from typing import NamedTuple

from rig.core.errors import ConfigError
from rig.devices.camera.scene import Scene
from rig.devices.config import RigConfig
from rig.devices.drivers import RigDevices, real_devices
from rig.devices.hardware import RigHardware, opened
from rig.devices.sim import SimDevices, sim_devices

DeviceFactory = Callable[[RigConfig, "Scene | None"], AbstractContextManager[tuple[RigDevices, "SimDevices | None"]]]


@contextlib.contextmanager
def _real(rig: RigConfig, scene: Scene | None) -> Iterator[tuple[RigDevices, None]]:
    if scene is not None:
        raise ConfigError(f"{rig.source}: a scene can only be given to the simulated rig (backends are 'real')")
    yield real_devices(rig.cable, rig.arm, rig.camera, rig.imu), None


@contextlib.contextmanager
def _sim(rig: RigConfig, scene: Scene | None) -> Iterator[tuple[RigDevices, SimDevices]]:
    with sim_devices(rig.cable, rig.arm, rig.camera_intrinsics(), rig.plants, rig.sim, scene, rig.imu) as pair:
        yield pair


BACKENDS: dict[str, DeviceFactory] = {"real": _real, "sim": _sim}


class OpenRig(NamedTuple):
    """An opened rig: the facade the engine drives, and the simulated devices behind it (None on
    hardware; their `sim_*` methods are the test hooks)."""

    hardware: RigHardware
    sims: SimDevices | None


def backend_kind(rig: RigConfig) -> str:
    """The one backend kind of the rig's devices; ConfigError naming the file when they differ."""
    kinds = (rig.cable.backend.kind, rig.arm.backend.kind, rig.camera.backend.kind)
    if len(set(kinds)) != 1:
        raise ConfigError(
            f"{rig.source}: the simulated camera renders the pose of the simulated winches and arm, so "
            f"cable, arm and camera backends must all be 'sim' or all 'real' (got {', '.join(kinds)})"
        )
    if kinds[0] not in BACKENDS:
        raise ConfigError(f"{rig.source}: unknown backend kind {kinds[0]!r} (known: {', '.join(sorted(BACKENDS))})")
    return kinds[0]


@contextlib.contextmanager
def open_rig(rig: RigConfig, scene: Scene | None = None) -> Iterator[OpenRig]:
    """Build the devices the rig file's backends name, open them behind `RigHardware`, yield
    (hardware, sims) and always close and stop them. `scene` replaces the simulated bed."""
    with BACKENDS[backend_kind(rig)](rig, scene) as (devices, sims):
        with opened(RigHardware(devices, rig.cable, rig.arm)) as hardware:
            yield OpenRig(hardware, sims)
