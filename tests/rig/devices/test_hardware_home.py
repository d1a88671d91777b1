"""`RigHardware.home` on the simulated rig: a controller that does not report its alarm code
($10 bit 10 off) is homed where the base is, as after a power-up, with one warning naming the
setting, although the homing refusal is checked twice (before the arm moves and at `$H`)."""

import dataclasses
import logging

import numpy as np

from rig.devices.backends import open_rig
from rig.devices.config import default_rig_config


def test_a_controller_without_the_alarm_substate_is_homed_with_one_warning(caplog):
    cfg = default_rig_config()
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, time_scale=400.0))
    with open_rig(cfg) as (hw, sims):
        assert hw.robot._ctrl.send("$10=1") == ()  # machine position only, no Alarm:N substate
        with caplog.at_level(logging.WARNING, logger="rig.devices.cable.robot"):
            hw.home()
        assert hw.robot.homed  # the base sits in its fixture, the pull-off ($27) below the switch points
        assert np.linalg.norm(hw.robot.position_m() - hw.robot.home_xyz_m) < 5e-3
    warnings = [r.getMessage() for r in caplog.records if "does not report its alarm code" in r.getMessage()]
    assert len(warnings) == 1 and "$10 bit 10" in warnings[0]
