"""Checkerboard camera calibration (OpenCV), written as the intrinsics file of
`rig.core.intrinsics_file`, and rendered board views to test it against a known camera.

Boards are described by their INNER corners: `cols` x `rows` (a board of 10 x 7 squares has 9 x 6
inner corners).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from rig.core.camera import Intrinsics, project_points
from rig.core.errors import CalibrationError
from rig.core.geometry import invert_transform, look_at
from rig.core.images import image_problem, image_size_px
from rig.core.intrinsics_file import write_intrinsics_file
from rig.devices.camera.render import render
from rig.devices.camera.scene import checkerboard_corners_m, make_checkerboard_scene
from rig.devices.camera.targets import TargetSpec, detect_target

logger = logging.getLogger(__name__)

DEFAULT_MIN_VIEWS = 5


@dataclass(frozen=True, slots=True)
class BoardSpec:
    """cols x rows inner corners, squares of square_mm."""

    cols: int
    rows: int
    square_mm: float


@dataclass(frozen=True, slots=True)
class CalibrationResult:
    """Outcome of `calibrate`.

    per_view_rms_px[i] is the RMS reprojection error of used_images[i]; rejected_images holds
    (name, reason) pairs.
    """

    intrinsics: Intrinsics
    rms_reprojection_px: float
    per_view_rms_px: tuple[float, ...]
    used_images: tuple[str, ...]
    rejected_images: tuple[tuple[str, str], ...]
    board: BoardSpec
    std_dev: dict[str, float] = field(default_factory=dict)  # one standard deviation per fitted parameter
    warnings: tuple[str, ...] = ()  # why the views may not constrain the model
    pattern: str = "chessboard"


def find_board_corners(image: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """(cols * rows, 2) float64 sub-pixel inner-corner positions (row by row, OpenCV order) of a
    checkerboard in a uint8 BGR or grey image, or None when the board is not found."""
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    found, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if not found:
        found, corners = cv2.findChessboardCorners(gray, (cols, rows),
                                                   flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)


def _load(item: np.ndarray | str | Path, index: int) -> tuple[str, np.ndarray | None, str | None]:
    """(name, image or None, why not). A damaged file is refused before OpenCV decodes it: a
    truncated JPEG came back half grey, was rejected as 'no board found' and the only mention of
    the damage was libjpeg's 'Premature end of JPEG file' on stderr, naming no file."""
    if isinstance(item, np.ndarray):
        return f"image[{index}]", item, None
    problem = image_problem(item)
    if problem is not None:
        return str(item), None, problem
    image = cv2.imread(str(item), cv2.IMREAD_COLOR)
    return str(item), image, None if image is not None else "OpenCV cannot decode the image file"


def _most_common_size(items: Sequence[np.ndarray | str | Path]) -> tuple[int, int] | None:
    """(width, height) of most views (file headers, not decoded), the earliest on a tie: one odd
    photo listed first set the size and every other view was rejected."""
    sizes = [(int(it.shape[1]), int(it.shape[0])) if isinstance(it, np.ndarray) else image_size_px(it) for it in items]
    counts = Counter(s for s in sizes if s is not None)
    return max(counts, key=lambda s: (counts[s], -sizes.index(s))) if counts else None


STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def _solve(object_pts: list, image_pts: list, size: tuple[int, int], fix_k3: bool):
    """calibrateCameraExtended: (rms, K, dist (5,), per-view RMS, std devs by name, rvecs)."""
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, K, dist, rvecs, _tvecs, std_intr, _std_extr, per_view = cv2.calibrateCameraExtended(
        object_pts, image_pts, size, None, None, flags=flags)
    std = {n: float(v) for n, v in zip(STD_NAMES, np.asarray(std_intr).reshape(-1))}
    if fix_k3:
        std.pop("k3", None)
    return float(rms), K, dist.reshape(-1)[:5], [float(v) for v in np.asarray(per_view).reshape(-1)], std, rvecs


