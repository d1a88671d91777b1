"""Rig's reading of a vehicle's geofence reports from standard MAVLink messages, fed by hand in the
orders a radio may deliver them (no vehicle): one breach per event, its fences, place and response."""

from __future__ import annotations

from missions.fence_watch import FenceWatch, Whereabouts
from missions.link import mavlink

QUAD, PLANE = mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_FIXED_WING
HERE = Whereabouts(1.3483, 103.6831, 3.0, 5, 7)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def fence_status(breached: int, count: int, kind: int = mavlink.FENCE_BREACH_BOUNDARY):
    return mavlink.MAVLink_fence_status_message(breached, count, kind, 1234, 0)


def text(words: str):
    return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_NOTICE, words.encode(), 0, 0)


def heartbeat(mode: int):
    return mavlink.MAVLink_heartbeat_message(QUAD, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 4, 3)


def sys_status(breached: bool):
    bit = mavlink.MAV_SYS_STATUS_GEOFENCE
    return mavlink.MAVLink_sys_status_message(bit, bit, 0 if breached else bit, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)


def feed(watch: FenceWatch, *msgs) -> list:
    return [b for b in (watch.absorb(m, lambda: HERE) for m in msgs) if b is not None]


def test_status_text_and_mode_of_one_breach_are_one_report():
    watch = FenceWatch(QUAD, Clock())
    new = feed(watch, heartbeat(3), fence_status(0, 2), fence_status(1, 3), text("Polygon fence breached"),
               heartbeat(6), fence_status(1, 3), heartbeat(6))
    assert len(new) == 1
    (b,) = watch.breaches()
    assert b.fences == "Polygon fence" and b.breach_count == 3 and b.modes == ("RTL",) and b.left_the_mission
    assert b.heard_by == ("FENCE_STATUS", "STATUSTEXT") and b.where == HERE
    assert b.describe() == ("geofence breached: Polygon fence at 1.3483000, 103.6831000, 3.0 m above home, during "
                            "mission item 5 after 7 photos; the vehicle left its mission and switched to RTL "
                            "(reported by FENCE_STATUS, STATUSTEXT)")


def test_the_text_and_the_mode_may_come_first():
    watch = FenceWatch(QUAD, Clock())
    feed(watch, heartbeat(3), heartbeat(6), text("Polygon fence breached"), fence_status(1, 1))
    (b,) = watch.breaches()
    assert b.fences == "Polygon fence" and b.breach_count == 1 and b.modes == ("RTL",)


def test_a_count_from_an_earlier_flight_is_no_breach_and_a_second_one_is_counted():
    clock = Clock()
    watch = FenceWatch(QUAD, clock)
    feed(watch, fence_status(0, 4), heartbeat(3), fence_status(1, 5))
    clock.t += 10
    feed(watch, fence_status(1, 5), text("Fence breach cleared"), fence_status(0, 5))
    clock.t += 10
    feed(watch, fence_status(1, 6, mavlink.FENCE_BREACH_MAXALT))
    assert [(b.breach_count, b.fences) for b in watch.breaches()] == [
        (5, "boundary fence (polygon or circle)"), (6, "maximum altitude fence")]


def test_report_only_leaves_the_mission_flying():
    watch = FenceWatch(QUAD, Clock())
    feed(watch, heartbeat(3), fence_status(1, 1), text("Polygon fence breached"), heartbeat(3))
    (b,) = watch.breaches()
    assert b.modes == () and not b.left_the_mission and "only reported it and flew its mission on" in b.describe()


def test_modes_rig_commanded_itself_are_not_the_vehicles_response():
    watch = FenceWatch(QUAD, Clock())
    feed(watch, heartbeat(3), fence_status(1, 1))
    watch.following = False
    feed(watch, heartbeat(6))
    assert watch.breaches()[0].modes == ()


def test_sys_status_counts_only_from_a_vehicle_without_fence_status():
    watch = FenceWatch(QUAD, Clock())
    assert len(feed(watch, sys_status(False), heartbeat(3), sys_status(True), sys_status(True))) == 1
    assert watch.breaches()[0].fences == "an unnamed fence"
    other = FenceWatch(QUAD, Clock())
    assert feed(other, fence_status(0, 0), sys_status(True)) == []


def test_a_cameras_heartbeat_is_no_flight_mode():
    camera = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID,
                                               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 4, 3)
    watch = FenceWatch(QUAD, Clock())
    feed(watch, heartbeat(3), fence_status(1, 1), camera, heartbeat(6))
    assert watch.breaches()[0].modes == ("RTL",)


def test_plane_modes_are_named_by_its_own_table():
    watch = FenceWatch(PLANE, Clock())
    feed(watch, heartbeat(10), fence_status(1, 1), heartbeat(11))
    assert watch.breaches()[0].modes == ("RTL",)
