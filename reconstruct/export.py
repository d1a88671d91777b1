"""Writing a sparse reconstruction: PLY point cloud, COLMAP text model, cameras.json, camera plot.

Pixel conventions: rig (OpenCV) puts pixel centres at integer coordinates, COLMAP at +0.5 (the
top-left pixel's corner is (0, 0)); the COLMAP writer adds 0.5 to principal points and 2D points.
COLMAP stores the world->camera pose: qvec (w, x, y, z) of R = cam_R_world and tvec = cam_t_world.
"""

from __future__ import annotations

import functools
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
from plyfile import PlyData, PlyElement

from reconstruct.errors import InputError
from rig.core.atomic import atomic_write_text, atomic_write_with, atomic_writer
from rig.core.geometry import invert_transform
from rig.core.camera import COLMAP_PIXEL_OFFSET, Intrinsics
from reconstruct.types import Landmarks, stack_observations

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SparseModel:
    """What the exporters write.

    image_names: N names. intrinsics: N Intrinsics (of the images as processed, after
    downscaling), None for images that failed to load. world_T_cams: N refined (4, 4) poses,
    None for unregistered images. features_px: N (F_i, 2) float64 keypoints (raw pixels), empty
    for failed images. landmarks: P points with tracks of (image, feature) observations.
    point_errors_px: (P,) float64 mean reprojection error per landmark.
    initial_world_T_cams / initial_points_world: the state before optimisation (priors or the
    incremental initialisation), for the before/after plot; (Q, 3) float64.
    """

    image_names: tuple[str, ...]
    intrinsics: tuple[Intrinsics | None, ...]
    world_T_cams: tuple[np.ndarray | None, ...]
    features_px: tuple[np.ndarray, ...]
    landmarks: Landmarks
    point_errors_px: np.ndarray
    initial_world_T_cams: tuple[np.ndarray | None, ...] = ()
    initial_points_world: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.image_names)
        if not (len(self.intrinsics) == len(self.world_T_cams) == len(self.features_px) == n):
            raise InputError(f"SparseModel: {n} names, {len(self.intrinsics)} intrinsics, {len(self.world_T_cams)} "
                             f"poses, {len(self.features_px)} feature sets: need one each per image")
        if self.point_errors_px.shape != (self.landmarks.points_world.shape[0],):
            raise InputError(f"SparseModel: point_errors_px shape {self.point_errors_px.shape} for "
                             f"{self.landmarks.points_world.shape[0]} points")

    @property
    def registered(self) -> list[int]:
        return [i for i, T in enumerate(self.world_T_cams) if T is not None]


# ----------------------------------------------------------------------------------------------
# PLY


