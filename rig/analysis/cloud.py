"""Reading a reconstruction's outputs for analysis: points.ply, cameras.json, report.json and the
stack manifest the reconstruction came from.

A reconstruction from a stack with pose tags is in the robot's world frame (metres, z up,
ARCHITECTURE.md): its `scale` is "metric". A photo folder without priors is reconstructed in an
arbitrary gauge (rotation, translation and scale fixed by the first image pair), so its `scale`
is "arbitrary" and every length it yields is unitless.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from plyfile import PlyData

from rig.analysis.errors import AnalysisError
from rig.core.jsonfile import read_json_object
from rig.core.arrays import check_array

logger = logging.getLogger(__name__)

Scale = Literal["metric", "arbitrary"]


@dataclass(frozen=True, slots=True)
class Cloud:
    """A coloured point cloud. points: (N, 3) float64 in the reconstruction's frame (world metres
    when metric); colors_rgb: (N, 3) uint8 (red, green, blue)."""

    points: np.ndarray
    colors_rgb: np.ndarray

    def __post_init__(self) -> None:
        check_array("points", self.points, (None, 3), np.float64)
        check_array("colors_rgb", self.colors_rgb, (self.points.shape[0], 3), np.uint8)

    @property
    def size(self) -> int:
        return int(self.points.shape[0])

    def subset(self, mask_or_index: np.ndarray) -> "Cloud":
        return Cloud(self.points[mask_or_index], self.colors_rgb[mask_or_index])


@dataclass(frozen=True, slots=True)
class PlantSite:
    """A plant of the bed as the stack's rig section lists it: id and base position (world, m)."""

    id: str
    xyz_m: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Reconstruction:
    """What the analysis reads from one reconstruction directory.

    camera_centres: (C, 3) float64 centres of the registered cameras (same frame as the cloud).
    scale: "metric" (pose priors: world metres) or "arbitrary" (unitless).
    plant_id / plant_xyz_m / stack_id / created_utc: from the stack manifest (None for a photo
    folder or a stack that cannot be read). bed: every plant of the rig the stack was taken on;
    bed_name: that rig's name. image_names: the registered cameras' image names (every camera's
    when none is registered), from cameras.json.
    num_views / num_registered: from report.json (None when it is missing).
    """

    recon_dir: Path
    cloud: Cloud
    camera_centres: np.ndarray
    scale: Scale
    source: str | None = None
    plant_id: str | None = None
    plant_xyz_m: tuple[float, float, float] | None = None
    stack_id: str | None = None
    created_utc: str | None = None
    bed: tuple[PlantSite, ...] = ()
    num_views: int | None = None
    num_registered: int | None = None
    problems: tuple[str, ...] = field(default=())
    bed_name: str | None = None
    image_names: tuple[str, ...] = ()

    @property
    def unit(self) -> str:
        """Length unit of the cloud's coordinates."""
        return "m" if self.scale == "metric" else "unitless"


def read_ply_cloud(path: str | Path) -> Cloud:
    """The vertices of a PLY file (x, y, z and, when present, red, green, blue; grey without)."""
    path = Path(path)
    try:
        ply = PlyData.read(str(path))
    except FileNotFoundError:
        raise AnalysisError(f"{path}: no such point cloud") from None
    except Exception as exc:  # plyfile raises several kinds (PlyParseError, ValueError, struct.error)
        raise AnalysisError(f"{path}: not a readable PLY file: {exc}") from None
    if "vertex" not in [e.name for e in ply.elements]:
        raise AnalysisError(f"{path}: PLY has no 'vertex' element")
    v = ply["vertex"].data
    names = v.dtype.names or ()
    missing = [k for k in ("x", "y", "z") if k not in names]
    if missing:
        raise AnalysisError(f"{path}: vertex element lacks {', '.join(missing)}")
    points = np.stack([np.asarray(v[k], dtype=np.float64) for k in "xyz"], axis=1).reshape(-1, 3)
    if all(k in names for k in ("red", "green", "blue")):
        colors = np.stack([np.asarray(v[k]) for k in ("red", "green", "blue")], axis=1).reshape(-1, 3)
        colors = np.clip(colors, 0, 255).astype(np.uint8)
    else:
        colors = np.full(points.shape, 128, np.uint8)
    finite = np.all(np.isfinite(points), axis=1)
    if not np.all(finite):
        logger.warning("%s: dropped %d non-finite vertices", path, int((~finite).sum()))
    return Cloud(np.ascontiguousarray(points[finite]), np.ascontiguousarray(colors[finite]))


