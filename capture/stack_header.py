"""The part of a stack manifest its producer supplies (capture/STACK_FORMAT.md), as typed data that
`StackWriter.create` checks before the first byte is written.

A capture of the cable rig gives the camera it shot with (`StackCamera`); an importer of another
tool's scan whose camera is unknown gives none, only `image_size_px`, and may ask the
reconstruction to estimate the camera mount (`estimate_mount_offset`). `extra` carries a
producer's own top-level sections (e.g. a drone stack's geodetic origin).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from capture.errors import StackError

# Manifest keys the writer owns (STACK_FORMAT.md "manifest.json"): a header may not set them.
WRITER_KEYS = frozenset({"format", "version", "created_utc", "updated_utc", "status", "incomplete_reason", "images"})
_HEADER_KEYS = ("stack_id", "plant_id", "plant_xyz_m", "plan", "rig", "camera", "image_size_px", "pose_prior_sigmas",
                "estimate_mount_offset")


def _array(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise StackError(f"{where}: expected a numeric {shape} array, got {value!r}") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise StackError(f"{where}: expected a finite array of shape {shape}, got shape {arr.shape}")
    return arr


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise StackError(f"{where}: expected a positive integer, got {value!r}")
    return int(value)


def check_prior_sigmas(value: Any, where: str) -> tuple[float, float]:
    """(position_m, rotation_deg) of a `pose_prior_sigmas` mapping (the stack's, or one image's);
    StackError naming `where` unless both are finite numbers > 0."""
    if not isinstance(value, Mapping):
        raise StackError(f"{where}: pose_prior_sigmas must be a mapping with position_m and rotation_deg, got {value!r}")
    out = []
    for key in ("position_m", "rotation_deg"):
        v = value.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or not v > 0:
            raise StackError(f"{where}: pose_prior_sigmas.{key} must be > 0, got {v!r}")
        out.append(float(v))
    return out[0], out[1]


@dataclass(frozen=True, slots=True, eq=False)
class StackCamera:
    """The camera a stack was shot with. K: (3, 3) and dist: (5,) [k1, k2, p1, p2, k3] in OpenCV's
    model, pixels; intrinsics_source: "config", "calibration:FILE" or another producer's tag."""

    K: np.ndarray
    dist: np.ndarray
    width_px: int
    height_px: int
    intrinsics_source: str = "config"

    @classmethod
    def from_json(cls, data: Any, where: str) -> StackCamera:
        if not isinstance(data, Mapping):
            raise StackError(f"{where}: expected a mapping with K, dist, width_px, height_px, got {data!r}")
        missing = [k for k in ("K", "dist", "width_px", "height_px") if k not in data]
        if missing:
            raise StackError(f"{where}: missing {', '.join(missing)}")
        return cls(_array(data["K"], (3, 3), f"{where}.K"), _array(data["dist"], (5,), f"{where}.dist"),
                   _positive_int(data["width_px"], f"{where}.width_px"), _positive_int(data["height_px"], f"{where}.height_px"),
                   str(data.get("intrinsics_source", "config")))

    def to_json(self) -> dict:
        return {"width_px": int(self.width_px), "height_px": int(self.height_px), "K": np.asarray(self.K).tolist(),
                "dist": np.asarray(self.dist).tolist(), "intrinsics_source": self.intrinsics_source}


@dataclass(frozen=True, slots=True)
class StackHeader:
    """Producer-supplied manifest fields. plan: {"name", "params", "shots": [one entry per planned
    shot, each with its "index"]} (the stack is complete when every shot has an image); rig: the
    producing rig's configuration (or the importing tool) as plain data; pose_prior_sigmas:
    {"position_m", "rotation_deg"} of the tags; image_size_px: (width, height) of an imported
    stack without a camera section."""

    stack_id: str
    plant_id: str | None
    plan: Mapping[str, Any]
    rig: Mapping[str, Any] | None = None
    camera: StackCamera | None = None
    pose_prior_sigmas: Mapping[str, float] | None = None
    plant_xyz_m: tuple[float, float, float] | None = None
    image_size_px: tuple[int, int] | None = None
    estimate_mount_offset: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        shots = self.plan.get("shots") if isinstance(self.plan, Mapping) else None
        if not isinstance(shots, list) or not all(isinstance(s, Mapping) and "index" in s for s in shots):
            raise StackError(f"stack {self.stack_id!r}: plan.shots must be a list of planned shots, each with an 'index'")
        if self.camera is not None and self.image_size_px is not None:
            raise StackError(f"stack {self.stack_id!r}: image_size_px is for stacks without a camera section (the camera gives the size)")
        if self.pose_prior_sigmas is not None:
            check_prior_sigmas(self.pose_prior_sigmas, f"stack {self.stack_id!r}")
        clash = (set(self.extra) & WRITER_KEYS) | (set(self.extra) & set(_HEADER_KEYS))
        if clash:
            raise StackError(f"stack {self.stack_id!r}: extra sections {sorted(clash)} are fields of the format itself")

    @classmethod
    def from_json(cls, data: Mapping[str, Any], where: str = "stack header") -> StackHeader:
        """A header from plain data (a manifest's producer fields); keys the writer owns are refused."""
        owned = sorted(set(data) & WRITER_KEYS)
        if owned:
            raise StackError(f"{where}: {', '.join(owned)} are written by the stack writer, not the header")
        for key in ("stack_id", "plan"):
            if key not in data:
                raise StackError(f"{where}: missing {key!r}")
        camera = data.get("camera")
        size = data.get("image_size_px")
        if size is not None and not (isinstance(size, Mapping) and {"width_px", "height_px"} <= set(size)):
            raise StackError(f"{where}: image_size_px must be {{width_px, height_px}}, got {size!r}")
        xyz = data.get("plant_xyz_m")
        return cls(
            stack_id=str(data["stack_id"]),
            plant_id=None if data.get("plant_id") is None else str(data["plant_id"]),
            plan=data["plan"],
            rig=data.get("rig"),
            camera=None if camera is None else StackCamera.from_json(camera, f"{where}: camera"),
            pose_prior_sigmas=data.get("pose_prior_sigmas"),
            plant_xyz_m=None if xyz is None else tuple(_array(xyz, (3,), f"{where}: plant_xyz_m").tolist()),
            image_size_px=None if size is None else (_positive_int(size["width_px"], f"{where}: image_size_px.width_px"),
                                                     _positive_int(size["height_px"], f"{where}: image_size_px.height_px")),
            estimate_mount_offset=bool(data.get("estimate_mount_offset", False)),
            extra={k: v for k, v in data.items() if k not in _HEADER_KEYS},
        )

    def to_json(self) -> dict:
        """The manifest fields, in the format's order; optional ones only when set."""
        out: dict[str, Any] = {"stack_id": self.stack_id, "plant_id": self.plant_id}
        if self.plant_xyz_m is not None:
            out["plant_xyz_m"] = [float(v) for v in self.plant_xyz_m]
        out["plan"] = dict(self.plan)
        if self.rig is not None:
            out["rig"] = dict(self.rig)
        if self.camera is not None:
            out["camera"] = self.camera.to_json()
        elif self.image_size_px is not None:
            out["image_size_px"] = {"width_px": self.image_size_px[0], "height_px": self.image_size_px[1]}
        if self.pose_prior_sigmas is not None:
            out["pose_prior_sigmas"] = dict(self.pose_prior_sigmas)
        if self.estimate_mount_offset:
            out["estimate_mount_offset"] = True
        out.update(self.extra)
        return out
