"""The rig file: one YAML document describing a whole rig (cable robot, arm, camera, backends,
the plants of the bed). `load_rig_config(path)` validates it into frozen dataclasses; every error
names the file, the key and the line. `default_rig_config()` is the simulated rig shipped with
the package (rig/devices/presets/sim_rig.yaml), used when no file is given.

Each section is its own dataclass so that every device, model and plan is built from the section it
uses (`cable`, `arm`, `camera`, `capture`, `sim`, `plants`); only the entry points take the whole file.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from rig.core.camera import Intrinsics
from rig.core.configio import build, load_yaml, load_yaml_text
from rig.core.errors import ConfigError
from rig.core.ids import check_id
from rig.devices.cable.kinematics import CableRobotGeometry, within_anchor_footprint

Vec3 = tuple[float, float, float]


MIN_SEGMENT_M = 0.001  # a straight move's segments: 1 mm at the finest
MAX_SEGMENT_M = 1.0  # and 1 m at the coarsest (the cable lengths are not linear in between)

@dataclass(frozen=True, slots=True)
class Backend:
    """Which implementation drives a device. `sim`: the simulated device (speaking the real
    protocol on a pty); `real`: hardware on `port` (a serial device path, or a camera index/path
    for the camera)."""

    kind: Literal["sim", "real"] = "sim"
    port: str | None = None
    baudrate: int = 115200
    timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if self.kind == "real" and not self.port:
            raise ValueError("backend kind 'real' needs a 'port'")
        if self.timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s}")


@dataclass(frozen=True, slots=True)
class WinchFirmware:
    """The `cable.firmware` block: what the winch controller's grbl settings are (the simulator
    emulates exactly these; the driver reads the homed origin, `$27` and the soft limits back).

    accel_mm_s2 ($120..) sets how far the winches run on after a feed hold (v^2 / 2a of cable);
    force_set_origin: the firmware was built with HOMING_FORCE_SET_ORIGIN (homed MPos 0 instead
    of minus the pull-off); soft_limits ($20) needs homing; max_travel_mm ($130..) is the window
    [-max_travel, 0] each axis may reach with soft limits on.
    """

    max_rate_mm_min: float = 12000.0
    accel_mm_s2: float = 200.0
    max_travel_mm: float = 2000.0
    homing_pulloff_mm: float = 1.0
    force_set_origin: bool = False
    soft_limits: bool = False

    def __post_init__(self) -> None:
        for name in ("max_rate_mm_min", "accel_mm_s2", "max_travel_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.homing_pulloff_mm < 0:
            raise ValueError(f"homing_pulloff_mm must be >= 0, got {self.homing_pulloff_mm}")

    def stopping_distance_m(self, cable_speed_m_s: float) -> float:
        """Cable run on (m) while a feed hold decelerates a winch from `cable_speed_m_s`."""
        v_mm_s = cable_speed_m_s * 1000.0
        return v_mm_s * v_mm_s / (2.0 * self.accel_mm_s2) / 1000.0


@dataclass(frozen=True, slots=True)
class BodyConfig:
    """The base as a rigid body (the `cable.body` block): where its mass sits, so the statics
    can compute the tilt it settles at.

    com_xyz_m: centre of mass of the suspended mass except the arm's moving part, base frame (m).
    arm_mass_kg: the part of `base_mass_kg` that moves with the arm, at the camera's position.
    max_tilt_deg: the workspace check refuses positions where the base would tilt more.
    com_sigma_m: how well com_xyz_m is known, per axis (m): the pose tags' prior sigmas include
        the tilt and position error this uncertainty gives through the statics (a centre of mass
        measured by hand is known to a few cm; `rig calibrate robot` fits it).
    """

    com_xyz_m: Vec3 = (0.0, 0.0, -0.15)
    arm_mass_kg: float = 0.0
    max_tilt_deg: float = 20.0
    com_sigma_m: float = 0.02

    def __post_init__(self) -> None:
        if self.arm_mass_kg < 0:
            raise ValueError(f"arm_mass_kg must be >= 0, got {self.arm_mass_kg}")
        if not 0 < self.max_tilt_deg < 90:
            raise ValueError(f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg}")
        if not (np.isfinite(self.com_sigma_m) and 0 <= self.com_sigma_m < 0.5):
            raise ValueError(f"com_sigma_m must be in [0, 0.5) m, got {self.com_sigma_m}")


@dataclass(frozen=True, slots=True)
class CableConfig:
    """Cable-suspended base.

    anchors_m: 4 pulley exit points in the world frame (m), winch order X, Y, Z, A.
    attachments_m: 4 cable attachment points on the base, in the base frame (m), same order.
    """

    anchors_m: tuple[Vec3, Vec3, Vec3, Vec3]
    attachments_m: tuple[Vec3, Vec3, Vec3, Vec3]
    drum_radius_m: float = 0.02  # winch drum radius
    counts_per_m: float = 80000.0  # encoder/step counts per metre of cable (grbl $100.. = this / 1000)
    base_mass_kg: float = 2.0  # base + arm + camera, for the static tension model
    min_tension_n: float = 2.0  # every cable must keep at least this tension
    max_tension_n: float = 150.0
    margin_m: float = 0.05  # keep-out margin inside the anchors' footprint and below them
    max_speed_m_s: float = 0.10
    max_accel_m_s2: float = 0.20
    segment_m: float = 0.02  # straight-line moves are split into segments of at most this length
    home_xyz_m: Vec3 = (1.2, 0.7, 0.6)  # base position in its parking fixture, where homing is done
    move_timeout_s: float = 60.0
    fk_residual_tol_m: float = 0.005  # measured cable lengths that disagree more than this are a fault (slipped cable)
    backend: Backend = field(default_factory=Backend)
    firmware: WinchFirmware = field(default_factory=WinchFirmware)
    body: BodyConfig = field(default_factory=BodyConfig)  # rigid-body statics (tilt)
    drum_scale: float = 1.0  # cable really paid out per controller mm (the drums' true radius; `rig calibrate robot`)

    def __post_init__(self) -> None:
        # A cable's speed never exceeds the base's (|dL/dx| <= 1): a feed hold at full speed stops
        # the base within the stopping distance, which must stay inside the keep-out margin.
        stop_m = self.firmware.stopping_distance_m(self.max_speed_m_s)
        if stop_m > self.margin_m:
            raise ValueError(
                f"firmware.accel_mm_s2 {self.firmware.accel_mm_s2:g}: a feed hold at max_speed_m_s "
                f"{self.max_speed_m_s:g} runs on {stop_m * 1000:.1f} mm, more than margin_m {self.margin_m:g} m"
            )
        if not 0.5 < self.drum_scale < 2.0:
            raise ValueError(f"drum_scale must be in (0.5, 2), got {self.drum_scale}")
        for name in ("drum_radius_m", "counts_per_m", "base_mass_kg", "max_speed_m_s", "max_accel_m_s2", "segment_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not MIN_SEGMENT_M <= self.segment_m <= MAX_SEGMENT_M:  # a finer one floods the planner with lines
            raise ValueError(f"segment_m must be in [{MIN_SEGMENT_M:g}, {MAX_SEGMENT_M:g}] m, got {self.segment_m:g}")
        if self.body.arm_mass_kg >= self.base_mass_kg:
            raise ValueError(f"body.arm_mass_kg {self.body.arm_mass_kg} must be below base_mass_kg {self.base_mass_kg}")
        if not 0 <= self.min_tension_n < self.max_tension_n:
            raise ValueError(f"need 0 <= min_tension_n < max_tension_n, got {self.min_tension_n}, {self.max_tension_n}")
        geometry = cable_geometry(self)  # its own checks: the anchors' footprint, the margin, the tilt
        if not within_anchor_footprint(geometry, np.array(self.home_xyz_m)):
            raise ValueError(f"home_xyz_m {list(self.home_xyz_m)} is outside the anchors' footprint: the base could "
                             "not be parked there with every cable taut")


def cable_geometry(cable: CableConfig) -> CableRobotGeometry:
    """The cable robot's geometry and static limits from its rig-file section."""
    return CableRobotGeometry(
        anchors_m=np.array(cable.anchors_m, dtype=np.float64),
        attachments_m=np.array(cable.attachments_m, dtype=np.float64),
        base_mass_kg=cable.base_mass_kg,
        min_tension_n=cable.min_tension_n,
        max_tension_n=cable.max_tension_n,
        margin_m=cable.margin_m,
        com_m=np.array(cable.body.com_xyz_m, dtype=np.float64),
        max_tilt_deg=cable.body.max_tilt_deg,
    )


