"""The capture engine driving the real drivers against the simulated devices (pty emulators):
pose tags against the true rendering pose, faults ending in a safe stop, and resume."""

import math
import os
import signal

import numpy as np
import pytest

from capture.engine import CaptureEngine, CaptureFault, State
from capture.plans import load_plan_params, make_plan
from capture.run import resume_capture, run_capture, stack_header
from capture.signals import CaptureStopped
from capture.stack import StackWriter, read_stack
from rig.core.errors import ChecksumError, DeviceError, DeviceTimeout, HardwareFault, LimitError, PortLost
from rig.devices.backends import open_rig
from rig.devices.model import RigModel
from rig.core.geometry import rotation_angle_deg



def run_with_sim(cfg, plan_name, out, inject=None, record_truth=None):
    """Capture `plan_name` for plant1 on a fresh simulated rig; `inject(done, sims)` runs after
    every written shot; `record_truth` collects the true rendering pose per shot index."""
    plant = cfg.plant("plant1")
    plan = make_plan(load_plan_params(plan_name), plant.id, plant.xyz_m)
    writer = StackWriter.create(out, stack_header(cfg, plan, "s"))
    with open_rig(cfg) as (hw, sims):
        def progress(done, total):
            if record_truth is not None and done > 0:
                record_truth[max(writer.done_indices)] = sims.camera.last_world_T_cam.copy()
            if inject is not None:
                inject(done, sims)

        engine = CaptureEngine(hw, cfg.capture, progress=progress)
        try:
            return engine.run(plan, writer), engine
        except CaptureFault as fault:
            fault.engine = engine
            raise


def pose_errors(stack, truth):
    pos, rot = [], []
    for im in stack.images:
        T = truth[im.index]
        pos.append(np.linalg.norm(im.world_T_cam[:3, 3] - T[:3, 3]))
        rot.append(rotation_angle_deg(im.world_T_cam[:3, :3], T[:3, :3]))
    return np.array(pos), np.array(rot)


def test_circle15deg_complete_with_exact_pose_tags(fast_sim, tmp_path):
    cfg = fast_sim()
    truth = {}
    result, engine = run_with_sim(cfg, "circle15deg", tmp_path / "s", record_truth=truth)
    assert engine.state is State.DONE and result.shots_taken == 120
    stack = read_stack(tmp_path / "s")
    assert stack.complete and len(stack.images) == 120 and len(truth) == 120
    # 360 degrees in 15-degree sectors, every image tagged from the encoders
    assert sorted({im.record["sector_deg"] for im in stack.images}) == pytest.approx([15.0 * k for k in range(24)])
    assert {im.world_T_cam_source for im in stack.images} == {"encoders"}
    pos, rot = pose_errors(stack, truth)
    assert pos.max() < 1e-3 and rot.max() < 0.1
    # the commanded pose is reached within the servo's 0.088 deg resolution
    cmd = [rotation_angle_deg(im.world_T_cam[:3, :3], im.world_T_cam_commanded[:3, :3]) for im in stack.images]
    assert max(cmd) < 0.1
    # the camera really looks at the plant: its target projects near the image centre
    K = np.array(stack.manifest["camera"]["K"])
    for im in stack.images[::17]:
        target = np.array(stack.manifest["plan"]["shots"][im.index]["target_m"])
        p = np.linalg.inv(im.world_T_cam) @ np.r_[target, 1]
        uv = (K @ p[:3])[:2] / p[2]
        assert np.linalg.norm(uv - K[:2, 2]) < 3.0


def test_pose_tags_within_configured_encoder_noise(fast_sim, small_plan_file, tmp_path):
    cfg = fast_sim(cable_encoder_noise_mm=0.5, servo_encoder_noise_counts=1.0, seed=3)
    truth = {}
    run_with_sim(cfg, small_plan_file, tmp_path / "s", record_truth=truth)
    pos, rot = pose_errors(read_stack(tmp_path / "s"), truth)
    # noise is really applied ...
    assert pos.max() > 1e-5 and rot.max() > 1e-3
    # ... and the tags stay within it: 0.5 mm cable noise moves the base a few mm at most,
    # 1 count = 0.088 deg per joint (plus the lever arm of the 0.15 m arm). The base tilts with
    # the lengths (about 0.6 deg per mm of one cable), so the rotation bound is 4 sigma through
    # the model's own sensitivity to each cable, plus the servos'.
    assert np.median(pos) < 2.5e-3 and pos.max() < 6e-3
    model = RigModel.from_sections(cfg.cable, cfg.arm)
    for im, err in zip(read_stack(tmp_path / "s").images, rot):
        lengths, joints = np.array(im.record["cable_lengths_m"]), np.array(im.record["joints_rad"])
        base = model.pose_from_encoders(lengths, joints).world_T_cam
        per_cable = [rotation_angle_deg(model.pose_from_encoders(lengths + 1e-4 * np.eye(4)[i], joints).world_T_cam[:3, :3],
                                        base[:3, :3]) / 0.1 for i in range(4)]  # deg per mm
        bound = 4 * 0.5 * float(np.linalg.norm(per_cable)) + 4 * math.degrees(2 * math.pi / 4096) * math.sqrt(2)
        assert err < bound, (im.index, err, bound)