def constraint_warnings(K: np.ndarray, std: dict[str, float], rvecs, image_pts: list, size: tuple[int, int]) -> list[str]:
    """Why the views may not constrain the model: uncertain focal or principal point, views all
    nearly facing the board (focal and distance trade off), corners covering little of the image
    (distortion unconstrained towards the edges)."""
    out = []
    fx, w, h = float(K[0, 0]), size[0], size[1]
    if std.get("fx", 0.0) > 0.01 * fx:
        out.append(f"focal length uncertain: fx {fx:.1f} +- {std['fx']:.1f} px ({100 * std['fx'] / fx:.1f} %)")
    if max(std.get("cx", 0.0), std.get("cy", 0.0)) > 0.02 * max(w, h):
        out.append(f"principal point uncertain: +- {std['cx']:.1f}, {std['cy']:.1f} px")
    tilts = [float(np.degrees(np.arccos(abs(cv2.Rodrigues(r)[0][2, 2])))) for r in rvecs]
    if tilts and max(tilts) < 20.0:
        out.append(f"every view faces the board (largest tilt {max(tilts):.0f} deg): tilt it 30-45 deg in some views")
    pts = np.vstack([p.reshape(-1, 2) for p in image_pts])
    cover = float(np.ptp(pts[:, 0]) * np.ptp(pts[:, 1]) / (w * h))
    if cover < 0.5:
        out.append(f"the target covers {100 * cover:.0f} % of the image over all views: move it towards the corners "
                   "(distortion is unconstrained where no view reaches)")
    return out


