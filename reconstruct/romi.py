"""Import a ROMI Plant Imager scan as a rig stack.

A ROMI scan directory holds `images/NNNNN_rgb.jpg` and `metadata/images/NNNNN_rgb.json` whose
`approximate_pose = [x, y, z, pan, tilt]` is the commanded camera centre in the scanner frame (mm)
and the gimbal angles (degrees). The rows of the world->camera rotation are (p = pan, t = tilt):

    x_cam = ( cos p,         sin p,        0     )
    z_cam = (-sin p cos t,   cos p cos t,  -sin t)
    y_cam = z_cam x x_cam

`import_romi_scan(scan_dir, out_stack_dir)` writes a stack (format "rig-stack" v1, see
ARCHITECTURE.md) with the images hard-linked (copied across file systems), `world_T_cam` from the
tags in metres, `world_T_cam_source` "romi approximate_pose" and NO `camera` section: the scan
has no intrinsics and `read_stack` only accepts a camera section with a full K, so the image size
is kept under `image_size_px` and the reconstruction estimates the focal length.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

import numpy as np

from reconstruct.errors import InputError
from reconstruct.inputs import image_size, list_images

logger = logging.getLogger(__name__)

POSE_SOURCE = "romi approximate_pose"
# The tags are commanded positions of a CNC gantry and gimbal: a few millimetres / degrees.
PRIOR_SIGMAS = {"position_m": 0.01, "rotation_deg": 2.0}


def romi_world_T_cam(pose: list[float] | tuple[float, ...]) -> np.ndarray:
    """(4, 4) float64 world_T_cam (metres) from a ROMI approximate_pose [x, y, z mm, pan, tilt deg]."""
    if len(pose) != 5:
        raise InputError(f"approximate_pose must have 5 numbers [x, y, z, pan, tilt], got {pose!r}")
    x, y, z, pan_deg, tilt_deg = (float(v) for v in pose)
    p, t = np.radians(pan_deg), np.radians(tilt_deg)
    x_cam = np.array([np.cos(p), np.sin(p), 0.0])
    z_cam = np.array([-np.sin(p) * np.cos(t), np.cos(p) * np.cos(t), -np.sin(t)])
    y_cam = np.cross(z_cam, x_cam)
    cam_R_world = np.stack([x_cam, y_cam, z_cam])
    T = np.eye(4)
    T[:3, :3] = cam_R_world.T
    T[:3, 3] = np.array([x, y, z]) / 1000.0
    return T


def _read_pose(meta: Path) -> list[float]:
    try:
        data = json.loads(meta.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{meta}: ROMI metadata file missing") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{meta}: cannot read ROMI metadata: {exc}") from None
    pose = data.get("approximate_pose") if isinstance(data, dict) else None
    if pose is None:
        raise InputError(f"{meta}: no 'approximate_pose' key")
    try:
        return [float(v) for v in pose]
    except (TypeError, ValueError):
        raise InputError(f"{meta}: approximate_pose must be 5 numbers, got {pose!r}") from None


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def import_romi_scan(scan_dir: str | Path, out_stack_dir: str | Path) -> Path:
    """Write a rig stack at `out_stack_dir` (must not exist or be empty) from a ROMI scan.

    Returns the stack path. Raises InputError naming the file when the scan is malformed.
    """
    from capture.stack import COMPLETE, FORMAT, MANIFEST, VERSION, atomic_write_bytes, read_stack, utc_now

    scan = Path(scan_dir)
    out = Path(out_stack_dir)
    images = list_images(scan / "images")
    if not images:
        raise InputError(f"{scan}/images: no images in the ROMI scan")
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out}: already exists and is not empty")
    if out.resolve().is_relative_to(Path(__file__).resolve().parents[1]):
        raise InputError(f"{out}: refusing to write an imported stack inside the source repository")
    (out / "images").mkdir(parents=True, exist_ok=True)
    size = image_size(images[0])
    now = utc_now()
    records = []
    for k, src in enumerate(images):
        T = romi_world_T_cam(_read_pose(scan / "metadata" / "images" / f"{src.stem}.json"))
        name = f"images/{k:04d}{src.suffix.lower()}"
        _link_or_copy(src, out / name)
        records.append({"index": k, "file": name, "timestamp_utc": now, "world_T_cam": T.tolist(),
                        "world_T_cam_source": POSE_SOURCE, "world_T_cam_commanded": T.tolist(),
                        "romi_file": src.name})
    manifest = {
        "format": FORMAT, "version": VERSION,
        "stack_id": f"romi-{scan.name}", "plant_id": scan.name, "plant_xyz_m": None,
        "plan": {"name": "romi-import", "params": {"scan_dir": str(scan)},
                 "shots": [{"index": r["index"]} for r in records]},
        "rig": {"imported_from": "ROMI Plant Imager"},
        "created_utc": now, "updated_utc": now, "status": "complete", "incomplete_reason": None,
        "image_size_px": None if size is None else {"width_px": size[0], "height_px": size[1]},
        "pose_prior_sigmas": dict(PRIOR_SIGMAS),
        # the tags are the scanner's commanded kinematics, not the camera as mounted
        "estimate_mount_offset": True,
        "images": records,
    }
    atomic_write_bytes(out / MANIFEST, json.dumps(manifest, indent=1).encode())
    atomic_write_bytes(out / COMPLETE, f"{now}\n".encode())
    read_stack(out)  # validate what was written against the reader
    logger.info("imported ROMI scan %s: %d images -> stack %s", scan, len(records), out)
    return out
