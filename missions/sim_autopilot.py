"""The simulated vehicle's flight: arming, modes, mission execution with straight-line kinematics at
the commanded speed, and the camera fired every trigger distance (pure; no sockets, no wall clock).

The model keeps its own hidden truth, which the ground side never sees: a GPS bias and noise, and a
shutter latency between the trigger (where CAMERA_FEEDBACK reports the vehicle's estimate) and the
exposure (where the photo is really taken). `shots` records the true camera pose of every exposure.

The geofence (`sim_fence`, when the vehicle has one) is checked at 25 Hz against the vehicle's own
position estimate (truth plus its GPS bias), also while disarmed, and a new breach is answered as
ArduCopter answers it (RTL, LAND, BRAKE; SmartRTL is not modelled, so its fall-backs are taken).
`sim_gust` blows the vehicle off its track: a wind it cannot hold against, for a while.

Frames: `position_enu_m` is east-north-up metres from the true home; yaw is the compass heading
(degrees clockwise from north); the camera looks straight down, image top towards the heading.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from missions.geotag import nadir_world_T_cam
from missions.items import (MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_DO_SET_CAM_TRIGG_DIST, MAV_CMD_NAV_LAND,
                            MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT, MissionItem)
from missions.sim_fence import CHECK_PERIOD_S, Fence, copter_response, fence_names

logger = logging.getLogger(__name__)

NAV_COMMANDS = {MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH}
MODE_GUIDED, MODE_AUTO, MODE_RTL, MODE_LAND, MODE_BRAKE = 4, 3, 6, 9, 17  # ArduCopter custom modes
SEVERITY_CRITICAL, SEVERITY_NOTICE = 2, 5  # MAV_SEVERITY of the STATUSTEXTs it sends


@dataclass(frozen=True, slots=True)
class SimVehicleParams:
    """The simulated vehicle's physical truth (hidden from the ground side).

    home_*: where it stands at power-on. gps_bias_enu_m: (3,) constant error of its position estimate;
    gps_noise_m: (3,) std of the per-fix noise; shutter_latency_s: trigger to exposure.
    reported_accuracy_m: (horizontal, vertical) accuracy it claims in GPS_RAW_INT.
    """

    home_lat_deg: float = 1.3483
    home_lon_deg: float = 103.6831
    home_alt_msl_m: float = 15.0
    gps_bias_enu_m: tuple[float, float, float] = (0.021, -0.013, 0.017)
    gps_noise_m: tuple[float, float, float] = (0.007, 0.007, 0.011)
    shutter_latency_s: float = 0.03
    reported_accuracy_m: tuple[float, float] = (0.02, 0.03)
    climb_rate_m_s: float = 1.0
    default_speed_m_s: float = 2.0
    camera_clock_offset_s: float = 0.37


@dataclass(frozen=True, slots=True)
class Trigger:
    """A camera trigger: image index, sim time, the vehicle's estimate (lat, lon, alt MSL, alt rel)
    and heading; what CAMERA_FEEDBACK reports."""

    img_idx: int
    time_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_rel_m: float
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class ShotTruth:
    """The true exposure of image `img_idx`: time (sim s), world_T_cam (4, 4) ENU at the true home."""

    img_idx: int
    time_s: float
    world_T_cam: np.ndarray

    @property
    def position_enu_m(self) -> np.ndarray:
        return self.world_T_cam[:3, 3]


@dataclass
class _Pending:
    trigger: Trigger
    exposure_s: float


@dataclass
class Autopilot:
    """Flight state and mission execution. Call `step(dt_s)`; read and clear `events`."""

    params: SimVehicleParams
    rng: np.random.Generator
    position_enu_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_deg: float = 0.0
    time_s: float = 0.0
    armed: bool = False
    mode: int = MODE_GUIDED
    mission: tuple[MissionItem, ...] = ()
    current_seq: int = 0
    mission_complete: bool = False
    speed_m_s: float = 0.0
    trigger_distance_m: float = 0.0
    shots: list[ShotTruth] = field(default_factory=list)
    triggers: list[Trigger] = field(default_factory=list)
    # ("reached", seq) | ("current", seq) | ("trigger", Trigger) | ("exposure", ShotTruth) | ("landed",)
    # | ("text", severity, text): a STATUSTEXT | ("fence",): a FENCE_STATUS now
    events: list[tuple] = field(default_factory=list)
    fence: Fence | None = None
    _target: np.ndarray | None = None
    _target_after_climb: np.ndarray | None = None
    _landing: bool = False
    _since_trigger_m: float = 0.0
    _pending: list[_Pending] = field(default_factory=list)
    _next_fence_check_s: float = 0.0
    _gust_en_m_s: np.ndarray = field(default_factory=lambda: np.zeros(2))
    _gust_until_s: float = 0.0

    def __post_init__(self) -> None:
        self.speed_m_s = self.params.default_speed_m_s

    @property
    def in_air(self) -> bool:
        return self.position_enu_m[2] > 0.01

    # -- geodesy ---------------------------------------------------------------------------------
    def enu_to_geodetic(self, enu_m) -> tuple[float, float, float]:
        p = self.params
        lat, lon, alt = pymap3d.enu2geodetic(enu_m[0], enu_m[1], enu_m[2], p.home_lat_deg, p.home_lon_deg,
                                             p.home_alt_msl_m)
        return float(lat), float(lon), float(alt)

    def geodetic_to_enu(self, lat_deg: float, lon_deg: float, alt_rel_m: float) -> np.ndarray:
        p = self.params
        e, n, _ = pymap3d.geodetic2enu(lat_deg, lon_deg, p.home_alt_msl_m, p.home_lat_deg, p.home_lon_deg,
                                       p.home_alt_msl_m)
        return np.array([float(e), float(n), alt_rel_m])

    def estimate_enu_m(self) -> np.ndarray:
        """The vehicle's own position estimate: truth plus its GPS bias and a fresh noise draw."""
        noise = self.rng.normal(0.0, self.params.gps_noise_m)
        return self.position_enu_m + np.asarray(self.params.gps_bias_enu_m) + noise

    def filtered_estimate_enu_m(self) -> np.ndarray:
        """The estimate the flight controller navigates and fences by: truth plus the GPS bias
        (its filter smooths the per-fix noise away)."""
        return self.position_enu_m + np.asarray(self.params.gps_bias_enu_m)

    # -- commands --------------------------------------------------------------------------------
    def arm(self, on: bool, force: bool = False) -> bool:
        if not on and self.in_air and not force:
            return False
        if on and not self.armed and self.fence is not None and not force:
            self.fence.check(self.filtered_estimate_enu_m(), self.time_s)
            if self.fence.breaches:  # ArduPilot's pre-arm check of the fence
                why = f"Arm: Vehicle breaching {fence_names(self.fence.breaches)}"
                self.events.append(("text", SEVERITY_CRITICAL, why))
                return False
        self.armed = on
        return True

    def sim_gust(self, velocity_en_m_s, duration_s: float) -> None:
        """Test hook: from now on, for `duration_s` of sim time, a wind the vehicle cannot hold
        against moves it at `velocity_en_m_s` (east, north) on top of its own motion while in the air."""
        self._gust_en_m_s = np.asarray(velocity_en_m_s, np.float64).reshape(2)
        self._gust_until_s = self.time_s + float(duration_s)

    def brake(self) -> None:
        self.mode = MODE_BRAKE
        self._target = None
        self._target_after_climb = None
        self._landing = False

    def start_mission(self, first_seq: int = 0) -> bool:
        if not self.armed or len(self.mission) < 2:
            return False
        self.mode = MODE_AUTO
        self.mission_complete = False
        self._go_to(max(1, first_seq))
        return True

    def return_to_launch(self) -> None:
        self.mode = MODE_RTL
        self._target = np.array([0.0, 0.0, max(self.position_enu_m[2], 1.0)])
        self._landing = False

    def land(self) -> None:
        self.mode = MODE_LAND
        self._target = np.array([self.position_enu_m[0], self.position_enu_m[1], 0.0])
        self._landing = True

    # -- mission execution -----------------------------------------------------------------------
    def _go_to(self, seq: int) -> None:
        """Run DO_ items from `seq` until a NAV item, which becomes the target."""
        while seq < len(self.mission):
            item = self.mission[seq]
            self.current_seq = seq
            self.events.append(("current", seq))
            if item.command in NAV_COMMANDS:
                self._start_nav(item)
                return
            self._do(item)
            seq += 1
        self.mission_complete = True
        self._target = None
        logger.info("sim vehicle: mission complete at t=%.1f s", self.time_s)

    def _start_nav(self, item: MissionItem) -> None:
        self._landing = False
        if item.command == MAV_CMD_NAV_TAKEOFF:
            self._target = np.array([self.position_enu_m[0], self.position_enu_m[1], item.z])
        elif item.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.return_to_launch()  # leaves AUTO: RTL then lands, as the mission's last act
        elif item.command == MAV_CMD_NAV_LAND:
            xy = self.geodetic_to_enu(item.lat_deg, item.lon_deg, 0.0) if item.x or item.y else self.position_enu_m
            self._target = np.array([xy[0], xy[1], 0.0])
            self._landing = True
        else:
            self._target = self.geodetic_to_enu(item.lat_deg, item.lon_deg, item.z)
            if not self.in_air:  # no takeoff item: climb first, as a copter does
                self._target_after_climb = self._target
                self._target = np.array([self.position_enu_m[0], self.position_enu_m[1], item.z])

    def _do(self, item: MissionItem) -> None:
        if item.command == MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
            self.speed_m_s = float(item.param2)
        elif item.command == MAV_CMD_DO_SET_CAM_TRIGG_DIST:
            self.trigger_distance_m = max(0.0, float(item.param1))
            self._since_trigger_m = 0.0
            if self.trigger_distance_m > 0 and item.param3 >= 1:
                self._trigger()

    def _arrived(self) -> None:
        if self._target_after_climb is not None:
            self._target, self._target_after_climb = self._target_after_climb, None
            return
        if self._landing:
            self._target = None
            self._landing = False
            self.armed = False
            self.events.append(("landed",))
            if self.mode == MODE_AUTO:
                self.events.append(("reached", self.current_seq))
                self.mission_complete = True
            return
        if self.mode == MODE_RTL:  # ArduCopter's RTL descends over home in RTL mode, then disarms
            self._target = np.array([self.position_enu_m[0], self.position_enu_m[1], 0.0])
            self._landing = True
            return
        if self.mode == MODE_AUTO:
            self.events.append(("reached", self.current_seq))
            self._go_to(self.current_seq + 1)
            return
        self._target = None

    # -- kinematics ------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance `dt_s` of sim time: move towards the target (and with a gust), trigger and expose
        the camera, check the fence."""
        self._drift(dt_s)
        self._move(dt_s)
        self._check_fence()

    def _drift(self, dt_s: float) -> None:
        blow_s = min(dt_s, self._gust_until_s - self.time_s)
        if blow_s > 0 and self.in_air:
            self.position_enu_m = self.position_enu_m + np.append(self._gust_en_m_s * blow_s, 0.0)

    def _check_fence(self) -> None:
        """ArduCopter's fence check: new breaches are announced (STATUSTEXT, FENCE_STATUS) and, when
        armed, answered per FENCE_ACTION; a cleared breach is announced."""
        fence = self.fence
        if fence is None or self.time_s < self._next_fence_check_s:
            return
        self._next_fence_check_s = self.time_s + CHECK_PERIOD_S
        before = fence.breaches
        new = fence.check(self.filtered_estimate_enu_m(), self.time_s)
        if not new and before and not fence.breaches and self.in_air:
            self.events.append(("text", SEVERITY_NOTICE, "Fence breach cleared"))
        if new:
            self.events.append(("fence",))
        if not new or not self.armed:
            return
        if self.in_air:
            self.events.append(("text", SEVERITY_NOTICE, f"{fence_names(new)} breached"))
        for response in copter_response(fence.action, fence.breach_distance(new), landed=not self.in_air):
            if self._failsafe(response):
                logger.info("sim vehicle: %s breached at t=%.1f s, %s", fence_names(new), self.time_s, response)
                break

    def _failsafe(self, response: str) -> bool:
        """Enter the mode `response` names (or disarm); False for one the sim does not fly."""
        if response == "RTL":
            self.return_to_launch()
        elif response == "LAND":
            self.land()
        elif response == "BRAKE":
            self.brake()
        elif response == "DISARM":
            self.armed = False
        else:
            return False
        return True

    def _move(self, dt_s: float) -> None:
        t_end = self.time_s + dt_s
        while self.time_s < t_end - 1e-12:
            if self._target is None:
                self._expose_until(t_end, self.position_enu_m, self.position_enu_m, self.time_s, t_end)
                self.time_s = t_end
                break
            delta = self._target - self.position_enu_m
            vertical_only = np.hypot(delta[0], delta[1]) < 1e-9
            speed = self.params.climb_rate_m_s if vertical_only else self.speed_m_s
            dist = float(np.linalg.norm(delta))
            if dist < 1e-9:
                self._arrived()
                continue
            if not vertical_only:
                self.yaw_deg = math.degrees(math.atan2(delta[0], delta[1])) % 360.0
            t_arrive = self.time_s + dist / speed
            t1 = min(t_end, t_arrive)
            p0 = self.position_enu_m.copy()
            p1 = self._target.copy() if t1 >= t_arrive else p0 + delta * ((t1 - self.time_s) * speed / dist)
            t1 = self._camera_on_piece(p0, p1, self.time_s, t1)
            self._expose_until(t1, p0, self.position_enu_m, self.time_s, t1)
            self.time_s = t1
            if np.linalg.norm(self._target - self.position_enu_m) < 1e-9:
                self._arrived()

    def _camera_on_piece(self, p0: np.ndarray, p1: np.ndarray, t0: float, t1: float) -> float:
        """Move along p0 -> p1 (times t0 -> t1), stopping at the next trigger point if one falls inside;
        returns the time reached (the position is updated)."""
        horiz = float(np.hypot(*(p1 - p0)[:2]))
        if self.mode != MODE_AUTO or self.trigger_distance_m <= 0 or horiz <= 0:
            self.position_enu_m = p1
            return t1
        need = self.trigger_distance_m - self._since_trigger_m
        if need > horiz + 1e-6:  # a micron: float error must not skip a shot at a transect end
            self._since_trigger_m += horiz
            self.position_enu_m = p1
            return t1
        frac = max(0.0, need) / horiz
        self.position_enu_m = p0 + frac * (p1 - p0)
        t = t0 + frac * (t1 - t0)
        self._since_trigger_m = 0.0
        saved = self.time_s
        self.time_s = t
        self._trigger()
        self.time_s = saved
        return t

    def _trigger(self) -> None:
        est = self.estimate_enu_m()
        lat, lon, alt = self.enu_to_geodetic(est)
        trig = Trigger(len(self.triggers) + 1, self.time_s, lat, lon, alt, float(est[2]), self.yaw_deg)
        self.triggers.append(trig)
        self.events.append(("trigger", trig))
        self._pending.append(_Pending(trig, self.time_s + self.params.shutter_latency_s))

    def _expose_until(self, t_until: float, p0: np.ndarray, p1: np.ndarray, t0: float, t1: float) -> None:
        """Take the pending exposures that fall in [t0, t_until] at the true positions on p0 -> p1."""
        due = [p for p in self._pending if p.exposure_s <= t_until + 1e-12]
        for p in due:
            frac = 0.0 if t1 <= t0 else min(1.0, max(0.0, (p.exposure_s - t0) / (t1 - t0)))
            pos = p0 + frac * (p1 - p0)
            shot = ShotTruth(p.trigger.img_idx, p.exposure_s, nadir_world_T_cam(pos, self.yaw_deg))
            self.shots.append(shot)
            self.events.append(("exposure", shot))
            self._pending.remove(p)
