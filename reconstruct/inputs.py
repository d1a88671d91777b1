"""What the engine reconstructs from: a rig stack directory or a folder of images.

`load_dataset(path, intrinsics_file=None, no_priors=False)` returns a `Dataset`: one `ViewInput`
per image (name, path, intrinsics, optional `world_T_cam` pose prior) plus where the intrinsics
came from and the pose-prior sigmas.

Intrinsics, first that applies:
1. `intrinsics_file`: a plain-text 3x3 matrix (e.g. Strecha's K.txt; no distortion, the image
   size is read from each image) or the YAML written by `rig calibrate` (width_px, height_px, K,
   dist);
2. a stack's `camera` section (K, dist, width_px, height_px);
3. EXIF: FocalLength with FocalPlaneXResolution/Unit, else FocalLengthIn35mmFilm;
4. a guess f = 1.2 * max(w, h), principal point at the centre, flagged
   `Dataset.intrinsics_estimated` so the bundle adjustment calibrates.

(`reconstruct.view_intrinsics`; EXIF is read with Pillow rather than a hand-written TIFF parser.)

`load_image(view, max_image_px)` never raises on a bad file: it returns a `LoadedImage` whose
`image` is None and `reason` says why ("cannot decode", "missing"), so the pipeline reports the
image and continues. Downscaling adjusts the intrinsics with `Intrinsics.scaled`.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from reconstruct.errors import InputError
from reconstruct.geotags import EXIF_GPS_SIGMA_M, exif_gps, position_priors
from reconstruct.image_size import MIN_IMAGE_PX
from reconstruct.types import ViewInput
from reconstruct.view_intrinsics import (
    check_K,
    guess_intrinsics,
    intrinsics_for,
    intrinsics_summary,
    one_camera,
    read_given_intrinsics,
)
from rig.core.camera import Intrinsics
from rig.core.images import IMAGE_SUFFIXES, image_files, image_problem, image_size_px

logger = logging.getLogger(__name__)

@dataclass(frozen=True, slots=True)
class Dataset:
    """Images to reconstruct.

    views: one ViewInput per image, in order (index = image index everywhere downstream).
    source: the stack directory or image folder. kind: "stack" or "folder".
    intrinsics_source: "file:PATH", "stack", "exif", "guess" (or a mix joined by "+").
    intrinsics_estimated: True when some view's intrinsics are a guess (calibrate in the BA).
    prior_position_sigma_m / prior_rotation_deg: sigmas of the pose priors (None: no priors).
    prior_rotation_known: False when the priors are positions only (a photo folder's EXIF GPS,
        `reconstruct.geotags`): their rotations are placeholders that no stage may use.
    skipped: (name, reason) of files listed but unusable before loading (e.g. missing on disk).
    estimate_mount_offset: the tags describe the commanded kinematics, not the camera as mounted
        (manifest `estimate_mount_offset`, e.g. an imported ROMI scan): the pipeline then
        estimates a shared hand-eye offset by default.
    """

    views: tuple[ViewInput, ...]
    source: str
    kind: str
    intrinsics_source: str
    intrinsics_estimated: bool
    prior_position_sigma_m: float | None = None
    prior_rotation_sigma_deg: float | None = None
    skipped: tuple[tuple[str, str], ...] = ()
    estimate_mount_offset: bool = False
    prior_rotation_known: bool = True

    @property
    def has_priors(self) -> bool:
        return any(v.prior_world_T_cam is not None for v in self.views)

    @property
    def prior_kind(self) -> str:
        """"none", "pose" (position and rotation) or "position" (GPS without orientation)."""
        if not self.has_priors:
            return "none"
        return "pose" if self.prior_rotation_known else "position"


@dataclass(frozen=True, slots=True)
class LoadedImage:
    """Result of `load_image`. image: (H, W, 3) uint8 BGR after downscaling, or None with a
    `reason`. intrinsics: the view's intrinsics scaled to the loaded image (None if unknown).
    scale: loaded size / file size."""

    image: np.ndarray | None
    intrinsics: Intrinsics | None
    scale: float
    reason: str | None = None


# ----------------------------------------------------------------------------------------------
# Folders and stacks


def dataset_from_folder(folder: str | Path, intrinsics_file: str | Path | None = None,
                        gps_priors: bool | None = None) -> Dataset:
    """Dataset from a folder of images; with `gps_priors` (None: when every readable photo has
    one) the photos' EXIF GPS positions, in east-north-up metres at the first photo, are position
    priors (`_with_gps_priors`)."""
    if not Path(folder).is_dir():
        raise InputError(f"{folder}: not a directory")
    paths = image_files(folder)
    if not paths:
        raise InputError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    K = dist = file_size = None
    given = "unknown"
    if intrinsics_file is not None:
        K, dist, file_size = read_given_intrinsics(intrinsics_file)
        given = f"file:{intrinsics_file}"
    paths, skipped = _distinct_files(paths)
    views, sources = [], []
    for p in paths:
        intr, src = intrinsics_for(p, image_size_px(p), K, dist, file_size)
        views.append(ViewInput(p.name, str(p), intr))
        sources.append(src)
    if K is None and "guess" in sources:
        views, sources, odd = one_camera(views, sources)
        skipped += odd
        kept = {v.name for v in views}
        paths = [p for p in paths if p.name in kept]
    source, estimated = intrinsics_summary(sources, given)
    logger.info("folder %s: %d images, intrinsics from %s", folder, len(views), source)
    dataset = Dataset(tuple(views), str(folder), "folder", source, estimated, skipped=tuple(skipped))
    return dataset if gps_priors is False else _with_gps_priors(dataset, paths, gps_priors is True)


def _distinct_files(paths: list[Path]) -> tuple[list[Path], list[tuple[str, str]]]:
    """`paths` without the images that are another one again (a link to it, or a byte-identical
    copy: a second camera at the same pose adds nothing), and those as (name, reason). Only image
    files of equal size are read to compare; a file that is no image is left to the load's reason."""
    by_size: dict[int, list[Path]] = {}
    for p in paths:
        try:
            by_size.setdefault(p.stat().st_size, []).append(p)
        except OSError:
            pass  # unreadable: the load says why
    first: dict[bytes, Path] = {}
    dropped: list[tuple[str, str]] = []
    for group in by_size.values():
        if len(group) < 2:
            continue
        for p in group:
            if image_size_px(p) is None:  # a file that is no image is reported as such, not as a copy
                continue
            try:
                key = hashlib.sha256(p.read_bytes()).digest()
            except OSError:
                continue
            if key in first:
                dropped.append((p.name, f"the same image as {first[key].name} (a copy or a link)"))
            else:
                first[key] = p
    if dropped:
        logger.warning("%d images are copies of others and are skipped: %s", len(dropped),
                       "; ".join(f"{n}: {r}" for n, r in dropped[:3]))
    gone = {n for n, _ in dropped}
    return [p for p in paths if p.name not in gone], dropped