def calibrate(images_or_paths: Sequence[np.ndarray | str | Path], cols: int, rows: int, square_mm: float,
              min_views: int = DEFAULT_MIN_VIEWS, max_view_rms_px: float = 2.0, target: TargetSpec | None = None,
              fix_k3: bool = True) -> CalibrationResult:
    """Calibrate K and (k1, k2, p1, p2[, k3]) from target views (arrays or image files); k3 is
    fixed at 0 unless `fix_k3` is False (a wide-angle lens), as OpenCV users expect, since a free
    k3 fits noise on a mild lens. `target` (default: a chessboard of `cols` x `rows` inner
    corners and `square_mm`) names the pattern (`rig.devices.camera.targets`).

    Views that cannot be read (a damaged file is named with what is wrong: empty, truncated, not an
    image), have another size than most views, or show no board
    are rejected with a reason; after a first solve, views whose RMS error exceeds
    `max_view_rms_px` are rejected and the solve repeated. Raises CalibrationError naming the
    rejected files when fewer than `min_views` views remain.
    """
    target = target or TargetSpec("chessboard", cols, rows, square_mm)
    names, object_pts, image_pts, rejected = [], [], [], []
    size = _most_common_size(images_or_paths)
    for index, item in enumerate(images_or_paths):
        name, image, problem = _load(item, index)
        if image is None:
            logger.info("calibration: %s skipped: %s", name, problem)
            rejected.append((name, problem))
            continue
        h, w = image.shape[:2]
        if size is None:  # no header could be read ahead: the first decoded view sets it
            size = (w, h)
        elif (w, h) != size:
            rejected.append((name, f"size {w}x{h} differs from most views' {size[0]}x{size[1]}"))
            continue
        found = detect_target(image, target, find_board_corners)
        if found is None:
            what = "inner-corner board" if target.pattern == "chessboard" else target.pattern
            rejected.append((name, f"no {target.cols}x{target.rows} {what} found"))
            continue
        names.append(name)
        object_pts.append(found[0].reshape(-1, 1, 3))
        image_pts.append(found[1].astype(np.float32).reshape(-1, 1, 2))

    def need_views() -> None:
        if len(names) < min_views:
            detail = "; ".join(f"{n}: {r}" for n, r in rejected) or "none rejected"
            raise CalibrationError(f"calibration needs >= {min_views} usable views of a {cols}x{rows} {target.pattern}, "
                                   f"got {len(names)} (rejected: {detail})")

    need_views()
    rms, K, dist, per_view, std, rvecs = _solve(object_pts, image_pts, size, fix_k3)
    bad = [i for i, err in enumerate(per_view) if err > max_view_rms_px]
    if bad:
        for i in bad:
            rejected.append((names[i], f"reprojection RMS {per_view[i]:.2f} px > {max_view_rms_px} px"))
        keep = [i for i in range(len(names)) if i not in bad]
        names = [names[i] for i in keep]
        object_pts = [object_pts[i] for i in keep]
        image_pts = [image_pts[i] for i in keep]
        need_views()
        rms, K, dist, per_view, std, rvecs = _solve(object_pts, image_pts, size, fix_k3)
    intrinsics = Intrinsics(K.astype(np.float64), dist.astype(np.float64), size[0], size[1])
    logger.info("calibrated from %d views (%d rejected): rms %.3f px, fx %.2f fy %.2f cx %.2f cy %.2f",
                len(names), len(rejected), rms, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    warnings = constraint_warnings(K, std, rvecs, image_pts, size)
    for w in warnings:
        logger.info("calibration: %s", w)
    return CalibrationResult(intrinsics, rms, tuple(per_view), tuple(names), tuple(rejected),
                             BoardSpec(cols, rows, float(square_mm)), std, tuple(warnings), target.pattern)


# ----------------------------------------------------------------------------------------------
# Intrinsics file


def write_calibration(result: CalibrationResult, path: str | Path) -> None:
    """Write a calibration as the intrinsics YAML file (`rig.core.intrinsics_file`) with its RMS
    error and board."""
    board = {"pattern": result.pattern, "cols": result.board.cols, "rows": result.board.rows,
             "square_mm": result.board.square_mm, "n_views": len(result.used_images)}
    write_intrinsics_file(path, result.intrinsics, result.rms_reprojection_px, board)


# ----------------------------------------------------------------------------------------------
# Synthetic views for tests


def render_board_views(intrinsics: Intrinsics, cols: int, rows: int, square_m: float, n_views: int,
                       rng: np.random.Generator, noise_sigma: float = 1.0, max_tilt_deg: float = 40.0,
                       margin_px: float = 15.0) -> list[np.ndarray]:
    """`n_views` uint8 BGR renderings of a board (at the world origin, z up) from varied poses:
    tilted up to `max_tilt_deg` off the board normal, rolled, filling 45-80 % of the image, every
    inner corner at least `margin_px` inside the image."""
    scene = make_checkerboard_scene(cols, rows, square_m)
    corners = checkerboard_corners_m(cols, rows, square_m)
    centre = corners.mean(axis=0)
    extent_m = max(cols + 1, rows + 1) * square_m
    f_px = float(intrinsics.K[0, 0])
    w, h = intrinsics.width_px, intrinsics.height_px
    views = []
    for view in range(n_views):
        for _attempt in range(200):
            tilt = math.radians(rng.uniform(8.0, max_tilt_deg))
            azimuth = rng.uniform(0, 2 * math.pi)
            fill = rng.uniform(0.4, 0.75)
            distance = f_px * extent_m / (fill * min(w, h))
            direction = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
            roll = rng.uniform(0, 2 * math.pi)
            up = np.array([math.cos(roll), math.sin(roll), 0.0])
            aim = centre + np.append(rng.uniform(-0.35, 0.35, 2) * extent_m, 0.0)
            world_T_cam = look_at(centre + distance * direction, aim, up)
            px = project_points(intrinsics, invert_transform(world_T_cam), corners)
            if np.all(np.isfinite(px)) and px[:, 0].min() >= margin_px and px[:, 1].min() >= margin_px \
                    and px[:, 0].max() <= w - 1 - margin_px and px[:, 1].max() <= h - 1 - margin_px:
                break
        else:
            raise ValueError(f"render_board_views: no pose keeps view {view} of a {cols}x{rows} board inside "
                             f"{w}x{h} px")
        views.append(render(scene, intrinsics, world_T_cam, rng, noise_sigma))
    return views
