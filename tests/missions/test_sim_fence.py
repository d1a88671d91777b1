"""The simulated vehicle's geofence (pure): AC_Fence's breach bookkeeping and ArduCopter's response,
checked against what ArduPilot's code does (counts, backup fences, FENCE_ACTION choices, names)."""

from __future__ import annotations

import numpy as np
import pytest
from mission_testkit import fence_items

from missions.sim_autopilot import Autopilot, SimVehicleParams
from missions.link import mavlink
from missions.sim_fence import (BACKUP_DISTANCE_M, FENCE_PARAMS,
                                FENCE_TYPE_ALT_MAX, FENCE_TYPE_CIRCLE, FENCE_TYPE_POLYGON, Fence, FencePolygon,
                                copter_response, fence_names, mavlink_breach_type, polygons_from_items)

SQUARE = FencePolygon(np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]]), inclusion=True)


def fence(**params) -> Fence:
    f = Fence({**FENCE_PARAMS, "FENCE_ENABLE": 1.0, **params})
    f.set_polygons((SQUARE,))
    return f


def test_a_polygon_is_breached_once_until_the_vehicle_is_back_inside():
    f = fence()
    assert f.check(np.array([0.0, 0.0, 3.0]), 1.0) == 0 and f.breach_count == 0
    assert f.check(np.array([0.0, 6.0, 3.0]), 2.0) == FENCE_TYPE_POLYGON
    assert f.breach_count == 1 and f.breach_time_s == 2.0 and f.breaches == FENCE_TYPE_POLYGON
    assert f.breach_distance(FENCE_TYPE_POLYGON) == pytest.approx(1.0)
    assert f.check(np.array([0.0, 9.0, 3.0]), 3.0) == 0 and f.breach_count == 1  # still the same breach
    assert f.check(np.array([0.0, 4.0, 3.0]), 4.0) == 0 and f.breaches == 0
    assert f.check(np.array([0.0, 6.0, 3.0]), 5.0) == FENCE_TYPE_POLYGON and f.breach_count == 2


def test_an_exclusion_polygon_is_breached_from_inside():
    f = fence()
    f.set_polygons((FencePolygon(SQUARE.vertices_en_m, inclusion=False),))
    assert f.check(np.array([0.0, 0.0, 3.0]), 1.0) == FENCE_TYPE_POLYGON
    assert f.breach_distance(FENCE_TYPE_POLYGON) == pytest.approx(5.0)


def test_the_altitude_fence_and_its_backup_20_m_higher():
    f = fence(FENCE_ALT_MAX=10.0)
    assert f.check(np.array([0.0, 0.0, 11.0]), 1.0) == FENCE_TYPE_ALT_MAX
    assert f.check(np.array([0.0, 0.0, 11.0 + BACKUP_DISTANCE_M - 1]), 2.0) == 0
    assert f.check(np.array([0.0, 0.0, 11.0 + BACKUP_DISTANCE_M]), 3.0) == FENCE_TYPE_ALT_MAX
    assert f.breach_count == 2 and f.breach_time_s == 1.0  # the time is that of the first, unbroken breach
    assert mavlink_breach_type(f.breaches) == mavlink.FENCE_BREACH_MAXALT


def test_the_circle_around_home_and_the_fence_type_mask():
    f = fence(FENCE_RADIUS=4.0, FENCE_TYPE=float(FENCE_TYPE_CIRCLE))
    assert f.check(np.array([0.0, 4.5, 3.0]), 1.0) == FENCE_TYPE_CIRCLE  # the polygon is not configured
    assert mavlink_breach_type(f.breaches) == mavlink.FENCE_BREACH_BOUNDARY


def test_a_disabled_fence_checks_nothing_and_disabling_clears_the_breach():
    f = fence()
    f.check(np.array([0.0, 6.0, 3.0]), 1.0)
    f.enable(False)
    assert f.breaches == 0 and f.check(np.array([0.0, 60.0, 300.0]), 2.0) == 0
    idle = Fence(dict(FENCE_PARAMS))  # ArduPilot's default FENCE_ENABLE is 0
    idle.set_polygons((SQUARE,))
    assert not idle.enabled and idle.check(np.array([0.0, 6.0, 3.0]), 1.0) == 0


def test_no_polygon_uploaded_is_no_polygon_fence():
    f = Fence({**FENCE_PARAMS, "FENCE_ENABLE": 1.0})
    assert f.present() == FENCE_TYPE_ALT_MAX | FENCE_TYPE_CIRCLE
    assert f.check(np.array([50.0, 50.0, 3.0]), 1.0) == 0


@pytest.mark.parametrize("action, expected", [(0, ()), (1, ("RTL", "LAND")), (2, ("LAND",)),
                                              (3, ("SMART_RTL", "RTL", "LAND")), (4, ("BRAKE", "LAND")),
                                              (5, ("SMART_RTL", "LAND"))])
def test_arducopter_response_per_fence_action(action, expected):
    assert copter_response(action, 3.0, landed=False) == expected


def test_far_outside_it_lands_and_on_the_ground_it_disarms():
    assert copter_response(1, 101.0, landed=False) == ("LAND",)
    assert copter_response(1, 3.0, landed=True) == ("DISARM",)
    assert copter_response(0, 3.0, landed=True) == ()


def test_fence_names_as_arducopter_words_them():
    assert fence_names(FENCE_TYPE_POLYGON) == "Polygon fence"
    assert fence_names(FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON) == "Max Alt and Polygon fences"
    assert fence_names(7) == "Max Alt, Circle and Polygon fences"


def test_polygons_from_the_uploaded_items():
    params = SimVehicleParams()
    items = fence_items(params, [(-3.0, -3.0), (15.0, -3.0), (15.0, 5.0), (-3.0, 5.0)])
    ap = Autopilot(params, np.random.default_rng(0))
    (poly,) = polygons_from_items(tuple(items), lambda lat, lon: ap.geodetic_to_enu(lat, lon, 0.0))
    assert poly.inclusion and poly.vertices_en_m == pytest.approx(np.array([[-3, -3], [15, -3], [15, 5], [-3, 5]]),
                                                                   abs=0.01)
    with pytest.raises(ValueError, match="fence item 0"):
        polygons_from_items(tuple(items[:3]), lambda lat, lon: np.zeros(3))

