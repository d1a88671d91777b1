"""Where a view's camera intrinsics come from, first that applies: a given file (a text 3x3
matrix or the YAML `rig calibrate` writes), a stack's camera section (the caller's K), the
photo's EXIF focal length (FocalLength with FocalPlaneXResolution/Unit, else
FocalLengthIn35mmFilm, read with Pillow), or a guess f = 1.2 * max(w, h) that the bundle then
calibrates; and, for a photo folder with guesses, the one camera such a bundle fits
(`one_camera`).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from reconstruct.errors import InputError
from reconstruct.types import ViewInput
from rig.core.camera import Intrinsics
from rig.core.errors import ConfigError
from rig.core.images import pil_read_errors
from rig.core.intrinsics_file import check_camera_matrix, read_intrinsics_file

logger = logging.getLogger(__name__)

FOCAL_GUESS_FACTOR = 1.2
_EXIF_IFD = 0x8769
_TAG_FOCAL_LENGTH = 0x920A
_TAG_FOCAL_35MM = 0xA405
_TAG_FOCAL_PLANE_XRES = 0xA20E
_TAG_FOCAL_PLANE_UNIT = 0xA210
_TAG_EXIF_WIDTH = 0xA002
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}  # EXIF ResolutionUnit: inch, cm, mm, um


def centred_intrinsics(focal_px: float, width_px: int, height_px: int) -> Intrinsics:
    """fx = fy = focal_px, principal point at the image centre, no distortion."""
    f = float(focal_px)
    K = np.array([[f, 0.0, (width_px - 1) / 2.0], [0.0, f, (height_px - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Intrinsics(K, np.zeros(5), int(width_px), int(height_px))


def guess_intrinsics(width_px: int, height_px: int) -> Intrinsics:
    """f = 1.2 * max(w, h), principal point at the image centre, no distortion."""
    return centred_intrinsics(FOCAL_GUESS_FACTOR * max(width_px, height_px), width_px, height_px)


def check_K(K: np.ndarray, where: str) -> np.ndarray:
    """`K` after `check_camera_matrix`, its error an InputError naming `where`."""
    try:
        check_camera_matrix(K, "camera matrix")
    except ValueError as exc:
        raise InputError(f"{where}: {exc}") from None
    return K


def read_given_intrinsics(path: str | Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None]:
    """(K (3, 3), dist (5,), (width_px, height_px) or None) from a text 3x3 matrix or a YAML file
    written by `rig calibrate`. Raises InputError naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"intrinsics file {path}: cannot read: {exc}") from None
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError:
        values = None
    if values is not None:
        if values.size != 9:
            raise InputError(f"intrinsics file {path}: expected 9 numbers (a 3x3 matrix), got {values.size}")
        return check_K(values.reshape(3, 3), f"intrinsics file {path}"), np.zeros(5), None
    try:
        intr = read_intrinsics_file(path)
    except ConfigError as exc:
        raise InputError(f"intrinsics file {path}: not a 3x3 matrix and not a calibration YAML: {exc}") from None
    return intr.K.copy(), intr.dist.copy(), (intr.width_px, intr.height_px)


def _rational(value) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return out if np.isfinite(out) and out > 0 else None


