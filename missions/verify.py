"""Compare a downloaded mission with the one meant to be there (pure): item count, then each field
within the tolerance the wire and the autopilots' storage allow (params travel as float32, ArduPilot
keeps altitudes in centimetres, lat/lon are exact int32 1e7 degrees but may round by one unit).

On ArduPilot item 0 is the home position, which the vehicle rewrites: only its command is compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from missions.items import MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_MISSION, MissionItem

PARAM_TOLERANCE_REL = 1e-6
Z_TOLERANCE_M = 0.01
XY_TOLERANCE_E7 = 1


@dataclass(frozen=True, slots=True)
class Mismatch:
    """One field of one item that differs: `seq`, `field`, what was `expected` and what the vehicle has."""

    seq: int
    field: str
    expected: float | int | None
    actual: float | int | None

    def __str__(self) -> str:
        return f"item {self.seq}: {self.field} is {self.actual!r} on the vehicle, expected {self.expected!r}"


@dataclass(frozen=True, slots=True)
class VerifyReport:
    """The outcome of a verify: `n_expected`, `n_actual` items and every mismatch (empty: identical)."""

    n_expected: int
    n_actual: int
    mismatches: tuple[Mismatch, ...]
    home_set_by_vehicle: bool

    @property
    def ok(self) -> bool:
        return not self.mismatches

    def summary(self, limit: int = 10) -> str:
        if self.ok:
            home = " (item 0 is the vehicle's home, command only)" if self.home_set_by_vehicle else ""
            return f"all {self.n_expected} items match{home}"
        lines = [f"{len(self.mismatches)} differences between the mission ({self.n_expected} items) and the "
                 f"vehicle's ({self.n_actual} items):"]
        lines += [f"  {m}" for m in self.mismatches[:limit]]
        if len(self.mismatches) > limit:
            lines.append(f"  ... and {len(self.mismatches) - limit} more")
        return "\n".join(lines)


def _param_close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= PARAM_TOLERANCE_REL * max(1.0, abs(a), abs(b))


def compare_items(expected, actual, home_set_by_vehicle: bool = False) -> VerifyReport:
    """Every difference between `expected` and `actual` (sequences of MissionItem)."""
    out: list[Mismatch] = []
    if len(expected) != len(actual):
        out.append(Mismatch(-1, "item count", len(expected), len(actual)))
    for e, a in zip(expected, actual):
        e: MissionItem
        a: MissionItem
        home = home_set_by_vehicle and e.seq == 0 and e.mission_type == MAV_MISSION_TYPE_MISSION
        fence = e.mission_type == MAV_MISSION_TYPE_FENCE
        names = ("command", "mission_type") if home else ("command", "mission_type") if fence else \
            ("command", "frame", "autocontinue", "mission_type")
        for name in names:
            if getattr(e, name) != getattr(a, name):
                out.append(Mismatch(e.seq, name, getattr(e, name), getattr(a, name)))
        if home:
            continue
        if fence:  # an autopilot keeps a vertex's count and position only (ArduPilot's and PX4's fence downloads)
            if not _param_close(e.param1, a.param1):
                out.append(Mismatch(e.seq, "param1", e.param1, a.param1))
            for name in ("x", "y"):
                if abs(getattr(e, name) - getattr(a, name)) > XY_TOLERANCE_E7:
                    out.append(Mismatch(e.seq, name, getattr(e, name), getattr(a, name)))
            continue
        for name in ("param1", "param2", "param3", "param4"):
            if not _param_close(getattr(e, name), getattr(a, name)):
                out.append(Mismatch(e.seq, name, getattr(e, name), getattr(a, name)))
        for name in ("x", "y"):
            if abs(getattr(e, name) - getattr(a, name)) > XY_TOLERANCE_E7:
                out.append(Mismatch(e.seq, name, getattr(e, name), getattr(a, name)))
        if not abs(e.z - a.z) <= Z_TOLERANCE_M:
            out.append(Mismatch(e.seq, "z", e.z, a.z))
    return VerifyReport(len(expected), len(actual), tuple(out), home_set_by_vehicle)
