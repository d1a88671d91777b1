"""The simulated vehicle's flight model with a geofence (pure, stepped in sim time): a gust blows it
out of the uploaded polygon and it answers as ArduCopter does; the truth is the model's position."""

from __future__ import annotations

import numpy as np
from mission_testkit import fence_items, survey_items

from missions.sim_autopilot import MODE_AUTO, MODE_BRAKE, MODE_RTL, Autopilot, SimVehicleParams
from missions.sim_fence import FENCE_PARAMS, FENCE_TYPE_POLYGON, Fence, polygons_from_items

PARAMS = SimVehicleParams()
FIELD = [(-3.0, -3.0), (15.0, -3.0), (15.0, 5.0), (-3.0, 5.0)]


def flying(action: int = 1, enable: bool = True, corners=FIELD) -> Autopilot:
    """Armed, the survey along y = 1 m started, a fence round it (FENCE_ACTION `action`)."""
    fence = Fence({**FENCE_PARAMS, "FENCE_ENABLE": float(enable), "FENCE_ACTION": float(action)})
    ap = Autopilot(PARAMS, np.random.default_rng(1), fence=fence)
    fence.set_polygons(polygons_from_items(tuple(fence_items(PARAMS, corners)),
                                           lambda lat, lon: ap.geodetic_to_enu(lat, lon, 0.0)))
    ap.mission = tuple(survey_items(PARAMS, [(1.0, 1.0), (12.0, 1.0)]))
    assert ap.arm(True) and ap.start_mission()
    return ap


def run(ap: Autopilot, seconds: float, track: list | None = None) -> None:
    for _ in range(int(round(seconds / 0.02))):
        ap.step(0.02)
        if track is not None:
            track.append((ap.time_s, ap.mode, ap.position_enu_m.copy()))


def until_photos(ap: Autopilot, n: int) -> None:
    while len(ap.triggers) < n:
        ap.step(0.02)


def texts(ap: Autopilot) -> list[str]:
    return [e[2] for e in ap.events if e[0] == "text"]


def test_a_gust_out_of_the_fence_ends_in_rtl_home():
    ap = flying()
    until_photos(ap, 5)
    ap.sim_gust((0.0, 3.0), 3.0)  # 9 m north: the fence's edge is 4 m north of the track
    track: list = []
    run(ap, 60.0, track)
    outside = [(t, mode, p) for t, mode, p in track if p[1] + PARAMS.gps_bias_enu_m[1] > 5.0]
    assert outside and outside[0][1] == MODE_AUTO  # the vehicle itself went out, in its mission
    after = [(t, mode, p) for t, mode, p in track if t > outside[0][0] + 0.1]
    assert after[0][1] == MODE_RTL and "Polygon fence breached" in texts(ap)
    assert ("fence",) in ap.events and ap.fence.breach_count == 1
    # heading home: the distance to home falls once the gust is over, and it lands there, disarmed
    calm = [np.hypot(*p[:2]) for t, mode, p in after if t > ap.fence.breach_time_s + 3.0 and p[2] > 0.5]
    assert calm and all(b <= a + 1e-9 for a, b in zip(calm, calm[1:]))
    assert np.hypot(*ap.position_enu_m[:2]) < 1e-6 and ap.position_enu_m[2] < 1e-6
    assert not ap.armed and ap.mode == MODE_RTL and not ap.mission_complete
    assert "Fence breach cleared" in texts(ap)  # back inside on the way home


def test_report_only_flies_the_mission_on():
    ap = flying(action=0)
    until_photos(ap, 5)
    ap.sim_gust((0.0, 3.0), 3.0)
    run(ap, 80.0)
    assert ap.fence.breach_count == 1 and "Polygon fence breached" in texts(ap)
    assert ap.mission_complete and ap.mode == MODE_AUTO


def test_brake_holds_where_it_is():
    ap = flying(action=4)
    until_photos(ap, 5)
    ap.sim_gust((0.0, 3.0), 3.0)
    run(ap, 10.0)
    assert ap.mode == MODE_BRAKE and ap.armed and ap.position_enu_m[1] > 5.0


def test_an_unenforced_fence_lets_the_gust_carry_it_out():
    ap = flying(enable=False)
    until_photos(ap, 5)
    ap.sim_gust((0.0, 3.0), 3.0)
    run(ap, 10.0)
    assert ap.mode == MODE_AUTO and ap.fence.breach_count == 0 and not texts(ap)


def test_it_will_not_arm_outside_its_fence():
    fence = Fence({**FENCE_PARAMS, "FENCE_ENABLE": 1.0})
    ap = Autopilot(PARAMS, np.random.default_rng(1), fence=fence)
    fence.set_polygons(polygons_from_items(tuple(fence_items(PARAMS, [(2.0, 2.0), (9.0, 2.0), (9.0, 9.0)])),
                                           lambda lat, lon: ap.geodetic_to_enu(lat, lon, 0.0)))
    assert not ap.arm(True) and not ap.armed
    assert texts(ap) == ["Arm: Vehicle breaching Polygon fence"] and fence.breaches == FENCE_TYPE_POLYGON