FAULTS = [
    ("corrupt CRC", lambda s: s.bus.sim_corrupt_next_replies(20), ChecksumError, "ChecksumError"),
    ("missing replies", lambda s: s.bus.sim_drop_replies(2, 20), DeviceTimeout, "did not answer"),
    ("hardware error", lambda s: s.bus.sim_set_hardware_error(2, 0x24), HardwareFault, "overheating, overload"),
    ("servo port lost", lambda s: s.bus.sim_disconnect(), PortLost, "PortLost"),
    ("winch port lost", lambda s: s.grbl.sim_disconnect(), PortLost, "PortLost"),
    ("winch alarm", lambda s: s.grbl.sim_raise_alarm(1), HardwareFault, "ALARM:1"),
    ("e-stop", lambda s: s.grbl.sim_raise_alarm(10), HardwareFault, "e-stop asserted"),
    ("camera frame lost", lambda s: s.camera.sim_fail_next(1), DeviceError, "camera"),
]


@pytest.mark.parametrize("name,inject,exc_type,text", FAULTS, ids=[f[0] for f in FAULTS])
def test_fault_safe_stop_then_resume_completes(name, inject, exc_type, text, fast_sim, small_plan_file, tmp_path):
    cfg = fast_sim()
    out = tmp_path / "s"

    def at_shot_3(done, sims):
        if done == 3:
            inject(sims)

    with pytest.raises(CaptureFault) as info:
        run_with_sim(cfg, small_plan_file, out, inject=at_shot_3)
    fault = info.value
    assert isinstance(fault.cause, exc_type)
    assert fault.engine.state is State.FAULTED
    assert fault.shot_index == 3
    stack = read_stack(out)
    assert stack.status == "incomplete" and not stack.complete
    assert text in stack.manifest["incomplete_reason"] and "shot 3" in stack.manifest["incomplete_reason"]
    assert [im.index for im in stack.images] == [0, 1, 2]
    before = {im.file: (out / im.file).read_bytes() for im in stack.images}
    # the winch controller's position went with the alarm (the refusal that follows is the
    # data directory's record, written by rig capture: test_after_an_alarm_mid_bed_...)
    assert stack.manifest["position_lost"] is ("ALARM" in text or "e-stop" in text)
    result = resume_capture(out)
    stack = read_stack(out)
    assert stack.complete and result.shots_taken == 8
    assert [im.index for im in stack.images] == list(range(8))  # none lost, none duplicated
    assert len({im.file for im in stack.images}) == 8
    assert sorted(p.name for p in (out / "images").iterdir()) == [f"{i:04d}.png" for i in range(8)]
    for f, data in before.items():
        assert (out / f).read_bytes() == data  # shots taken before the fault are kept as they were


def test_unreachable_plan_refused_before_any_motion(fast_sim, tmp_path):
    cfg = fast_sim()
    p = tmp_path / "far.yaml"
    p.write_text("name: far\nsector_deg: 90\nradius_m: 0.9\n")
    plant = cfg.plant("plant1")
    plan = make_plan(load_plan_params(str(p)), plant.id, plant.xyz_m)
    writer = StackWriter.create(tmp_path / "s", stack_header(cfg, plan, "s"))
    with open_rig(cfg) as (hw, sims):
        engine = CaptureEngine(hw, cfg.capture)
        with pytest.raises(CaptureFault) as info:
            engine.run(plan, writer)
        assert isinstance(info.value.cause, LimitError)
        assert sims.grbl.sim_state() == "Alarm"  # never homed: no motion at all
        np.testing.assert_array_equal(sims.grbl.sim_true_axes_mm(), np.zeros(4))
    msg = str(info.value)
    assert "shot 0" in msg and "needs the base at" in msg
    assert read_stack(tmp_path / "s").manifest["incomplete_reason"].startswith("plan refused before any motion")