def write_ply(path: str | Path, points_world: np.ndarray, colors_rgb: np.ndarray) -> Path:
    """Binary little-endian PLY with vertex x, y, z (float32, metres) and red, green, blue (uint8)."""
    path = Path(path)
    n = points_world.shape[0]
    if points_world.shape != (n, 3) or colors_rgb.shape != (n, 3):
        raise InputError(f"write_ply: need (N, 3) points and colours, got {points_world.shape} and {colors_rgb.shape}")
    vertex = np.empty(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for k, name in enumerate("xyz"):
        vertex[name] = points_world[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        vertex[name] = colors_rgb[:, k]
    atomic_write_with(path, PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<").write)
    return path


# ----------------------------------------------------------------------------------------------
# COLMAP text model


def colmap_camera_params(intr: Intrinsics) -> tuple[str, list[float]]:
    """COLMAP model name and parameters (principal point shifted by +0.5 px)."""
    fx, fy = intr.K[0, 0], intr.K[1, 1]
    cx, cy = intr.K[0, 2] + COLMAP_PIXEL_OFFSET, intr.K[1, 2] + COLMAP_PIXEL_OFFSET
    k1, k2, p1, p2, k3 = (float(v) for v in intr.dist)
    if not np.any(intr.dist):
        return "PINHOLE", [fx, fy, cx, cy]
    if k3 == 0.0:
        return "OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2]
    return "FULL_OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def write_colmap_text(model: SparseModel, sparse_dir: str | Path) -> Path:
    """Write cameras.txt, images.txt, points3D.txt (COLMAP text format) into `sparse_dir`.

    Cameras are shared between images with identical intrinsics. Image ids are image index + 1,
    point ids landmark index + 1; each registered image lists all its features as 2D points with
    their POINT3D_ID or -1. Only registered images are written."""
    out = Path(sparse_dir)
    out.mkdir(parents=True, exist_ok=True)
    reg = model.registered
    cam_ids: dict[tuple, int] = {}
    cam_lines = []
    image_cam = {}
    for i in reg:
        intr = model.intrinsics[i]
        if intr is None:
            raise InputError(f"image {model.image_names[i]} is registered but has no intrinsics")
        name, params = colmap_camera_params(intr)
        key = (name, intr.width_px, intr.height_px, tuple(params))
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            cam_lines.append(f"{cam_ids[key]} {name} {intr.width_px} {intr.height_px} {_fmt(params)}")
        image_cam[i] = cam_ids[key]
    point3d_of = {i: np.full(model.features_px[i].shape[0], -1, np.int64) for i in reg}
    tracks = model.landmarks.tracks
    obs, owner = stack_observations(tracks)
    in_model = np.isin(obs[:, 0], reg)
    obs, owner = obs[in_model], owner[in_model]
    for i in reg:
        sel = obs[:, 0] == i
        point3d_of[i][obs[sel, 1]] = owner[sel] + 1
    n_obs = sum(int((v >= 0).sum()) for v in point3d_of.values())
    atomic_write_text(out / "cameras.txt", "# Camera list with one line of data per camera:\n"
                 "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                 f"# Number of cameras: {len(cam_lines)}\n" + "".join(f"{line}\n" for line in cam_lines))
    # the lines are written as they are formatted, so the text of a large model is never held whole
    with atomic_writer(out / "images.txt") as f:
        f.write(("# Image list with two lines of data per image:\n"
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
                 "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
                 f"# Number of images: {len(reg)}, mean observations per image: "
                 f"{n_obs / max(len(reg), 1):.3f}\n").encode())
        for i in reg:
            cam_T_world = invert_transform(model.world_T_cams[i])
            q = gtsam.Rot3(cam_T_world[:3, :3]).toQuaternion()
            qw, qx, qy, qz = q.w(), q.x(), q.y(), q.z()
            f.write((f"{i + 1} {_fmt([qw, qx, qy, qz])} {_fmt(cam_T_world[:3, 3])} {image_cam[i]} "
                     f"{model.image_names[i]}\n{_points2d(model.features_px[i], point3d_of[i])}\n").encode())
    with atomic_writer(out / "points3D.txt") as f:
        f.write(("# 3D point list with one line of data per point:\n"
                 "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
                 f"# Number of points: {len(tracks)}\n").encode())
        for text in _points3d(model.landmarks.points_world, model.landmarks.colors_rgb, model.point_errors_px,
                              obs, owner):
            f.write(text.encode())
    return out


def _points2d(features_px: np.ndarray, point_ids: np.ndarray) -> str:
    """An image's POINTS2D line without its newline: "X Y POINT3D_ID" per feature, the (F, 2)
    raw-pixel `features_px` shifted to COLMAP's convention, as the shortest repr of each float64.
    The fields are interleaved into one list and formatted by a single C-level pass (`map(repr)`:
    an int's repr is its str), not a Python expression per feature."""
    xy = features_px + COLMAP_PIXEL_OFFSET
    fields: list = [None] * (3 * len(point_ids))
    fields[0::3] = xy[:, 0].tolist()
    fields[1::3] = xy[:, 1].tolist()
    fields[2::3] = point_ids.tolist()
    return " ".join(map(repr, fields))


def _points3d(points_world: np.ndarray, colors_rgb: np.ndarray, errors_px: np.ndarray, obs: np.ndarray,
              owner: np.ndarray, lines_per_chunk: int = 4096):
    """points3D.txt's data lines in chunks of `lines_per_chunk` points: per point its id, X Y Z,
    R G B, ERROR and TRACK (image id, feature index) from the (M, 2) observations `obs` of the
    registered images, whose (M,) sorted `owner` gives each one's point. Only a chunk's values
    are ever converted to Python objects at once."""
    n = points_world.shape[0]
    rows = np.searchsorted(owner, np.arange(n + 1))  # owner is sorted: a point's track is one slice of obs
    errors = np.asarray(errors_px, dtype=np.float64)
    for start in range(0, n, lines_per_chunk):
        stop = min(n, start + lines_per_chunk)
        first = rows[start]
        fields = list(map(str, (obs[first:rows[stop]] + np.array([1, 0], np.int64)).ravel().tolist()))
        bounds = (2 * (rows[start:stop + 1] - first)).tolist()
        yield "".join(f"{p} {x!r} {y!r} {z!r} {r} {g} {b} {e!r} {' '.join(fields[bounds[k]:bounds[k + 1]])}\n"
                      for k, (p, (x, y, z), (r, g, b), e) in enumerate(zip(
                          range(start + 1, stop + 1), points_world[start:stop].tolist(),
                          colors_rgb[start:stop].tolist(), errors[start:stop].tolist())))


# ----------------------------------------------------------------------------------------------
# cameras.json


def cameras_json(model: SparseModel, priors: tuple[np.ndarray | None, ...] = ()) -> list[dict]:
    """Per image: name, registered, world_T_cam (refined), prior_world_T_cam, K, dist, size."""
    out = []
    for i, name in enumerate(model.image_names):
        intr = model.intrinsics[i]
        T = model.world_T_cams[i]
        prior = priors[i] if i < len(priors) else None
        out.append({
            "index": i, "name": name, "registered": T is not None,
            "world_T_cam": None if T is None else T.tolist(),
            "prior_world_T_cam": None if prior is None else prior.tolist(),
            "K": None if intr is None else intr.K.tolist(),
            "dist": None if intr is None else intr.dist.tolist(),
            "width_px": None if intr is None else intr.width_px,
            "height_px": None if intr is None else intr.height_px,
        })
    return out


def write_cameras_json(model: SparseModel, path: str | Path, priors: tuple[np.ndarray | None, ...] = ()) -> Path:
    path = Path(path)
    atomic_write_text(path, json.dumps({"frame": "world_T_cam maps camera (OpenCV) to world coordinates, metres",
                                   "cameras": cameras_json(model, priors)}, indent=1))
    return path


# ----------------------------------------------------------------------------------------------
# Plot


@functools.cache
def prepare_plotting() -> None:
    """Import matplotlib with its file-only backend and render one small 3D figure in memory,
    which loads the fonts and the 3D toolkit: what makes a first `plot_cameras` slow, so a
    pipeline runs this early in a spare process. Once per process: `plot_camera_sets` calls it
    again, and the figure is not drawn a second time in the process that drew it first."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    ax.set_title("x")
    fig.savefig(io.BytesIO(), format="png", dpi=20)
    plt.close(fig)


def plot_cameras(model: SparseModel, path: str | Path, max_points: int = 20000) -> Path:
    """cameras.png: initial and optimised cameras with the landmarks on shared axes (`reconstruct.camera_plot`)."""
    return plot_camera_sets([T for T in model.initial_world_T_cams if T is not None], model.initial_points_world,
                            [T for T in model.world_T_cams if T is not None], model.landmarks.points_world, path,
                            max_points)


def plot_camera_sets(before: list[np.ndarray], before_points: np.ndarray | None, after: list[np.ndarray],
                     after_points: np.ndarray, path: str | Path, max_points: int = 20000) -> Path:
    """`plot_cameras` from its arrays: (4, 4) world_T_cam poses before and after the
    optimisation and the (P, 3) optimised landmarks, subsampled to `max_points` (what a pipeline
    hands a spare process without the whole model); `before_points` is not drawn (the initial
    landmarks sit on the optimised ones at the figure's scale)."""
    prepare_plotting()
    from reconstruct.camera_plot import plot_before_after

    pts = np.asarray(after_points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] > max_points:
        pts = pts[np.random.default_rng(0).choice(pts.shape[0], max_points, replace=False)]
    return plot_before_after(before, after, pts, path)


def export_model(model: SparseModel, out_dir: str | Path, priors: tuple[np.ndarray | None, ...] = (),
                 plot: bool = True) -> dict[str, str]:
    """Write points.ply, sparse/ (COLMAP text, unless a file name has a space, which its format
    cannot hold), cameras.json and cameras.png into `out_dir`; returns {"ply": path, ...}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"ply": str(write_ply(out / "points.ply", model.landmarks.points_world, model.landmarks.colors_rgb))}
    spaced = [model.image_names[i] for i in model.registered if any(c.isspace() for c in model.image_names[i])]
    if spaced:  # COLMAP reads NAME up to the first space: 'photo one.JPG' would come back as 'photo'
        logger.warning("sparse/ (COLMAP text) not written: COLMAP's images.txt cannot hold file names with spaces "
                       "(%s%s); rename the photos to export it", ", ".join(spaced[:3]), " ..." if len(spaced) > 3 else "")
    else:
        files["colmap"] = str(write_colmap_text(model, out / "sparse"))
    files["cameras_json"] = str(write_cameras_json(model, out / "cameras.json", priors))
    if plot:
        files["plot"] = str(plot_cameras(model, out / "cameras.png"))
    logger.info("exported %d points, %d registered images to %s", model.landmarks.points_world.shape[0],
                len(model.registered), out)
    return files