def exif_focal_px(path: str | Path, width_px: int, height_px: int) -> float | None:
    """Focal length in pixels from EXIF, or None when the file has no usable focal tags.

    FocalLength (mm) * FocalPlaneXResolution (px per unit) / unit, rescaled from ExifImageWidth
    to `width_px`; else FocalLengthIn35mmFilm * max(w, h) / 36 mm."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            if im.format == "PNG":
                # PIL's getexif() decodes a whole PNG to look for an eXIf chunk after the pixels
                # (slow, bench/RESULTS.md); only one before them, in the header, is read here
                exif = Image.Exif()
                if im.info.get("exif"):
                    exif.load(im.info["exif"])
            else:
                exif = im.getexif()
            sub = exif.get_ifd(_EXIF_IFD) if exif else {}  # a TIFF's sub-IFD is read from the open file
    except pil_read_errors():
        return None
    tags = {**dict(exif), **dict(sub)}
    focal_mm = _rational(tags.get(_TAG_FOCAL_LENGTH))
    xres = _rational(tags.get(_TAG_FOCAL_PLANE_XRES))
    unit_mm = _UNIT_MM.get(int(_rational(tags.get(_TAG_FOCAL_PLANE_UNIT)) or 2))
    if focal_mm and xres and unit_mm:
        exif_w = _rational(tags.get(_TAG_EXIF_WIDTH)) or width_px
        return focal_mm * xres / unit_mm * (width_px / exif_w)
    f35 = _rational(tags.get(_TAG_FOCAL_35MM))
    if f35:
        return f35 * max(width_px, height_px) / 36.0
    return None


def intrinsics_for(path: Path, size: tuple[int, int] | None, K: np.ndarray | None, dist: np.ndarray | None,
                    file_size: tuple[int, int] | None) -> tuple[Intrinsics | None, str]:
    """Intrinsics of one image and their source ("file", "stack", "exif", "guess", "unknown")."""
    if K is not None:
        wh = file_size or size
        if wh is None:
            return None, "unknown"
        if size is not None and file_size is not None and tuple(size) != tuple(file_size):
            raise InputError(f"{path}: image is {size[0]}x{size[1]} px but the intrinsics are for "
                             f"{file_size[0]}x{file_size[1]} px")
        return Intrinsics(K.copy(), dist.copy(), int(wh[0]), int(wh[1])), "given"
    if size is None:
        return None, "unknown"
    f = exif_focal_px(path, *size)
    if f is not None:
        return centred_intrinsics(f, *size), "exif"
    return guess_intrinsics(*size), "guess"


def intrinsics_summary(sources: list[str], given: str) -> tuple[str, bool]:
    """(the views' intrinsics sources joined by "+", whether any is a guess); "given" reads `given`."""
    names = [given if s == "given" else s for s in sources if s != "unknown"]
    counts = Counter(names)
    return "+".join(sorted(counts)) or "unknown", "guess" in counts


def one_camera(views: list[ViewInput], sources: list[str]) -> tuple[list[ViewInput], list[str], list[tuple[str, str]]]:
    """A folder where some photos have no EXIF focal: each takes the EXIF focal of the photos of
    its size when those agree (one stripped photo made every image fail on 'one shared camera');
    if a guess remains, the focal is estimated in the bundle, which fits one shared camera, so the
    photos of another size than most are skipped with the reason. Returns the views, their
    sources and the skipped (name, reason)."""
    def size(v: ViewInput) -> tuple[int, int]:
        return v.intrinsics.width_px, v.intrinsics.height_px

    views, sources = list(views), list(sources)
    for wh in {size(v) for v in views if v.intrinsics is not None}:
        focals = [v.intrinsics.K[0, 0] for v, src in zip(views, sources) if src == "exif" and size(v) == wh]
        if not focals or max(focals) > 1.01 * min(focals):  # none, or a zoom / several lenses: no one focal
            continue
        f = float(np.median(focals))
        for k, (v, src) in enumerate(zip(views, sources)):
            if src == "guess" and size(v) == wh:
                views[k], sources[k] = replace(v, intrinsics=centred_intrinsics(f, *wh)), "exif"
                logger.info("%s: no EXIF focal length, takes the %.1f px of the other %dx%d photos", v.name, f, *wh)
    if "guess" not in sources:
        return views, sources, []
    sizes = Counter(size(v) for v in views if v.intrinsics is not None)
    (w, h), n = sizes.most_common(1)[0]
    kept, kept_sources, skipped = [], [], []
    for v, src in zip(views, sources):
        if v.intrinsics is not None and size(v) != (w, h):
            skipped.append((v.name, f"{v.intrinsics.width_px}x{v.intrinsics.height_px} px where {n} photos are "
                                    f"{w}x{h}: a focal length estimated in the bundle is one camera's "
                                    "(give --intrinsics to use every size)"))
            continue
        kept.append(v)
        kept_sources.append(src)
    if skipped:
        logger.warning("%d photos skipped for their size: %s", len(skipped), "; ".join(f"{n_}: {r}" for n_, r in skipped[:3]))
    return kept, kept_sources, skipped