def test_interrupt_stops_motion_and_keeps_a_resumable_stack(fast_sim, small_plan_file, tmp_path):
    """SIGINT (Ctrl-C) arrives as KeyboardInterrupt."""
    cfg = fast_sim()
    out = tmp_path / "s"

    def interrupt(done, sims):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_with_sim(cfg, small_plan_file, out, inject=interrupt)
    stack = read_stack(out)
    assert stack.status == "incomplete"
    assert stack.manifest["incomplete_reason"] == "interrupted after shot 1 (stack 0, 0 deg, shot 1)"
    assert [im.index for im in stack.images] == [0, 1]
    resume_capture(out)
    assert [im.index for im in read_stack(out).images] == list(range(8))


def test_a_ctrl_c_before_the_first_move_is_recorded_in_the_stack(fast_sim, small_plan_file, tmp_path, monkeypatch):
    """A Ctrl-C while the devices connect or the plan is checked (circle15deg's check takes
    seconds) left the stack in_progress with no reason, though the CLI said it was marked."""
    def interrupted(self, plan):
        raise KeyboardInterrupt

    monkeypatch.setattr(CaptureEngine, "check_plan", interrupted)
    out = tmp_path / "s"
    with pytest.raises(KeyboardInterrupt):
        run_capture(fast_sim(), small_plan_file, "plant1", out)
    stack = read_stack(out)
    assert stack.status == "incomplete" and not stack.images
    assert stack.manifest["incomplete_reason"] == "interrupted (Ctrl-C) before the first move (0 of 8 shots present)"
    monkeypatch.undo()
    resume_capture(out)
    assert [im.index for im in read_stack(out).images] == list(range(8))


def test_sigterm_stops_motion_and_keeps_a_resumable_stack(fast_sim, small_plan_file, tmp_path):
    """`systemctl stop` sends SIGTERM: the capture job turns it into a fault (safe stop, stack
    marked incomplete naming the shot) instead of dying with the winches' planner still running."""
    cfg = fast_sim()
    out = tmp_path / "s"
    before = signal.getsignal(signal.SIGTERM)

    def terminate(done, total):
        if done == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(CaptureFault) as info:
        run_capture(cfg, small_plan_file, "plant1", out, progress=terminate)
    assert isinstance(info.value.cause, CaptureStopped) and info.value.shot_index == 1
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is only installed during the capture
    stack = read_stack(out)
    assert stack.status == "incomplete" and "after shot 1 (stack 0, 0 deg, shot 1): stopped by SIGTERM" in stack.manifest["incomplete_reason"]
    assert [im.index for im in stack.images] == [0, 1]
    resume_capture(out)
    assert [im.index for im in read_stack(out).images] == list(range(8))


def test_a_disk_that_fills_during_the_capture_still_reports_the_shot_and_keeps_the_shots(fast_sim, small_plan_file,
                                                                                        tmp_path, monkeypatch):
    """Shot 2's manifest entry and then the incomplete reason hit a full disk: the reason's
    OSError replaced the fault, so the console said only '[Errno 28] No space left on device'
    (no shot, no stack) and the writer believed a status the file never got."""
    import errno

    from capture import stack as stack_module

    cfg = fast_sim()
    out = tmp_path / "s"
    real_write = stack_module.atomic_write_bytes

    def full_disk_after_shot_2s_image(path, data, *a, **kw):
        if len(list((out / "images").glob("*.png"))) >= 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_write(path, data, *a, **kw)

    monkeypatch.setattr(stack_module, "atomic_write_bytes", full_disk_after_shot_2s_image)
    with pytest.raises(CaptureFault) as info:
        run_with_sim(cfg, small_plan_file, out)
    fault = info.value
    assert isinstance(fault.cause, OSError) and fault.shot_index == 2
    assert str(fault).startswith("OSError at shot 2 (stack 1, 90 deg, shot 0): [Errno 28] No space left on device")
    assert str(fault).endswith("; the stack's manifest could not record this (No space left on device)")
    assert fault.engine.ended_with is not None
    monkeypatch.undo()  # space freed: the stack resumes from shot 2
    stack = read_stack(out)
    assert stack.status == "in_progress" and [im.index for im in stack.images] == [0, 1]
    resume_capture(out)
    assert [im.index for im in read_stack(out).images] == list(range(8))


