"""The analysis's YAML settings, loaded with `rig.core.configio` (errors name file, key and line):
grass colour profiles per species (profiles/grass.yaml) and growth bands per bed
(profiles/growth.yaml). Both ship with the package; users may pass their own files."""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

from rig.core.configio import build, load_yaml, load_yaml_text
from rig.core.errors import ConfigError


@dataclass(frozen=True, slots=True)
class RgbFilter:
    """The paper's filter: a point is properly cut when its colour lies within a range of
    `reference` (RAL 6010 = (72, 111, 56) in the paper).

    space "chromaticity" (default): compared with the brightness divided out, |r - r_ref| and
    |g - g_ref| within `chromaticity_tolerance` (r = R / (R + G + B), g = G / (R + G + B)), so
    sun, shade and the dark sides of blades keep their verdict. space "rgb": the paper's literal
    box, |R - R_ref|, |G - G_ref|, |B - B_ref| within `tolerance` (0..255 levels).
    """

    reference: tuple[int, int, int] = (72, 111, 56)
    space: Literal["chromaticity", "rgb"] = "chromaticity"
    chromaticity_tolerance: tuple[float, float] = (0.03, 0.03)
    tolerance: tuple[int, int, int] = (30, 30, 30)

    def __post_init__(self) -> None:
        if any(not 0 <= v <= 255 for v in self.reference + self.tolerance):
            raise ValueError(f"rgb reference and tolerance must be in 0..255, got {self.reference}, {self.tolerance}")
        if sum(self.reference) == 0:
            raise ValueError("rgb reference (0, 0, 0) has no chromaticity")
        if any(not 0 < v < 1 for v in self.chromaticity_tolerance):
            raise ValueError(f"chromaticity_tolerance must be two numbers in (0, 1), got {list(self.chromaticity_tolerance)}")


def _band(name: str, band: tuple[float, float], lo: float, hi: float) -> None:
    if not lo <= band[0] <= band[1] <= hi:
        raise ValueError(f"{name} must be [low, high] with {lo} <= low <= high <= {hi}, got {list(band)}")


@dataclass(frozen=True, slots=True)
class HsvFilter:
    """Properly cut when hue (deg), saturation and value (0-1) lie in their bands."""

    hue_deg: tuple[float, float] = (80.0, 128.0)
    saturation: tuple[float, float] = (0.30, 0.85)
    value: tuple[float, float] = (0.12, 0.95)

    def __post_init__(self) -> None:
        _band("hue_deg", self.hue_deg, 0.0, 360.0)
        _band("saturation", self.saturation, 0.0, 1.0)
        _band("value", self.value, 0.0, 1.0)


@dataclass(frozen=True, slots=True)
class GrassProfile:
    """A species' colour profile (see profiles/grass.yaml)."""

    description: str = ""
    vegetation_exg_min: float = 0.05
    rgb: RgbFilter = field(default_factory=RgbFilter)
    hsv: HsvFilter = field(default_factory=HsvFilter)

    def __post_init__(self) -> None:
        # ExG = 2g - r - b = 3g - 1 on chromaticity lies in [-1, 2]: at 2 or above no point is
        # vegetation but the cut ones, and every share would read 100 %
        if not -1.0 <= self.vegetation_exg_min < 2.0:
            raise ValueError(f"vegetation_exg_min must be in [-1, 2) (excess green 2g - r - b lies in [-1, 2]), "
                             f"got {self.vegetation_exg_min}")


@dataclass(frozen=True, slots=True)
class GrassProfiles:
    profiles: dict[str, GrassProfile]


@dataclass(frozen=True, slots=True)
class RateBand:
    """Relative growth rate band of one metric, fraction per day."""

    min_rate_per_day: float | None = None
    max_rate_per_day: float | None = None

    def __post_init__(self) -> None:
        if None not in (self.min_rate_per_day, self.max_rate_per_day) and self.min_rate_per_day > self.max_rate_per_day:
            raise ValueError(f"min_rate_per_day {self.min_rate_per_day} > max_rate_per_day {self.max_rate_per_day}")


METRIC_NAMES = ("height", "projected_area", "hull_volume", "voxel_volume", "canopy_diameter")


@dataclass(frozen=True, slots=True)
class BedBand:
    """The growth band of one bed (see profiles/growth.yaml)."""

    window_nights: int = 3
    bed_tolerance: float | None = 0.35
    metrics: dict[str, RateBand] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.window_nights < 2:
            raise ValueError(f"window_nights must be >= 2, got {self.window_nights}")
        unknown = sorted(set(self.metrics) - set(METRIC_NAMES))
        if unknown:
            raise ValueError(f"unknown metrics {unknown} (known: {', '.join(METRIC_NAMES)})")
        if self.bed_tolerance is not None and not 0 < self.bed_tolerance < 1:
            raise ValueError(f"bed_tolerance must be in (0, 1), got {self.bed_tolerance}")


@dataclass(frozen=True, slots=True)
class GrowthBands:
    beds: dict[str, BedBand]
    night_starts_utc_hour: int = 12

    def __post_init__(self) -> None:
        if "default" not in self.beds:
            raise ValueError("beds must have a 'default' entry")
        if not 0 <= self.night_starts_utc_hour <= 23:
            raise ValueError(f"night_starts_utc_hour must be in 0..23, got {self.night_starts_utc_hour}")

    def for_bed(self, bed: str | None) -> BedBand:
        return self.beds.get(bed or "default", self.beds["default"])


def _load(cls: type, path: str | Path | None, shipped: str):
    if path is None:
        text = resources.files("rig.analysis.profiles").joinpath(shipped).read_text(encoding="utf-8")
        source = f"<shipped rig/analysis/profiles/{shipped}>"
        return build(cls, load_yaml_text(text, source), source)
    return build(cls, load_yaml(path), str(path))


def load_grass_profiles(path: str | Path | None = None) -> GrassProfiles:
    """Grass profiles from `path` (None: the shipped profiles/grass.yaml)."""
    return _load(GrassProfiles, path, "grass.yaml")


def grass_profile(name: str | None = None, path: str | Path | None = None) -> tuple[str, GrassProfile]:
    """(name, profile): `name` from the profiles file (None: "default", else the first one)."""
    profiles = load_grass_profiles(path).profiles
    if not profiles:
        raise ConfigError(f"{path or 'profiles/grass.yaml'}: no profiles defined")
    if name is None:
        name = "default" if "default" in profiles else next(iter(profiles))
    if name not in profiles:
        raise ConfigError(f"{path or '<shipped profiles/grass.yaml>'}: no grass profile {name!r} "
                          f"(profiles: {', '.join(profiles)})")
    return name, profiles[name]


def load_growth_bands(path: str | Path | None = None) -> GrowthBands:
    """Growth bands from `path` (None: the shipped profiles/growth.yaml)."""
    return _load(GrowthBands, path, "growth.yaml")
