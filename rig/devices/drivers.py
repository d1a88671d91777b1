"""The rig's drivers built from their own rig-file sections: the cable robot on the grblHAL winch
controller (`cable`), the Dynamixel servo bus (`arm`) and the OpenCV camera (`camera`).

The real and the simulated rig run these same drivers; only the port differs (a serial device, or
the slave end of a simulator's pty), so each builder takes the port it is given. Nothing is opened
here: `rig.devices.hardware.opened` does that.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.devices.cable.grbl import GrblController
from rig.devices.cable.grbl_protocol import WinchSpec
from rig.devices.cable.kinematics import cable_lengths_m
from rig.devices.cable.robot import CableRobot
from rig.devices.camera import Camera
from rig.devices.camera.opencv_camera import OpenCVCamera
from rig.devices.config import ArmConfig, CableConfig, CameraConfig, ImuConfig
from rig.devices.dynamixel.driver import DynamixelBus
from rig.devices.config import cable_geometry
from rig.devices.imu.witmotion import WitMotionInclinometer
from rig.devices.transport import SerialTransport


@dataclass(frozen=True, slots=True)
class RigDevices:
    """The drivers of one rig, not yet opened. time_scale: simulated seconds per wall second (1 on
    hardware), so waits such as the settle time shrink with the simulated motion."""

    robot: CableRobot
    arm: DynamixelBus
    camera: Camera
    time_scale: float = 1.0
    imu: WitMotionInclinometer | None = None  # tilt sensor on the base, when fitted


def cable_robot(cable: CableConfig, port: str) -> CableRobot:
    """The cable robot of the `cable` section on the winch controller at `port`."""
    geometry = cable_geometry(cable)
    controller = GrblController(SerialTransport(port, cable.backend.baudrate), timeout_s=cable.backend.timeout_s)
    return CableRobot(
        geometry,
        controller,
        cable_lengths_m(geometry, cable.home_xyz_m),
        winches=[WinchSpec(cable.drum_radius_m, cable.counts_per_m)] * 4,
        segment_m=cable.segment_m,
        fk_residual_tol_m=cable.fk_residual_tol_m,
        force_set_origin=cable.firmware.force_set_origin,
        drum_scale=cable.drum_scale,
    )


def servo_bus(arm: ArmConfig, port: str) -> DynamixelBus:
    """The Dynamixel bus of the `arm` section's joints at `port`."""
    return DynamixelBus(port, arm.backend.baudrate, tuple(j.id for j in arm.joints), arm.backend.timeout_s)


def opencv_camera(camera: CameraConfig) -> OpenCVCamera:
    """The `camera` section's device (a V4L2 index such as "0", or a device or video path)."""
    port = camera.backend.port or "0"
    device: int | str = int(port) if port.isdigit() else port
    return OpenCVCamera(device, camera.width_px, camera.height_px, lock_exposure=camera.lock_exposure,
                        lock_focus=camera.lock_focus)


def inclinometer(imu: ImuConfig | None, port: str | None) -> WitMotionInclinometer | None:
    """The `imu` section's tilt sensor at `port` (None when no sensor is fitted)."""
    if imu is None:
        return None
    return WitMotionInclinometer(SerialTransport(port, imu.backend.baudrate), timeout_s=imu.backend.timeout_s)


def real_devices(cable: CableConfig, arm: ArmConfig, camera: CameraConfig, imu: ImuConfig | None = None) -> RigDevices:
    """The drivers of a rig whose backends are all `real`, on the ports their sections name."""
    return RigDevices(cable_robot(cable, cable.backend.port), servo_bus(arm, arm.backend.port), opencv_camera(camera),
                      imu=inclinometer(imu, imu.backend.port if imu else None))
