"""Cable-suspended robot base: kinematics and statics (`kinematics`), straight-line segment
planning (`trajectory`), the Grbl wire protocol (`grbl_protocol`) and the grblHAL winch-controller
driver (`grbl`), a simulated controller on a pty (`sim_grbl`, with its G-code parser
`sim_grbl_gcode` and axis motion `sim_grbl_motion`) and the robot that ties them together
(`robot`)."""

from rig.devices.cable.grbl import GrblController
from rig.devices.cable.grbl_protocol import GrblAlarm, GrblError, GrblStatus, WinchSpec
from rig.devices.cable.kinematics import (
    CableRobotGeometry,
    WorkspaceCheck,
    base_position_from_lengths,
    cable_lengths_m,
    check_workspace,
    check_workspace_points,
    require_reachable,
)
from rig.devices.cable.robot import CableRobot
from rig.devices.cable.sim_grbl import SimGrblController
from rig.devices.cable.trajectory import Segment, check_path, plan_line

__all__ = [
    "CableRobot",
    "CableRobotGeometry",
    "GrblAlarm",
    "GrblController",
    "GrblError",
    "GrblStatus",
    "Segment",
    "SimGrblController",
    "WinchSpec",
    "WorkspaceCheck",
    "base_position_from_lengths",
    "cable_lengths_m",
    "check_path",
    "check_workspace",
    "check_workspace_points",
    "plan_line",
    "require_reachable",
]