@dataclass(frozen=True, slots=True)
class JointConfig:
    """One arm joint: Dynamixel id, rotation axis in the parent frame, offset from the parent
    frame (m, applied before the rotation) and limits (deg)."""

    name: str
    id: int
    axis: Vec3
    origin_xyz_m: Vec3
    limits_deg: tuple[float, float]

    def __post_init__(self) -> None:
        if not 0 <= self.id <= 252:
            raise ValueError(f"joint {self.name!r}: Dynamixel id {self.id} outside 0..252")
        n = math.sqrt(sum(a * a for a in self.axis))
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"joint {self.name!r}: axis {list(self.axis)} must be a unit vector")
        if not self.limits_deg[0] < self.limits_deg[1]:
            raise ValueError(f"joint {self.name!r}: limits_deg {list(self.limits_deg)} must be [min, max] with min < max")


@dataclass(frozen=True, slots=True)
class ArmConfig:
    """Dynamixel X-series arm (Protocol 2.0). camera_xyz_m / camera_rpy_deg: camera mount on the
    last link (see rig.devices.arm.kinematics)."""

    joints: tuple[JointConfig, ...]
    camera_xyz_m: Vec3 = (0.0, 0.0, 0.0)
    camera_rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    profile_velocity_deg_s: float = 60.0
    profile_acceleration_deg_s2: float = 240.0
    move_timeout_s: float = 10.0
    backend: Backend = field(default_factory=lambda: Backend(baudrate=1_000_000, timeout_s=0.1))

    def __post_init__(self) -> None:
        if not self.joints:
            raise ValueError("joints: the arm needs at least one joint")
        ids = [j.id for j in self.joints]
        if len(set(ids)) != len(ids):
            raise ValueError(f"joints: Dynamixel ids must be unique, got {ids}")


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Camera. Intrinsics come from `intrinsics_file` (written by `rig calibrate`, relative
    paths are relative to the rig file) or inline `K` and `dist`."""

    width_px: int = 640
    height_px: int = 480
    K: tuple[Vec3, Vec3, Vec3] | None = None
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    intrinsics_file: str | None = None
    lock_exposure: bool = True
    lock_focus: bool = True
    backend: Backend = field(default_factory=Backend)

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"width_px/height_px must be > 0, got {self.width_px}x{self.height_px}")
        if self.K is None and self.intrinsics_file is None:
            raise ValueError("camera needs either 'K' or 'intrinsics_file'")
        if self.K is not None and self.intrinsics_file is not None:
            raise ValueError("camera: give 'K' (and 'dist') or 'intrinsics_file', not both: which one would be used?")
        if self.K is not None:
            (fx, _, cx), (r10, fy, cy), last = self.K
            if not (fx > 0 and fy > 0) or r10 != 0 or tuple(last) != (0.0, 0.0, 1.0):
                raise ValueError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {[list(r) for r in self.K]}")
            if not (0 <= cx <= self.width_px and 0 <= cy <= self.height_px):
                raise ValueError(f"K's principal point ({cx:g}, {cy:g}) px lies outside the {self.width_px}x"
                                 f"{self.height_px} image")


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """An inclinometer on the base (the optional `imu` section): its roll and pitch replace the
    statics' in the pose tags. kind: the protocol ("witmotion": the 0x55 packet stream of WT901 /
    HWT905 sensors, mounted with its axes along the base frame's)."""

    kind: Literal["witmotion"] = "witmotion"
    backend: Backend = field(default_factory=lambda: Backend(baudrate=9600, timeout_s=1.0))


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Simulation settings (used by `sim` backends only)."""

    seed: int = 0
    time_scale: float = 20.0  # simulated seconds per wall second
    cable_encoder_noise_mm: float = 0.0  # std dev added to reported winch positions
    servo_encoder_noise_counts: float = 0.0  # std dev added to reported servo positions
    image_noise_sigma: float = 2.0  # sensor noise, grey levels
    camera_mount_rpy_deg: Vec3 = (0.0, 0.0, 0.0)  # true mount error vs the kinematic model
    camera_mount_xyz_m: Vec3 = (0.0, 0.0, 0.0)
    # The simulator's hidden truth of the base's statics: how far the real centre of mass, anchors
    # and drum radii are from the rig file's, so the pose tags are as wrong as a real calibration's.
    true_com_offset_m: Vec3 = (0.0, 0.0, 0.0)  # added to cable.body.com_xyz_m (base frame)
    true_anchor_offsets_m: tuple[Vec3, Vec3, Vec3, Vec3] = ((0.0, 0.0, 0.0),) * 4  # added to cable.anchors_m
    true_drum_scale: float = 1.0  # cable really paid out per controller mm
    imu_noise_deg: float = 0.02  # std dev of the simulated inclinometer's angles

    def __post_init__(self) -> None:
        if self.time_scale <= 0:
            raise ValueError(f"time_scale must be > 0, got {self.time_scale}")
        if not 0.5 < self.true_drum_scale < 2.0:
            raise ValueError(f"true_drum_scale must be in (0.5, 2), got {self.true_drum_scale}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0 (numpy's generators take no negative seed), got {self.seed}")


@dataclass(frozen=True, slots=True)
class PlantConfig:
    """A plant of the bed: its id and the position of its base (stem at the tray) in the world."""

    id: str
    xyz_m: Vec3

    def __post_init__(self) -> None:
        check_id(self.id, "plant id")  # it names the plant's stack directories


@dataclass(frozen=True, slots=True)
class CaptureSettings:
    """The `capture` section: what the capture engine and the stack writer use."""

    settle_s: float = 0.2  # wait after motion before the shot
    image_format: Literal["png", "jpg"] = "png"
    jpeg_quality: int = 95
    pose_prior_position_m: float = 0.005  # sigmas written into the stack for the reconstruction
    pose_prior_rotation_deg: float = 0.5

    def __post_init__(self) -> None:
        if not self.settle_s >= 0:
            raise ValueError(f"settle_s must be >= 0 s, got {self.settle_s}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be 1..100, got {self.jpeg_quality}")
        if not (self.pose_prior_position_m > 0 and self.pose_prior_rotation_deg > 0):
            raise ValueError(f"pose_prior_position_m and pose_prior_rotation_deg must be > 0, got "
                             f"{self.pose_prior_position_m} and {self.pose_prior_rotation_deg}")


@dataclass(frozen=True, slots=True)
class RigConfig:
    """A whole rig file, one field per section."""

    name: str
    cable: CableConfig
    arm: ArmConfig
    camera: CameraConfig
    plants: tuple[PlantConfig, ...]
    capture: CaptureSettings = field(default_factory=CaptureSettings)
    sim: SimConfig = field(default_factory=SimConfig)
    imu: ImuConfig | None = None  # tilt sensor on the base, when one is fitted
    data_dir: str | None = None  # where stacks go without --out (else $RIG_DATA_DIR, else ~/rig-data)
    source: str = "<built-in>"  # the file this was loaded from (set by the loader)

    def __post_init__(self) -> None:
        if not self.plants:
            raise ValueError("plants: the bed needs at least one plant")
        ids = [p.id for p in self.plants]
        if len(set(ids)) != len(ids):
            raise ValueError(f"plants: ids must be unique, got {ids}")

    def plant(self, plant_id: str) -> PlantConfig:
        """The plant `plant_id`; ConfigError naming the file and the known plants otherwise."""
        for p in self.plants:
            if p.id == plant_id:
                return p
        raise ConfigError(f"{self.source_label}: no plant {plant_id!r} (plants: {', '.join(p.id for p in self.plants)})")

    @property
    def source_label(self) -> str:
        """The rig file as a person reads it in a message (the built-in one by its package path)."""
        if self.source == "<built-in>":
            return "the built-in simulated rig (rig/devices/presets/sim_rig.yaml; give --config FILE for yours)"
        return self.source

    def _key_where(self, section: str, key: str) -> str:
        """`FILE: section.key (line N)` for a key of the rig file (the line re-read from the file)."""
        line = None
        if self.source != "<built-in>":
            try:
                data = load_yaml(self.source)
                line = data[section].lines.get(key)
            except (ConfigError, OSError, KeyError, AttributeError, TypeError):
                line = None
        return f"{self.source_label}: {section}.{key}" + (f" (line {line})" if line else "")

    def select_plants(self, selection: str | None) -> list[PlantConfig]:
        """The plants a `--plant` option names: None = the bed's first plant, "all" = every plant,
        else the plant with that id."""
        if selection is None:
            return [self.plants[0]]
        if selection == "all":
            return list(self.plants)
        return [self.plant(check_id(selection, "plant id", "--plant"))]

    def data_root(self) -> Path:
        """Directory for stacks when no --out is given: $RIG_DATA_DIR, else `data_dir`, else ~/rig-data."""
        env = os.environ.get("RIG_DATA_DIR")
        if env:
            return Path(env).expanduser()
        if self.data_dir:
            return Path(self.data_dir).expanduser()
        return Path.home() / "rig-data"

    def camera_intrinsics(self) -> Intrinsics:
        """The camera's intrinsics (from `camera.intrinsics_file`, relative to the rig file, or inline)."""
        cam = self.camera
        if cam.intrinsics_file is not None:
            from rig.core.intrinsics_file import read_intrinsics_file

            path = Path(cam.intrinsics_file)
            if not path.is_absolute() and self.source not in ("<built-in>",):
                path = Path(self.source).parent / path
            if not path.is_file():
                what = "a folder, not an intrinsics file" if path.is_dir() else "which does not exist"
                raise ConfigError(f"{self._key_where('camera', 'intrinsics_file')}: {cam.intrinsics_file!r} is {path}, "
                                  f"{what}: write it with `rig calibrate ... --out FILE` or fix the path")
            try:
                intr = read_intrinsics_file(path)
            except ConfigError as exc:
                raise ConfigError(f"{self._key_where('camera', 'intrinsics_file')}: {exc}") from None
            if (intr.width_px, intr.height_px) != (cam.width_px, cam.height_px):
                raise ConfigError(
                    f"{path}: intrinsics are for {intr.width_px}x{intr.height_px} but the camera in "
                    f"{self.source_label} is {cam.width_px}x{cam.height_px}"
                )
            return intr
        return Intrinsics(np.array(cam.K, dtype=np.float64), np.array(cam.dist, dtype=np.float64), cam.width_px, cam.height_px)


def rig_config_from_data(data, where: str, source: str) -> RigConfig:
    """Validate parsed rig data (errors name `where`) into a RigConfig whose `source` is `source`
    (the file it came from: relative intrinsics paths resolve against it)."""
    import dataclasses

    return dataclasses.replace(build(RigConfig, data, where), source=source)


def load_rig_config(path: str | Path) -> RigConfig:
    """Load and validate a rig file. Raises rig.core.errors.ConfigError naming file, key and line."""
    data = load_yaml(path)
    if isinstance(data, dict) and "source" in data:
        raise ConfigError(f"{path}: source (line {data.lines.get('source')}): 'source' is set by the loader, remove it")
    return rig_config_from_data(data, str(path), str(path))


def default_rig_config() -> RigConfig:
    """The simulated rig shipped with the package."""
    text = resources.files("rig.devices.presets").joinpath("sim_rig.yaml").read_text(encoding="utf-8")
    return rig_config_from_data(load_yaml_text(text, "rig/presets/sim_rig.yaml"), "<built-in sim_rig.yaml>", "<built-in>")