def _first_five(names: list[str], sep: str = ", ") -> str:
    """The first five of `names` joined by `sep`, and " ..." when there are more."""
    return sep.join(names[:5]) + (" ..." if len(names) > 5 else "")


def _with_gps_priors(dataset: Dataset, paths: list[Path], required: bool) -> Dataset:
    """`dataset` with its photos' EXIF GPS as position priors when every readable photo has a fix.
    A file that cannot be read whole (`image_problem`: empty, truncated, no image) is skipped with
    a warning naming it, as ODM and COLMAP skip a broken photo, rather than turning the priors off
    for the folder. A readable photo without a fix is an error when `required`, else the dataset
    stays without priors; so does a folder where no file is readable (each load says why). A
    folder without any GPS is left as it is, its files unchecked (their loads say what is wrong)."""
    fixes = {p.name: exif_gps(p) for p in paths}
    if not required and not any(fixes.values()):
        return dataset
    problems = {p.name: image_problem(p) for p in paths}
    bad = [(n, r) for n, r in problems.items() if r is not None]
    readable = [p for p in paths if problems[p.name] is None]
    if not readable:
        return dataset
    missing = [p.name for p in readable if fixes[p.name] is None]
    if missing:
        if required:
            raise InputError(f"{dataset.source}: --gps-priors needs EXIF GPS on every photo; "
                             f"{len(missing)} have none (or no altitude): {_first_five(missing)}")
        if len(missing) < len(readable):  # the model then comes out in its own frame: say so
            logger.warning("folder %s: %d of %d photos without a usable EXIF GPS position (%s): no position priors, "
                           "the model will not be georeferenced (--gps-priors makes this an error)", dataset.source,
                           len(missing), len(readable), _first_five(missing))
        return dataset
    if bad:
        logger.warning("folder %s: %d unreadable files skipped, the EXIF GPS of the other %d photos used: %s",
                       dataset.source, len(bad), len(readable), _first_five([f"{n}: {r}" for n, r in bad], "; "))
    kept = [v for v in dataset.views if problems[v.name] is None]
    priors = position_priors([fixes[p.name] for p in readable])
    views = tuple(replace(v, prior_world_T_cam=T) for v, T in zip(kept, priors))
    logger.info("folder %s: EXIF GPS of every readable photo as position priors", dataset.source)
    return replace(dataset, views=views, prior_position_sigma_m=EXIF_GPS_SIGMA_M, prior_rotation_known=False,
                   skipped=dataset.skipped + tuple(bad))