def _read_json(path: Path) -> dict | None:
    return read_json_object(path, "the file", AnalysisError) if path.is_file() else None


def _camera_centres(cameras: dict | None, path: Path) -> np.ndarray:
    centres = []
    for k, cam in enumerate((cameras or {}).get("cameras", [])):
        T = cam.get("world_T_cam") if isinstance(cam, dict) else None
        if T is None:
            continue
        arr = np.asarray(T, dtype=np.float64)
        if arr.shape != (4, 4):
            raise AnalysisError(f"{path}: cameras[{k}].world_T_cam must be 4x4, got shape {arr.shape}")
        centres.append(arr[:3, 3])
    return np.array(centres, dtype=np.float64).reshape(-1, 3)


def _image_names(cameras: dict | None) -> tuple[str, ...]:
    cams = [c for c in (cameras or {}).get("cameras", []) if isinstance(c, dict) and "name" in c]
    return tuple(str(c["name"]) for c in cams if c.get("registered")) or tuple(str(c["name"]) for c in cams)


def _bed(rig: dict) -> tuple[PlantSite, ...]:
    plants = rig.get("plants") or []
    out = []
    for p in plants:
        try:
            out.append(PlantSite(str(p["id"]), tuple(float(v) for v in p["xyz_m"])))  # type: ignore[arg-type]
        except (KeyError, TypeError, ValueError):
            continue
    return tuple(out)


def load_reconstruction(recon_dir: str | Path) -> Reconstruction:
    """Read `recon_dir` (the output folder of `rig reconstruct`). A missing points.ply is a failed
    reconstruction: it loads as an empty cloud with the problem recorded, so callers report it."""
    recon_dir = Path(recon_dir)
    if not recon_dir.is_dir():
        raise AnalysisError(f"{recon_dir}: not a reconstruction directory")
    problems: list[str] = []
    ply = recon_dir / "points.ply"
    if ply.is_file():
        cloud = read_ply_cloud(ply)
    else:
        problems.append(f"no points.ply in {recon_dir} (the reconstruction failed or did not finish)")
        cloud = Cloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    cameras_path = recon_dir / "cameras.json"
    cameras = _read_json(cameras_path)
    centres = _camera_centres(cameras, cameras_path)
    report = _read_json(recon_dir / "report.json") or {}
    inp = report.get("input") or {}
    if not isinstance(inp, dict):
        raise AnalysisError(f"{recon_dir / 'report.json'}: input must be an object, got {inp!r:.60}")
    source = inp.get("source") if isinstance(inp.get("source"), str) else None
    priors = bool(inp.get("priors", False))
    manifest = None
    if source and inp.get("kind") == "stack":
        try:
            manifest = _read_json(Path(source) / "manifest.json")
        except AnalysisError as exc:
            problems.append(str(exc))
    if manifest is None and (recon_dir.parent / "manifest.json").is_file():  # STACK/reconstruction
        manifest = _read_json(recon_dir.parent / "manifest.json")
    if not report:
        problems.append(f"no report.json in {recon_dir}: whether the frame is metric is unknown, lengths are unitless")
    manifest = manifest or {}
    rig = manifest.get("rig") if isinstance(manifest.get("rig"), dict) else {}
    xyz = manifest.get("plant_xyz_m")
    registration = report.get("registration") or {}
    return Reconstruction(
        recon_dir, cloud, centres, "metric" if priors else "arbitrary", source,
        manifest.get("plant_id"), tuple(float(v) for v in xyz) if xyz is not None else None,  # type: ignore[arg-type]
        manifest.get("stack_id"), manifest.get("created_utc"), _bed(rig),
        inp.get("num_views"), registration.get("num_registered"), tuple(problems),
        rig.get("name"), _image_names(cameras))
