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
from rig.core.jsonfile import is_one_of, read_json_object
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


COLOUR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"), ("r", "g", "b"))


def _colours_8bit(values: np.ndarray, path: Path, names: tuple[str, ...]) -> np.ndarray:
    """(N, 3) uint8 from a PLY's colour columns as other tools write them: 0-255 integers, 0-65535
    (16-bit) or 0-1 floats (and 0-255 floats). AnalysisError for values fitting none of these."""
    what = f"{path}: vertex colours ({', '.join(names)}, {values.dtype})"
    if values.size == 0:
        return np.zeros((0, 3), np.uint8)
    if np.issubdtype(values.dtype, np.floating) and not np.all(np.isfinite(values)):
        raise AnalysisError(f"{what} include NaN or infinity")
    low, high = float(values.min()), float(values.max())
    if low < 0:
        raise AnalysisError(f"{what} include negative values (down to {low:.4g})")
    if np.issubdtype(values.dtype, np.floating) and high <= 1.0:
        return np.round(values * 255.0).astype(np.uint8)  # 0-1 floats
    if high <= 255:
        return np.round(values).astype(np.uint8)
    if np.issubdtype(values.dtype, np.integer) and high <= 65535:
        return np.round(values.astype(np.float64) / 257.0).astype(np.uint8)  # 16-bit
    raise AnalysisError(f"{what} go up to {high:.6g}: neither 0-1, 0-255 nor 16-bit values")


def read_ply(path: str | Path) -> tuple[Cloud, tuple[str, ...]]:
    """The vertices of a PLY file (x, y, z and, when present, red, green, blue or diffuse_red,
    ... in 8 or 16 bits or 0-1 floats; grey without) and what was wrong with them: no colours,
    vertices with non-finite coordinates (left out)."""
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
    colour_names = next((c for c in COLOUR_NAMES if all(k in names for k in c)), None)
    lists = [k for k in ("x", "y", "z", *(colour_names or ())) if v.dtype[k].kind not in "iuf"]
    if lists:
        raise AnalysisError(f"{path}: vertex properties {', '.join(lists)} must be numbers, not lists")
    problems = []
    points = np.stack([np.asarray(v[k], dtype=np.float64) for k in "xyz"], axis=1).reshape(-1, 3)
    if colour_names is not None:
        raw = np.stack([np.asarray(v[k]) for k in colour_names], axis=1).reshape(-1, 3)
        colors = _colours_8bit(raw, path, colour_names)
    else:
        colors = np.full(points.shape, 128, np.uint8)
        if points.shape[0]:
            problems.append(f"{path}: the vertices have no colours (red, green, blue): every point is grey, "
                            "so no plant or grass can be told by its colour")
    finite = np.all(np.isfinite(points), axis=1)
    if not np.all(finite):
        problems.append(f"{path}: {int((~finite).sum())} of {points.shape[0]} vertices have non-finite coordinates "
                        "(NaN or infinity) and are left out")
    for problem in problems:
        logger.warning("%s", problem)
    return Cloud(np.ascontiguousarray(points[finite]), np.ascontiguousarray(colors[finite])), tuple(problems)


def read_ply_cloud(path: str | Path) -> Cloud:
    """The vertices of a PLY file (`read_ply` without its problems)."""
    return read_ply(path)[0]


def _read_json(path: Path) -> dict | None:
    return read_json_object(path, "the file", AnalysisError) if path.is_file() else None


def _camera_list(cameras: dict | None, path: Path) -> list:
    found = (cameras or {}).get("cameras", [])
    if not isinstance(found, list):
        raise AnalysisError(f"{path}: cameras must be a list, got {found!r:.60}")
    return found