def dataset_from_stack(stack_dir: str | Path, intrinsics_file: str | Path | None = None,
                       no_priors: bool = False) -> Dataset:
    """Dataset from a rig stack: manifest intrinsics (unless `intrinsics_file`), `world_T_cam` pose
    priors (ignored with `no_priors`), `pose_prior_sigmas` (the stack's, and each image's own where
    it has them). A stack without a `camera` section
    falls back to EXIF or the focal guess (reported through `intrinsics_source`)."""
    from capture.errors import StackError
    from capture.stack import read_stack

    try:
        stack = read_stack(stack_dir)
    except StackError as exc:
        raise InputError(f"stack {stack_dir}: {exc}") from None
    cam = stack.manifest.get("camera")
    K = dist = file_size = None
    given = "unknown"
    if intrinsics_file is not None:
        K, dist, file_size = read_given_intrinsics(intrinsics_file)
        given = f"file:{intrinsics_file}"
    elif cam is not None:
        K = check_K(np.array(cam["K"], dtype=np.float64), f"{stack.path}/manifest.json camera.K")
        dist = np.array(cam["dist"], dtype=np.float64)
        file_size = (int(cam["width_px"]), int(cam["height_px"])) if "width_px" in cam and "height_px" in cam else None
        given = "stack"
    else:
        logger.warning("stack %s has no camera section: intrinsics from EXIF or estimated", stack.path)
    sigmas = stack.manifest.get("pose_prior_sigmas") or {}
    views, sources, skipped = [], [], []
    for im in stack.images:
        p = stack.image_path(im)
        name = Path(im.file).name
        if not p.is_file():
            skipped.append((name, f"missing: {p} is listed in the manifest but not on disk"))
            continue
        intr, src = intrinsics_for(p, image_size_px(p), K, dist, file_size)
        prior = None if no_priors else np.ascontiguousarray(im.world_T_cam, dtype=np.float64)
        views.append(ViewInput(name, str(p), intr, prior, None if no_priors else im.prior_sigmas))
        sources.append(src)
    if not views:
        raise InputError(f"stack {stack.path}: no image on disk ({len(stack.images)} listed)")
    source, estimated = intrinsics_summary(sources, given)
    has_priors = not no_priors
    logger.info("stack %s: %d images, intrinsics from %s, priors %s", stack.path, len(views), source,
                "ignored" if no_priors else "used")
    return Dataset(tuple(views), str(stack.path), "stack", source, estimated,
                   float(sigmas.get("position_m", 0.005)) if has_priors else None,
                   float(sigmas.get("rotation_deg", 0.5)) if has_priors else None, tuple(skipped),
                   has_priors and bool(stack.manifest.get("estimate_mount_offset", False)))


