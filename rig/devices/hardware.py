"""The rig's devices behind one facade the capture engine drives: the cable robot (grblHAL winch
controller), the Dynamixel arm and the camera.

`RigHardware` composes the drivers it is given (`drivers.RigDevices`) with the motion settings of
the `cable` and `arm` sections; whether they talk to hardware or to simulated devices on ptys is
decided where they are built (`backends`). `opened(hw)` opens every device and always closes them.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Iterator

import numpy as np

from rig.core.errors import RigError
from rig.devices.config import ArmConfig, CableConfig
from rig.devices.drivers import RigDevices
from rig.devices.model import MeasuredPose, RigModel, ShotSolution

logger = logging.getLogger(__name__)


class RigHardware:
    """Drives base, arm and camera for the capture engine (see capture.engine.Hardware)."""

    def __init__(self, devices: RigDevices, cable: CableConfig, arm: ArmConfig):
        self.model = RigModel.from_sections(cable, arm)
        self.robot = devices.robot
        self.arm = devices.arm
        self.camera = devices.camera
        self.imu = devices.imu
        self.time_scale = devices.time_scale  # simulated seconds per wall second (1 on real hardware)
        self._cable_cfg = cable
        self._arm_cfg = arm
        self._ids = [j.servo_id for j in self.model.arm.joints]
        self._last_base_xyz_m: np.ndarray | None = None
        self._arm_ready = False

    # -- engine interface ----------------------------------------------------------------------
    def solve_shot(self, shot) -> ShotSolution:
        return self.model.solve_viewpoint(shot.camera_centre_m, shot.target_m)

    def home(self) -> None:
        """Configure the servos (position mode, profile, joint limits), torque on, arm to its rest
        pose; home the winches."""
        arm_cfg = self._arm_cfg
        models = self.arm.ping_all()
        logger.info("arm servos found: %s", models)
        self.arm.configure(
            profile_velocity_rad_s=math.radians(arm_cfg.profile_velocity_deg_s),
            profile_acceleration_rad_s2=math.radians(arm_cfg.profile_acceleration_deg_s2),
            position_limits_rad={j.servo_id: j.limits_rad for j in self.model.arm.joints},
        )
        self.arm.set_torque(True)
        self._arm_ready = True
        self.arm.set_goal_positions_rad({i: 0.0 for i in self._ids})
        self.arm.wait_until_stopped(arm_cfg.move_timeout_s)
        self._last_base_xyz_m = self.robot.home()
        logger.info("homed: base at %s m", np.round(self._last_base_xyz_m, 4).tolist())

    def move_to(self, solution: ShotSolution) -> None:
        cable = self._cable_cfg
        self.arm.set_goal_positions_rad({i: float(q) for i, q in zip(self._ids, solution.joints_rad)})
        self._last_base_xyz_m = self.robot.move_to(
            solution.base_xyz_m, cable.max_speed_m_s, cable.max_accel_m_s2, cable.move_timeout_s, solution.com_m
        )
        self.arm.wait_until_stopped(self._arm_cfg.move_timeout_s)

    def measure_pose(self) -> MeasuredPose:
        lengths = self.robot.cable_lengths_m()
        present = self.arm.read_present_positions_rad()
        joints = np.array([present[i] for i in self._ids])
        if self.imu is None:
            return self.model.pose_from_encoders(lengths, joints, self._last_base_xyz_m)
        return self.model.pose_from_encoders(lengths, joints, self._last_base_xyz_m, tilt_rad=self.imu.read_tilt_rad(),
                                             tilt_source=f"imu:{self.imu.name}")

    def settle(self, duration_s: float) -> None:
        """Wait `duration_s` (of the rig's time: simulated seconds on the simulator) for vibrations
        to die down after a move."""
        time.sleep(duration_s / self.time_scale)

    def capture(self) -> np.ndarray:
        return self.camera.capture()

    def safe_stop(self) -> None:
        """Stop the winches (feed hold, then reset) and hold the arm where it is. Each part is
        attempted even if the other fails; the first failure is re-raised."""
        errors: list[Exception] = []
        try:
            self.robot.stop()
        except RigError as exc:
            errors.append(exc)
            logger.error("safe stop: winches: %s", exc)
        if self._arm_ready:
            try:
                present = self.arm.read_present_positions_rad()
                self.arm.set_goal_positions_rad(present)
            except RigError as exc:
                errors.append(exc)
                logger.error("safe stop: arm: %s", exc)
        if errors:
            raise errors[0]


@contextlib.contextmanager
def opened(hw: RigHardware) -> Iterator[RigHardware]:
    """Open the controller, the servo bus and the camera; close them all on exit."""
    with contextlib.ExitStack() as stack:
        hw.robot.controller.connect()
        stack.callback(hw.robot.controller.close)
        hw.arm.open()
        stack.callback(hw.arm.close)
        hw.camera.open()
        stack.callback(hw.camera.close)
        if hw.imu is not None:
            hw.imu.open()
            stack.callback(hw.imu.close)
        yield hw
