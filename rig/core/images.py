"""Image files on disk: which suffixes count as images, their size from the file header and what
is wrong with a file that cannot be decoded whole, for every layer that reads photos (calibration,
stack importers, the reconstruction's photo folders).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
# how a whole file of the format ends (a JPEG's end-of-image marker, a PNG's IEND chunk); looked
# for in the last _TAIL_BYTES, as some cameras pad after it. A drone's JPEG with a preview image
# (DJI) is a Multi-Picture Object to Pillow, a JPEG to everyone else.
_END_MARKERS = {"JPEG": b"\xff\xd9", "MPO": b"\xff\xd9", "PNG": b"IEND\xaeB`\x82"}
_TAIL_BYTES = 64
_LISTED = 10  # names a warning lists before "... and N more"


def is_image_file(path: Path) -> bool:
    """True for a regular file with an image suffix (case-insensitive)."""
    return path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES


def image_files(folder: str | Path) -> list[Path]:
    """The image files directly inside the directory `folder`, sorted by name. Broken symbolic
    links with an image suffix (their target gone: an unmounted drive, a moved folder) are left
    out and named in one warning, not dropped silently."""
    entries = sorted(Path(folder).iterdir())
    broken = [p for p in entries if p.suffix.lower() in IMAGE_SUFFIXES and p.is_symlink() and not p.exists()]
    if broken:
        names = [f"{p.name} -> {os.readlink(p)}" for p in broken[:_LISTED]]
        more = f" ... and {len(broken) - _LISTED} more" if len(broken) > _LISTED else ""
        logger.warning("%s: %d broken symbolic links skipped (the file they point to is missing): %s%s",
                       folder, len(broken), ", ".join(names), more)
    return [p for p in entries if is_image_file(p)]


def pil_read_errors() -> tuple[type[Exception], ...]:
    """What Pillow raises for a file it cannot read: damaged, not an image, or a header claiming
    more pixels than its decompression-bomb limit (DecompressionBombError is no OSError)."""
    from PIL import Image, UnidentifiedImageError

    return OSError, UnidentifiedImageError, SyntaxError, ValueError, Image.DecompressionBombError


def image_size_px(path: str | Path) -> tuple[int, int] | None:
    """(width_px, height_px) from the file header without decoding the pixels, or None when the
    file is not an image Pillow can identify."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except pil_read_errors():
        return None


def image_problem(path: str | Path) -> str | None:
    """What is wrong with the image file `path` ("empty file (0 bytes)", "truncated JPEG ...",
    "not an image ..."), None when it looks whole. Cheap for a whole file (its header and last
    bytes are read); a JPEG or PNG without its end marker is decoded by Pillow to tell a
    truncated file (OpenCV decodes what is there and only writes "Premature end of JPEG file" to
    stderr, naming no file) from one with bytes after the marker."""
    from PIL import Image, UnidentifiedImageError

    try:
        size = os.stat(path).st_size
        if size == 0:
            return "empty file (0 bytes)"
        with open(path, "rb") as f:
            f.seek(max(0, size - _TAIL_BYTES))
            tail = f.read()
    except OSError as exc:
        return f"cannot read: {exc.strerror or exc}"
    fmt = None
    try:
        with Image.open(path) as im:
            fmt = "JPEG" if im.format == "MPO" else im.format
            end = _END_MARKERS.get(im.format)
            if end is None or end in tail:
                return None
            im.load()
    except UnidentifiedImageError:
        return f"not an image ({size} bytes, no JPEG, PNG, TIFF or BMP header)"
    except pil_read_errors() as exc:
        if fmt is None:
            return f"cannot read the image header: {exc}"
        what = "truncated" if "truncated" in str(exc) else "damaged"
        return f"{what} {fmt} ({size} bytes, no end-of-image marker): {exc}"
    return None


def still_image_format(path: str | Path) -> str | None:
    """Pillow's name of the still-image format of the file `path` ("JPEG", "PNG", "TIFF" ...),
    whatever its suffix; None when it is no image Pillow identifies or an animation (a GIF or
    WebP of several frames, which video readers take as a video). A drone's MPO is a JPEG."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            if im.format == "MPO":
                return "JPEG"
            return im.format if getattr(im, "n_frames", 1) == 1 or im.format == "TIFF" else None
    except pil_read_errors():
        return None
