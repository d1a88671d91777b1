"""The simulated vehicle's parameters over the real link: ArduPilot's parameter protocol for the
fence's FENCE_* parameters, MAV_CMD_DO_FENCE_ENABLE, and the fence reports that follow."""

from __future__ import annotations

import pytest
from mission_testkit import FAST, fence_items

from missions.link import MavLink, mavlink
from missions.session import put_fence
from missions.sim_autopilot import SimVehicleParams
from missions.sim_params import SimParams
from missions.transfer import TransferConfig

PARAMS = SimVehicleParams()


def wait_for(link: MavLink, kind: str, match=lambda m: True, timeout_s: float = 3.0):
    deadline = link.clock() + timeout_s
    while link.clock() < deadline:
        msg = link.recv(0.2)
        if msg is not None and msg.get_type() == kind and match(msg):
            return msg
    raise AssertionError(f"no {kind} within {timeout_s} s")


def test_param_set_and_read_back(start_sim):
    sim = start_sim()
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        sysid, compid = link.target
        link.send(mavlink.MAVLink_param_request_read_message(sysid, compid, b"FENCE_ACTION", -1))
        value = wait_for(link, "PARAM_VALUE", lambda m: m.param_id == "FENCE_ACTION")
        assert value.param_value == 1.0 and value.param_type == mavlink.MAV_PARAM_TYPE_INT8
        link.send(mavlink.MAVLink_param_set_message(sysid, compid, b"FENCE_ENABLE", 1.0, mavlink.MAV_PARAM_TYPE_INT8))
        value = wait_for(link, "PARAM_VALUE", lambda m: m.param_id == "FENCE_ENABLE")
        assert value.param_value == 1.0 and sim.fence.enabled
        wait_for(link, "FENCE_STATUS", lambda m: m.breach_status == 0 and m.breach_count == 0)
        link.send(mavlink.MAVLink_param_request_list_message(sysid, compid))
        names = {wait_for(link, "PARAM_VALUE").param_id for _ in range(6)}
        assert names == {"FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_ALT_MAX", "FENCE_RADIUS", "FENCE_MARGIN"}


def test_do_fence_enable_and_the_geofence_bit_of_sys_status(start_sim):
    sim = start_sim()
    bit = mavlink.MAV_SYS_STATUS_GEOFENCE
    with MavLink(f"udpout:127.0.0.1:{sim.port}") as link:
        put_fence(link, fence_items(PARAMS, [(-3.0, -3.0), (15.0, -3.0), (15.0, 5.0), (-3.0, 5.0)]),
                  TransferConfig(**FAST))
        status = wait_for(link, "SYS_STATUS")
        assert status.onboard_control_sensors_present & bit and not status.onboard_control_sensors_enabled & bit
        sysid, compid = link.target
        link.send(mavlink.MAVLink_command_long_message(sysid, compid, mavlink.MAV_CMD_DO_FENCE_ENABLE, 0,
                                                       1, 0, 0, 0, 0, 0, 0))
        ack = wait_for(link, "COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_FENCE_ENABLE)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        status = wait_for(link, "SYS_STATUS", lambda m: m.onboard_control_sensors_enabled & bit)
        assert status.onboard_control_sensors_health & bit  # at home, inside the polygon
    assert sim.fence.enabled and sim.parameters.values["FENCE_ENABLE"] == 0.0  # as on ArduPilot: not persisted


def test_starting_values_and_unknown_names():
    assert SimParams().values["FENCE_ACTION"] == 1.0 and SimParams().values["FENCE_ENABLE"] == 0.0
    assert SimParams({"FENCE_ACTION": 2.4}).values["FENCE_ACTION"] == 2.0  # an INT8 parameter
    with pytest.raises(ValueError, match="'FENCE_NOPE' is not one it has"):
        SimParams({"FENCE_NOPE": 1})