def test_after_an_alarm_mid_bed_the_next_capture_refuses_to_home_until_the_base_is_parked(fast_sim, small_plan_file,
                                                                                         tmp_path, monkeypatch):
    """A hard-limit alarm mid-bed, then the next capture: it ran $H where the base hung, so every
    later tag was ~0.4 m off and the scan reported success. grblHAL reports only Alarm:11 after
    the reset that follows (as after a power-up), so the data directory keeps the record: the
    next capture, in a new process, refuses before any motion, naming --parked; --parked homes
    and clears the record."""
    from capture.run import POSITION_LOST_FILE
    from rig.devices.cable.robot import PositionLost
    from rig.devices.cable.sim_grbl import SimGrblController

    monkeypatch.setenv("RIG_DATA_DIR", str(tmp_path / "data"))
    cfg = fast_sim()
    controllers = []
    real_start = SimGrblController.start
    monkeypatch.setattr(SimGrblController, "start", lambda self: controllers.append(real_start(self)) or controllers[-1])

    def alarm_at_shot_3(done, total):
        if done == 3:
            controllers[-1].sim_raise_alarm(1)

    with pytest.raises(CaptureFault, match="ALARM:1"):
        run_capture(cfg, small_plan_file, "plant1", tmp_path / "a", progress=alarm_at_shot_3)
    assert controllers[-1].sim_state() == "Alarm"
    record = tmp_path / "data" / POSITION_LOST_FILE
    assert f"{tmp_path / 'a'}: GrblAlarm at shot 3" in record.read_text()
    with pytest.raises(CaptureFault) as info:
        run_capture(cfg, small_plan_file, "plant2", tmp_path / "b")
    assert isinstance(info.value.cause, PositionLost) and info.value.shot_index is None
    assert "(Alarm:11, as grblHAL reports after a reset) after the last capture lost the position" in str(info.value)
    assert "then run again with --parked" in str(info.value)
    np.testing.assert_array_equal(controllers[-1].sim_true_axes_mm(), np.zeros(4))  # never homed, never moved
    assert not read_stack(tmp_path / "b").images and read_stack(tmp_path / "b").manifest["position_lost"]
    result = resume_capture(tmp_path / "b", assume_parked=True)  # the operator parked it
    assert result.shots_taken == 8 and not record.exists()
    resume_capture(tmp_path / "a")  # homed since: no --parked needed
    assert read_stack(tmp_path / "a").complete


def test_the_base_returns_to_its_parking_fixture_after_the_last_shot(fast_sim, small_plan_file, tmp_path):
    """A base left hanging over the bed after a capture would be homed where it hangs after a
    power cut (grblHAL powers up asking for $H): the capture ends with the winches' true payout
    back where homing left it, and only then is the stack complete."""
    payout = {}

    def record(done, sims):
        payout.setdefault(done, sims.grbl.sim_true_payout_mm())
        payout["sims"] = sims

    result, engine = run_with_sim(fast_sim(), small_plan_file, tmp_path / "s", inject=record)
    assert engine.state is State.DONE and result.shots_taken == 8 and read_stack(tmp_path / "s").complete
    last_shot = payout[8]
    end = payout["sims"].grbl.sim_true_payout_mm()
    assert np.abs(last_shot - payout[0]).max() > 50.0  # the last shot is far from the fixture
    np.testing.assert_allclose(end, payout[0], atol=0.05)  # back in the fixture, to the winches' step


def test_a_fault_on_the_way_back_leaves_every_shot_and_a_resume_completes(fast_sim, small_plan_file, tmp_path):
    def alarm_after_the_last_shot(done, sims):
        if done == 8:
            sims.grbl.sim_raise_alarm(1)  # a hard limit trips on the return trip

    with pytest.raises(CaptureFault, match="GrblAlarm while returning to the parking fixture after the last shot"):
        run_with_sim(fast_sim(), small_plan_file, tmp_path / "s", inject=alarm_after_the_last_shot)
    stack = read_stack(tmp_path / "s")
    assert not stack.complete and len(stack.images) == 8 and stack.manifest["position_lost"]
    result = resume_capture(tmp_path / "s", assume_parked=True)  # the operator parked it
    assert result.shots_taken == 8 and read_stack(tmp_path / "s").complete
