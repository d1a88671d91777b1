"""The rig's devices behind one facade the capture engine drives: the cable robot (grblHAL winch
controller), the Dynamixel arm and the camera.

`RigHardware` composes the drivers it is given (`drivers.RigDevices`) with the motion settings of
the `cable` and `arm` sections; whether they talk to hardware or to simulated devices on ptys is
decided where they are built (`backends`). `opened(hw)` opens every device and always closes them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Iterator

import numpy as np

from rig.core.errors import RigError
from rig.devices.config import ArmConfig, CableConfig
from rig.devices.drivers import RigDevices
from rig.devices.dynamixel.safety import check_hardware_errors, hold_positions
from rig.devices.model import MeasuredPose, RigModel, ShotSolution

logger = logging.getLogger(__name__)

SERVO_WATCH_S = 0.05  # servo health poll period during a base move (rig time)
SERVO_WATCH_MIN_WALL_S = 0.02  # ... but no faster than this in wall time (fast simulations)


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
        self.winches_unstopped: str | None = None  # why the last safe stop could not stop the winches

    # -- engine interface ----------------------------------------------------------------------
    def solve_shot(self, shot) -> ShotSolution:
        return self.model.solve_viewpoint(shot.camera_centre_m, shot.target_m)

    def home(self, assume_parked: bool = False, position_lost: str | None = None) -> None:
        """Configure the servos (position mode, profile, joint limits), torque on, arm to its rest
        pose; home the winches (the base in its parking fixture). Refused while a safe stop could
        not reach the winch controller, until the controller answers again, and before any motion
        when the controller lost its position away from the fixture (`PositionLost`) unless
        `assume_parked` (the operator has put the base back in its fixture); `position_lost` says
        why the last capture left the position lost (grblHAL reports only Alarm:11 after a reset)."""
        self._require_winches_back()
        self.robot.check_homing(assume_parked, position_lost)
        arm_cfg = self._arm_cfg
        models = self.arm.ping_all()
        logger.info("arm servos found: %s", models)
        rest = self._rest_rad()
        written = self.arm.configure(
            profile_velocity_rad_s=math.radians(arm_cfg.profile_velocity_deg_s),
            profile_acceleration_rad_s2=math.radians(arm_cfg.profile_acceleration_deg_s2),
            position_limits_rad={j.servo_id: j.limits_rad for j in self.model.arm.joints},
            safe_pose_rad=rest,
            move_timeout_s=arm_cfg.move_timeout_s,
        )
        if written:
            logger.info("arm EEPROM written: %s", written)
        self.arm.set_torque(True)
        self._arm_ready = True
        self._arm_to(rest)
        self._last_base_xyz_m = self.robot.home(park_speed_m_s=self._cable_cfg.max_speed_m_s,
                                                park_accel_m_s2=self._cable_cfg.max_accel_m_s2,
                                                assume_parked=assume_parked, position_lost=position_lost)
        logger.info("homed: base at %s m", np.round(self._last_base_xyz_m, 4).tolist())

    def move_to(self, solution: ShotSolution) -> None:
        """Arm goals, then the base move. The servos' Hardware Error Status is checked before the
        base moves and, by a watcher thread, every `SERVO_WATCH_S` during the move (any reply
        with the alert bit, a corrupt or missing reply, a lost port count too): the first fault
        ends the move at once and is raised with the winches still running, so the engine's
        safe stop halts them mid-move."""
        cable = self._cable_cfg
        check_hardware_errors(self.arm, "before the base move")
        self.arm.set_goal_positions_rad({i: float(q) for i, q in zip(self._ids, solution.joints_rad)})
        done, ended = threading.Event(), threading.Event()
        fault: list[RigError] = []

        def watch() -> None:
            try:
                while not done.wait(max(SERVO_WATCH_S / self.time_scale, SERVO_WATCH_MIN_WALL_S)):
                    try:
                        check_hardware_errors(self.arm, "during the base move")
                    except RigError as exc:
                        fault.append(exc)
                        self.robot.interrupt()
                        return
            finally:
                ended.set()

        watcher = threading.Thread(target=watch, name="servo-watch", daemon=True)
        try:
            watcher.start()  # inside: a signal's exception during start() still ends the watch
            self._last_base_xyz_m = self.robot.move_to(
                solution.base_xyz_m, cable.max_speed_m_s, cable.max_accel_m_s2, cable.move_timeout_s, solution.com_m)
        except RigError as exc:
            _end_watch(done, ended, watcher)
            if fault:
                raise fault[0] from exc
            raise
        finally:
            _end_watch(done, ended, watcher)
        if fault:
            raise fault[0]
        self.arm.wait_until_stopped(self._arm_cfg.move_timeout_s)

    def park(self) -> None:
        """After the last shot: the arm to its rest pose (hanging straight down, as for homing), then
        the base back into its parking fixture, so that a power cut before the next capture finds it
        where homing expects it."""
        self._require_winches_back()
        self._arm_to(self._rest_rad())
        self._last_base_xyz_m = self.robot.park(self._cable_cfg.max_speed_m_s, self._cable_cfg.max_accel_m_s2)
        logger.info("parked: base at %s m", np.round(self._last_base_xyz_m, 4).tolist())

    def _rest_rad(self) -> dict[int, float]:
        """The arm's rest pose, every joint at 0: it hangs straight down, so no joint falls without torque."""
        return {i: 0.0 for i in self._ids}

    def _arm_to(self, goals_rad: dict[int, float]) -> None:
        self.arm.set_goal_positions_rad(goals_rad)
        self.arm.wait_until_stopped(self._arm_cfg.move_timeout_s)

    def measure_pose(self) -> MeasuredPose:
        lengths = self.robot.cable_lengths_m()
        present = self.arm.read_present_positions_rad()
        joints = np.array([present[i] for i in self._ids])
        if self.imu is None:
            pose = self.model.pose_from_encoders(lengths, joints, self._last_base_xyz_m)
        else:
            pose = self.model.pose_from_encoders(lengths, joints, self._last_base_xyz_m, tilt_rad=self.imu.read_tilt_rad(),
                                                 tilt_source=f"imu:{self.imu.name}")
        return dataclasses.replace(pose, uncertainty=self.model.tag_uncertainty(pose))

    def settle(self, duration_s: float) -> None:
        """Wait `duration_s` (of the rig's time: simulated seconds on the simulator) for vibrations
        to die down after a move."""
        time.sleep(duration_s / self.time_scale)

    def capture(self) -> np.ndarray:
        return self.camera.capture()

    def _require_winches_back(self) -> None:
        """After a safe stop that could not reach the winch controller, the winches may have run
        on through grbl's planner buffer: reconnect and read the position, or refuse."""
        if self.winches_unstopped is None:
            return
        ctrl = self.robot.controller
        try:
            ctrl.close()
            ctrl.connect()
            status = ctrl.status()
        except RigError as exc:
            raise RigError(
                f"winch controller still unreachable after a stop that could not reach it "
                f"({self.winches_unstopped}): {exc}; the winches may have run on to the end of their "
                f"planner buffer: check the base, reconnect the controller, then resume"
            ) from exc
        logger.warning("winch controller back after %s: state %s, MPos %s mm", self.winches_unstopped,
                       status.state, np.round(status.mpos_mm, 3).tolist())
        self.winches_unstopped = None

    def safe_stop(self) -> None:
        """Stop the winches (feed hold, then reset) and hold the arm where it is. Each part is
        attempted even if the other fails; the first failure is re-raised. A winch controller
        that cannot be reached cannot be stopped by software (grbl runs its planner buffer out):
        that is recorded in `winches_unstopped` and `home()` refuses until it is back."""
        errors: list[Exception] = []
        try:
            self.robot.pause()  # the feed hold first: the winches brake while the arm is held
        except RigError as exc:
            logger.error("safe stop: winch feed hold: %s", exc)
        if self._arm_ready:
            try:
                hold_positions(self.arm)
            except RigError as exc:
                errors.append(exc)
                logger.error("safe stop: arm: %s", exc)
        try:
            self.robot.stop()
        except RigError as exc:
            errors.insert(0, exc)
            self.winches_unstopped = f"{type(exc).__name__}: {exc}"
            logger.error("safe stop: winches NOT stopped (they run on to the end of the planner buffer; "
                         "use the hardware e-stop): %s", exc)
        if errors:
            raise errors[0]


def _end_watch(done: threading.Event, ended: threading.Event, watcher: threading.Thread) -> None:
    """Stop the servo watch and wait until it has ended (`ended`, set by the watch as it returns).
    A signal's exception raised meanwhile (SIGTERM's CaptureStopped, Ctrl-C) does not cut the wait
    short, since the watch may be in the middle of a bus exchange and the safe stop that follows
    talks on the same bus; it is raised once the watch is over (within one exchange). The wait is
    on an Event, not `Thread.join`: Python 3.11's join, interrupted, marks a running thread as
    stopped. A watch that never started, or had not begun its loop, sees `done` and touches nothing."""
    done.set()
    if not watcher.is_alive():
        return
    interrupted: BaseException | None = None
    while not ended.is_set():
        try:
            ended.wait()
        except BaseException as exc:  # noqa: BLE001 - re-raised below, once the watch is over
            interrupted = interrupted or exc
    if interrupted is not None:
        raise interrupted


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
