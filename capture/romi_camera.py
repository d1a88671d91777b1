"""The parts of a ROMI scan beyond the approximate pose: its image channels and, in scans of
ROMI's virtual scanner, each shot's exact `camera` block.

Channels: ROMI writes several images per shot, `NNNNN_<channel>.<ext>` (`00000_rgb.png` beside
`00000_leaf.png`, `00000_background.png`, ...); only the `rgb` channel is a photograph, so a
scan with channels imports that one (a scan without channel suffixes imports every image).

Camera block (`metadata/images/NNNNN_rgb.json` -> `camera`), as ROMI's virtual scanner writes it
(plant-imager: the Blender server's `camera_intrinsics` and `camera_pose` answers, merged by
`VirtualScanner.grab` beside the shot's `pose`, `shot_id` and `channel`): `camera_model` in
COLMAP's terms (`model` "OPENCV", `width`, `height`, `params` = [fx, fy, cx, cy, k1, k2, p1, p2],
principal point in COLMAP's pixel convention, so 0.5 px is taken off for rig's) and the
world-to-camera pose in OpenCV camera axes, `rotmat` (3x3, rows = camera axes in the world) and
`tvec` (3,), x_cam = rotmat @ x_world + tvec, in the scan's length unit: the unit of its poses,
millimetres on the Plant Imager. ROMI's own reconstructions write the same block as
`colmap_camera`. The pose is exact (rendered), so it becomes a tight prior; the model gives the
stack's camera section.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.errors import ScanImportError
from rig.core.camera import COLMAP_PIXEL_OFFSET

RGB = "rgb"
_CHANNEL = re.compile(r"^(?P<shot>\d+)_(?P<channel>[A-Za-z][\w-]*)$")


def channels_of(images: list[Path]) -> dict[str, list[Path]]:
    """Images by channel name (`NNNNN_<channel>`); files without the pattern go under ""."""
    out: dict[str, list[Path]] = {}
    for p in images:
        m = _CHANNEL.match(p.stem)
        out.setdefault(m["channel"] if m else "", []).append(p)
    return out


def rgb_images(images: list[Path], folder: Path) -> tuple[list[Path], list[str]]:
    """(the photographs to import, the other channels' names): the `rgb` channel when the scan
    names channels, else every image."""
    by_channel = channels_of(images)
    named = {c for c in by_channel if c}
    if not named or named == {RGB} and "" not in by_channel:
        return images, []
    if RGB not in by_channel:
        raise ScanImportError(f"{folder}: the scan has channels {sorted(named)} but no 'rgb' channel "
                              "(NNNNN_rgb.png): nothing to import as photographs")
    return sorted(by_channel[RGB]), sorted(c for c in by_channel if c != RGB)


@dataclass(frozen=True, slots=True)
class RomiCamera:
    """A shot's exact camera: K (3, 3), dist (5,) [k1, k2, p1, p2, 0], image size, and
    world_T_cam (4, 4) in metres."""

    K: np.ndarray
    dist: np.ndarray
    width_px: int
    height_px: int
    world_T_cam: np.ndarray


def read_camera_block(meta: dict, where: str) -> RomiCamera | None:
    """The `camera` block of one shot's metadata (None when the scan has none); a malformed block
    raises ScanImportError naming `where` and the key."""
    cam = meta.get("camera") if isinstance(meta, dict) else None
    if cam is None:
        return None
    try:
        model = cam["camera_model"]
        if model.get("model") != "OPENCV":
            raise ScanImportError(f"{where}: camera.camera_model.model is {model.get('model')!r}; only OPENCV is read")
        fx, fy, cx, cy, k1, k2, p1, p2 = (float(v) for v in model["params"])
        R = np.asarray(cam["rotmat"], dtype=np.float64).reshape(3, 3)
        t_mm = np.asarray(cam["tvec"], dtype=np.float64).reshape(3)
        width, height = int(model["width"]), int(model["height"])
    except KeyError as exc:
        raise ScanImportError(f"{where}: camera block without {exc.args[0]!r}") from None
    except (AttributeError, TypeError, ValueError) as exc:
        raise ScanImportError(f"{where}: malformed camera block ({exc})") from None
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ScanImportError(f"{where}: camera.rotmat is not a rotation")
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ t_mm / 1000.0
    K = np.array([[fx, 0.0, cx - COLMAP_PIXEL_OFFSET], [0.0, fy, cy - COLMAP_PIXEL_OFFSET], [0.0, 0.0, 1.0]])
    return RomiCamera(K, np.array([k1, k2, p1, p2, 0.0]), width, height, T)
