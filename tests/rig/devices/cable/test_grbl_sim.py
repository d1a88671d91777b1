"""The real grbl driver against the simulated controller on a pty. After `$H` stock grbl sets
the machine position to minus the pull-off ($27 = 1 mm here) and soft limits allow [-$130, 0], so
moves are in negative machine space, as on a real controller."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from cable_testing import running_sim, wait_for_state

from rig.devices.cable.grbl_protocol import GrblAlarm, GrblError
from rig.devices.cable.sim_grbl import SimGrblController
from rig.core.errors import DeviceTimeout, EStop, PortLost


def test_powers_up_in_alarm_and_refuses_gcode_until_unlocked() -> None:
    with running_sim() as (sim, ctrl):
        assert ctrl.greeting == "GrblHAL 1.1f ['$' or '$HELP' for help]"
        assert ctrl.status().state == "Alarm"
        with pytest.raises(GrblError, match=r"error:9 \(G-code lock") as info:
            ctrl.move_linear([1, 0, 0, 0], 100)
        assert info.value.code == 9
        ctrl.unlock()
        assert ctrl.status().state == "Idle"


def test_homing_sets_minus_the_pulloff_as_stock_grbl_does() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.unlock()
        ctrl.move_linear([-5.0, -3.0, -2.0, -1.0], 3000)
        ctrl.wait_idle(2.0)
        np.testing.assert_allclose(sim.sim_true_axes_mm(), [-5.0, -3.0, -2.0, -1.0])
        ctrl.home()
        assert ctrl.status().state == "Idle"
        np.testing.assert_array_equal(ctrl.status().mpos_mm, [-1.0] * 4)  # -$27
        # the pull-off pays out 1 mm past each tension switch's trip point
        np.testing.assert_allclose(sim.sim_true_payout_mm(), [1.0] * 4)


def test_homing_force_set_origin_build_sets_zero() -> None:
    with running_sim(force_set_origin=True, homing_pulloff_mm=2.0) as (sim, ctrl):
        ctrl.home()
        np.testing.assert_array_equal(ctrl.status().mpos_mm, np.zeros(4))
        np.testing.assert_allclose(sim.sim_true_payout_mm(), [2.0] * 4)
        # same window [-max_travel, 0] with the default homing direction
        with pytest.raises(GrblAlarm, match="ALARM:2"):
            ctrl.move_linear([0.5, 0.0, 0.0, 0.0], 600.0)


def test_homing_reels_in_the_slack_then_pulls_off() -> None:
    with running_sim(park_slack_mm=4.0) as (sim, ctrl):
        np.testing.assert_allclose(sim.sim_true_payout_mm(), [4.0] * 4)  # parked, cables slack
        ctrl.home()
        np.testing.assert_allclose(sim.sim_true_payout_mm(), [1.0] * 4)


def test_feed_rate_must_be_set_after_reset() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        with pytest.raises(GrblError, match=r"rejected 'G1 X1 Y0 Z0 A0': error:22 \(undefined feed rate"):
            ctrl.send("G1 X1 Y0 Z0 A0")
        with pytest.raises(GrblError, match="error:20"):
            ctrl.send("G2 X1")


def test_move_arrives_at_target_with_axes_interpolated_together() -> None:
    with running_sim(time_scale=20.0) as (sim, ctrl):
        ctrl.home()
        ctrl.select_absolute_mm()
        start = ctrl.status().mpos_mm
        target = np.array([-41.0, -21.0, -11.0, -1.0])
        ctrl.move_linear(target, 1200.0)  # 45.8 mm at 20 mm/s: 2.3 s simulated
        mid = wait_for_state(ctrl, ("Run",))
        assert 0.0 < mid.feed_mm_min <= 1200.0
        samples = [ctrl.status().mpos_mm for _ in range(5)]
        for mpos in samples:
            fraction = (mpos[:3] - start[:3]) / (target[:3] - start[:3])
            assert np.ptp(fraction) < 0.01 / 10.0 + 1e-9  # equal fractions up to one 0.01 mm step
            assert mpos[3] == -1.0
        final = ctrl.wait_idle(5.0)
        np.testing.assert_array_equal(final.mpos_mm, target)
        np.testing.assert_array_equal(sim.sim_true_axes_mm(), target)


def test_planner_buffer_holds_ok_until_space_and_runs_every_block() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        for k in range(1, 31):  # twice the 15-block planner
            ctrl.move_linear([-k * 0.5, -k * 0.25, -1.0, -k * 0.1], 3000.0)
        ctrl.wait_idle(5.0)
        np.testing.assert_allclose(sim.sim_true_axes_mm(), [-15.0, -7.5, -1.0, -3.0])


def test_feed_hold_freezes_and_cycle_start_resumes() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-100.0, -1.0, -1.0, -1.0], 300.0)  # 20 s simulated
        wait_for_state(ctrl, ("Run",))
        ctrl.feed_hold()
        held = wait_for_state(ctrl, ("Hold:0",))
        again = wait_for_state(ctrl, ("Hold:0",))
        np.testing.assert_array_equal(held.mpos_mm, again.mpos_mm)
        assert -100.0 < held.mpos_mm[0] < -1.0
        ctrl.cycle_start()
        wait_for_state(ctrl, ("Run",))
        np.testing.assert_array_equal(ctrl.wait_idle(5.0).mpos_mm, [-100.0, -1.0, -1.0, -1.0])


def test_soft_reset_during_motion_is_alarm_3_but_after_hold_keeps_position() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-100.0, -1.0, -1.0, -1.0], 300.0)
        wait_for_state(ctrl, ("Run",))
        ctrl.soft_reset()
        assert ctrl.alarm_code == 3
        with pytest.raises(GrblAlarm, match=r"ALARM:3 \(abort during cycle"):
            ctrl.wait_idle(1.0)
        ctrl.home()
        ctrl.move_linear([-100.0, -1.0, -1.0, -1.0], 300.0)
        wait_for_state(ctrl, ("Run",))
        ctrl.feed_hold()
        held = wait_for_state(ctrl, ("Hold:0",))
        ctrl.soft_reset()
        assert ctrl.alarm_code is None
        after = ctrl.status()
        assert after.state == "Idle"
        np.testing.assert_array_equal(after.mpos_mm, held.mpos_mm)


def test_soft_limit_gives_alarm_2_and_locks_until_reset() -> None:
    with running_sim(timeout_s=0.2, max_travel_mm=(50.0,) * 4) as (sim, ctrl):
        ctrl.home()
        with pytest.raises(GrblError, match=r"error:15 \(travel exceeded"):
            ctrl.send("$J=G90 X-60 F100")
        with pytest.raises(GrblError, match=r"error:15 \(travel exceeded"):
            ctrl.send("$J=G90 X0.5 F100")  # past the switch: above 0
        with pytest.raises(GrblAlarm, match=r"ALARM:2 \(soft limit") as info:
            ctrl.move_linear([-60.0, -1.0, -1.0, -1.0], 600.0)
        assert info.value.code == 2
        with pytest.raises(DeviceTimeout):  # locked: lines are ignored until a reset
            ctrl.send("$X")
        ctrl.soft_reset()
        assert ctrl.status().state == "Alarm"
        ctrl.unlock()
        ctrl.move_linear([-40.0, 0.0, -50.0, -1.0], 6000.0)  # the window's ends are allowed
        np.testing.assert_array_equal(ctrl.wait_idle(2.0).mpos_mm, [-40.0, 0.0, -50.0, -1.0])


def test_jog_moves_in_jog_state() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.send("$J=G91 X-5 A-2 F600")
        assert wait_for_state(ctrl, ("Jog", "Idle")).state in ("Jog", "Idle")
        np.testing.assert_array_equal(ctrl.wait_idle(2.0).mpos_mm, [-6.0, -1.0, -1.0, -3.0])


def test_hard_limit_alarm_mid_move() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-100.0, -1.0, -1.0, -1.0], 300.0)
        wait_for_state(ctrl, ("Run",))
        sim.sim_raise_alarm(1)
        with pytest.raises(GrblAlarm, match=r"ALARM:1 \(hard limit") as info:
            ctrl.wait_idle(2.0)
        assert info.value.code == 1
        stopped = sim.sim_true_axes_mm()[0]
        assert -100.0 < stopped < -1.0
        assert ctrl.status().state == "Alarm"


def test_dropped_reply_is_device_timeout() -> None:
    with running_sim(timeout_s=0.2) as (sim, ctrl):
        ctrl.home()
        sim.sim_drop_replies(1)
        with pytest.raises(DeviceTimeout, match=r"timed out waiting for a reply to 'G21 G90'"):
            ctrl.select_absolute_mm()
        ctrl.select_absolute_mm()  # the next exchange works again


def test_disconnect_mid_move_is_port_lost() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-100.0, -1.0, -1.0, -1.0], 300.0)
        wait_for_state(ctrl, ("Run",))
        sim.sim_disconnect()
        with pytest.raises(PortLost, match=sim.port_name):
            ctrl.wait_idle(2.0)


def test_settings_report_steps_per_mm() -> None:
    with running_sim(steps_per_mm=(80.0, 80.0, 80.0, 80.0)) as (sim, ctrl):
        values = ctrl.settings()
        assert [values[100 + i] for i in range(4)] == [80.0] * 4
        assert values[22] == 1.0 and values[130] == 2000.0
        ctrl.check_steps_per_mm([80.0] * 4)


def test_encoder_noise_only_affects_reported_mpos() -> None:
    rng = np.random.default_rng(7)
    with running_sim(encoder_noise_mm=0.05, rng=rng) as (sim, ctrl):
        ctrl.home()
        reports = np.array([ctrl.status().mpos_mm for _ in range(40)])
        np.testing.assert_array_equal(sim.sim_true_axes_mm(), [-1.0] * 4)
        assert 0.03 < reports.std() < 0.07
        assert abs(reports.mean() + 1.0) < 0.03


def test_quantisation_to_steps() -> None:
    with running_sim(steps_per_mm=(80.0,) * 4) as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-1.0081, -1.0, -1.0, -1.004], 6000.0)  # -80.648 and -80.32 steps
        ctrl.wait_idle(2.0)
        np.testing.assert_allclose(sim.sim_true_axes_mm(), [-81 / 80, -1.0, -1.0, -1.0], atol=1e-12)


def test_sim_validation() -> None:
    with pytest.raises(ValueError, match="time_scale must be >= 1"):
        SimGrblController(time_scale=0.5)
    with pytest.raises(ValueError, match="injected numpy Generator"):
        SimGrblController(encoder_noise_mm=0.1)
    with pytest.raises(Exception, match="not started"):
        SimGrblController().port_name  # noqa: B018


def test_status_can_be_polled_from_another_thread_during_a_move() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-30.0, -30.0, -1.0, -1.0], 1200.0)
        seen: list[str] = []
        poller = threading.Thread(target=lambda: seen.extend(ctrl.status().state for _ in range(10)))
        poller.start()
        final = ctrl.wait_idle(5.0)
        poller.join()
        assert len(seen) == 10 and set(seen) <= {"Run", "Idle"}
        np.testing.assert_array_equal(final.mpos_mm, [-30.0, -30.0, -1.0, -1.0])


def test_emergency_stop_latches_until_cleared() -> None:
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-100.0, -1.0, -1.0, -1.0], 300.0)
        wait_for_state(ctrl, ("Run",))
        ctrl.emergency_stop(settle_s=1.0)
        assert ctrl.emergency_stopped and ctrl.alarm_code is None
        stopped = sim.sim_true_axes_mm()
        assert -100.0 < stopped[0] < -1.0 and ctrl.status().state == "Idle"
        with pytest.raises(EStop, match=r"emergency-stopped: refusing 'G1 X-1\.000"):
            ctrl.move_linear([-1.0, -1.0, -1.0, -1.0], 600.0)
        assert ctrl.settings()[100] == 100.0  # read-only $ commands still work
        ctrl.clear_emergency_stop()
        ctrl.move_linear([-1.0, -1.0, -1.0, -1.0], 6000.0)
        np.testing.assert_array_equal(ctrl.wait_idle(2.0).mpos_mm, [-1.0] * 4)


def test_soft_limits_need_homing_enabled() -> None:
    with running_sim(soft_limits=False) as (sim, ctrl):
        ctrl.send("$22=0")
        with pytest.raises(GrblError, match=r"error:10"):
            ctrl.send("$20=1")


def test_soft_limit_during_motion_decelerates_then_alarms_with_position_kept() -> None:
    with running_sim(time_scale=5.0, max_travel_mm=(300.0,) * 4) as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-200.0, -1.0, -1.0, -1.0], 6000.0)
        while ctrl.status().feed_mm_min < 6000.0:
            pass
        with pytest.raises(GrblAlarm, match="ALARM:2"):
            ctrl.move_linear([-301.0, -1.0, -1.0, -1.0], 6000.0)
        assert sim.sim_speed_mm_s() == 0.0 and sim.sim_state() == "Alarm"
        at_alarm = sim.sim_true_axes_mm()
        assert -200.0 < at_alarm[0] < -26.0  # braked on the path, short of the accepted block's end
        np.testing.assert_array_equal(ctrl.status().mpos_mm, at_alarm)  # position retained


def test_motion_accelerates_and_feed_hold_decelerates_over_v2_over_2a() -> None:
    accel = 200.0
    with running_sim(time_scale=5.0, accel_mm_s2=(accel,) * 4) as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-400.0, -1.0, -1.0, -1.0], 6000.0)  # 100 mm/s: 25 mm to stop
        first = wait_for_state(ctrl, ("Run",))
        assert first.feed_mm_min < 6000.0  # still accelerating: 0.5 s to full speed
        while ctrl.status().feed_mm_min < 6000.0:
            pass
        ctrl.feed_hold()
        braking = wait_for_state(ctrl, ("Hold:1",))
        held = wait_for_state(ctrl, ("Hold:0",), timeout_s=5.0)
        v = braking.feed_mm_min / 60.0
        run_on = abs(held.mpos_mm[0] - braking.mpos_mm[0])
        # from the reported speed the axis runs on v^2 / 2a along the path (FS is whole mm/min)
        assert run_on == pytest.approx(v * v / (2 * accel), abs=0.05)
        assert v > 20.0 and run_on > 1.0  # it really was moving when the hold began
        ctrl.cycle_start()
        np.testing.assert_array_equal(ctrl.wait_idle(10.0).mpos_mm, [-400.0, -1.0, -1.0, -1.0])


def test_jog_cancel_decelerates_then_flushes_the_jog() -> None:
    with running_sim(time_scale=5.0) as (sim, ctrl):
        ctrl.home()
        ctrl.send("$J=G91 X-300 F6000")
        while ctrl.status().feed_mm_min < 6000.0:
            pass
        ctrl._write(b"\x85")
        final = ctrl.wait_idle(5.0)
        assert -300.0 < final.mpos_mm[0] < -25.0 and sim.sim_speed_mm_s() == 0.0


def test_homing_away_from_the_fixture_trips_the_switches_at_once() -> None:
    """What the robot's return-to-fixture prevents: taut cables trip every switch immediately,
    so the reference is off by the cable paid out since the fixture."""
    with running_sim() as (sim, ctrl):
        ctrl.home()
        ctrl.move_linear([-30.0, -40.0, -1.0, -1.0], 3000.0)
        ctrl.wait_idle(2.0)
        ctrl.home()
        np.testing.assert_array_equal(ctrl.status().mpos_mm, [-1.0] * 4)  # looks homed ...
        np.testing.assert_allclose(sim.sim_true_payout_mm(), [31.0, 41.0, 1.0, 1.0])  # ... but is not


@pytest.mark.parametrize("speed_mm_s", [127.92596298149074, 61.3, 40.0])
def test_a_deceleration_ends_at_rest_exactly(speed_mm_s) -> None:
    """v + a * (0 - v) / a rounds to 1.4e-14 mm/s for some speeds: a feed hold then never came to
    rest (Hold:1 for ever, every emergency stop waiting out its settle time)."""
    from rig.devices.cable.sim_grbl_motion import AxisMotion, axis_settings

    motion = AxisMotion(axis_settings([80.0] * 4, [6000.0] * 4, [253.7] * 4, [2000.0] * 4))
    motion.speed_mm_s = speed_mm_s
    left = motion._ramp(1.0, speed_mm_s, -253.7, 0.0, 1e9)
    assert motion.speed_mm_s == 0.0 and motion.at_rest and left > 0.0