def _camera_centres(cameras: dict | None, path: Path) -> np.ndarray:
    centres = []
    for k, cam in enumerate(_camera_list(cameras, path)):
        T = cam.get("world_T_cam") if isinstance(cam, dict) else None
        if T is None:
            continue
        try:
            arr = np.asarray(T, dtype=np.float64)
        except (TypeError, ValueError):
            raise AnalysisError(f"{path}: cameras[{k}].world_T_cam must be a 4x4 matrix of numbers, got {T!r:.60}") from None
        if arr.shape != (4, 4):
            raise AnalysisError(f"{path}: cameras[{k}].world_T_cam must be 4x4, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise AnalysisError(f"{path}: cameras[{k}].world_T_cam has non-finite entries")
        centres.append(arr[:3, 3])
    return np.array(centres, dtype=np.float64).reshape(-1, 3)


def _image_names(cameras: dict | None, path: Path) -> tuple[str, ...]:
    cams = [c for c in _camera_list(cameras, path) if isinstance(c, dict) and "name" in c]
    return tuple(str(c["name"]) for c in cams if c.get("registered")) or tuple(str(c["name"]) for c in cams)


def _field(doc: dict, key: str, kinds: tuple[type, ...], what: str, path: Path):
    """doc[key] (None when absent or null) when it is one of `kinds` (a bool is no int), else an
    AnalysisError naming the file and the key."""
    value = doc.get(key)
    if value is not None and not is_one_of(value, kinds):
        raise AnalysisError(f"{path}: {key} must be {what}, got {value!r:.60}")
    return value


def _xyz(xyz, where: str) -> tuple[float, float, float] | None:
    """A position (None when absent); AnalysisError `where` (file: key) unless three finite numbers."""
    if xyz is None:
        return None
    ok = isinstance(xyz, list) and len(xyz) == 3 and all(is_one_of(v, (int, float)) for v in xyz)
    if not ok or not np.all(np.isfinite(np.asarray(xyz, np.float64))):
        raise AnalysisError(f"{where} must be three finite numbers [x, y, z] in metres, got {xyz!r:.60}")
    return (float(xyz[0]), float(xyz[1]), float(xyz[2]))


def _bed(rig: dict, path: Path) -> tuple[PlantSite, ...]:
    """The rig section's plants; AnalysisError naming the entry that has no id or no position
    (a neighbour left out silently would let the crop take in its leaves)."""
    plants = _field(rig, "plants", (list,), "a list of plants", Path(f"{path}: rig")) or []
    out = []
    for k, p in enumerate(plants):
        where = f"{path}: rig.plants[{k}]"
        if not isinstance(p, dict) or not isinstance(p.get("id"), str):
            raise AnalysisError(f"{where}: expected an object with an id, got {p!r:.60}")
        xyz = _xyz(p.get("xyz_m"), f"{where}.xyz_m")
        if xyz is None:
            raise AnalysisError(f"{where}: plant {p['id']!r} has no xyz_m")
        out.append(PlantSite(p["id"], xyz))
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
        cloud, found = read_ply(ply)
        problems.extend(found)
    else:
        problems.append(f"no points.ply in {recon_dir} (the reconstruction failed or did not finish)")
        cloud = Cloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    cameras_path = recon_dir / "cameras.json"
    cameras = _read_json(cameras_path)
    centres = _camera_centres(cameras, cameras_path)
    report_path = recon_dir / "report.json"
    report = _read_json(report_path) or {}
    inp = _field(report, "input", (dict,), "an object", report_path) or {}
    source = inp.get("source") if isinstance(inp.get("source"), str) else None
    where = f"{report_path}: input"
    priors = bool(_field(inp, "priors", (bool,), "true or false", Path(where)))
    num_views = _field(inp, "num_views", (int,), "an integer", Path(where))
    registration = _field(report, "registration", (dict,), "an object", report_path) or {}
    num_registered = _field(registration, "num_registered", (int,), "an integer", Path(f"{report_path}: registration"))
    manifest, manifest_path = None, None
    if source and inp.get("kind") == "stack":
        try:
            manifest, manifest_path = _read_json(Path(source) / "manifest.json"), Path(source) / "manifest.json"
        except AnalysisError as exc:
            problems.append(str(exc))
    if manifest is None and (recon_dir.parent / "manifest.json").is_file():  # STACK/reconstruction
        manifest_path = recon_dir.parent / "manifest.json"
        manifest = _read_json(manifest_path)
    if not report:
        problems.append(f"no report.json in {recon_dir}: whether the frame is metric is unknown, lengths are unitless")
    manifest = manifest or {}
    mpath = manifest_path or recon_dir / "manifest.json"
    rig = _field(manifest, "rig", (dict,), "an object", mpath) or {}
    return Reconstruction(
        recon_dir, cloud, centres, "metric" if priors else "arbitrary", source,
        _field(manifest, "plant_id", (str,), "a string", mpath), _xyz(manifest.get("plant_xyz_m"), f"{mpath}: plant_xyz_m"),
        _field(manifest, "stack_id", (str,), "a string", mpath), _field(manifest, "created_utc", (str,), "a string", mpath),
        _bed(rig, mpath), num_views, num_registered, tuple(problems),
        _field(rig, "name", (str,), "a string", Path(f"{mpath}: rig")), _image_names(cameras, cameras_path))