def load_dataset(path: str | Path, intrinsics_file: str | Path | None = None, no_priors: bool = False,
                 gps_priors: bool | None = None) -> Dataset:
    """A stack directory (has manifest.json) or a folder of images (`gps_priors`: see
    `dataset_from_folder`; `no_priors` turns them off too)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    if (path / "manifest.json").is_file():
        return dataset_from_stack(path, intrinsics_file, no_priors)
    return dataset_from_folder(path, intrinsics_file, False if no_priors else gps_priors)


# ----------------------------------------------------------------------------------------------
# Images


def downscale_factor(width_px: int, height_px: int, max_image_px: int | None) -> float:
    """Scale that brings max(w, h) down to `max_image_px` (1.0 when already small enough)."""
    if max_image_px is None or max(width_px, height_px) <= max_image_px:
        return 1.0
    if max_image_px < MIN_IMAGE_PX:
        raise InputError(f"max_image_px must be >= {MIN_IMAGE_PX}, got {max_image_px}")
    return max_image_px / max(width_px, height_px)


def load_image(view: ViewInput, max_image_px: int | None = None) -> LoadedImage:
    """Decode a view's image (BGR, EXIF orientation ignored so pixels match the intrinsics) and
    downscale it. Never raises for a missing or corrupt file: `reason` says what went wrong."""
    try:
        data = np.fromfile(view.path, dtype=np.uint8)
    except OSError as exc:
        return LoadedImage(None, view.intrinsics, 1.0, f"image {view.name}: cannot read {view.path}: {exc}")
    image = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION) if data.size else None
    if image is None:
        return LoadedImage(None, view.intrinsics, 1.0, f"image {view.name}: cannot decode {view.path}")
    h, w = image.shape[:2]
    if min(w, h) < MIN_IMAGE_PX:  # SIFT has no octave to work in: it was 'not registered: 0 correspondences'
        return LoadedImage(None, view.intrinsics, 1.0, f"image {view.name}: {w}x{h} px is too small (a side "
                           f"under {MIN_IMAGE_PX} px)")
    intr = view.intrinsics
    if intr is None:
        intr = guess_intrinsics(w, h)
    elif (intr.width_px, intr.height_px) != (w, h):
        return LoadedImage(None, intr, 1.0, f"image {view.name}: decoded size {w}x{h} px differs from the "
                           f"intrinsics' {intr.width_px}x{intr.height_px} px")
    scale = downscale_factor(w, h, max_image_px)
    if scale != 1.0:
        intr = intr.scaled(scale)
        image = cv2.resize(image, (intr.width_px, intr.height_px), interpolation=cv2.INTER_AREA)
    return LoadedImage(image, intr, scale)


def read_strecha_camera(path: str | Path) -> tuple[Intrinsics, np.ndarray]:
    """(Intrinsics, world_T_cam (4, 4)) from a Strecha benchmark `.camera` file: K (3 lines),
    radial distortion (1 line), R camera->world (3 lines), centre C in metres (1 line), "w h"."""
    path = Path(path)
    try:
        v = np.array(path.read_text(encoding="utf-8").split(), dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read a Strecha camera file: {exc}") from None
    if v.size != 26:
        raise InputError(f"{path}: expected 26 numbers (K, dist, R, C, w h), got {v.size}")
    K = check_K(v[:9].reshape(3, 3), str(path))
    T = np.eye(4)
    T[:3, :3] = v[12:21].reshape(3, 3)
    T[:3, 3] = v[21:24]
    return Intrinsics(K, np.zeros(5), int(v[24]), int(v[25])), T
