"""Image files on disk: which suffixes count as images and their size from the file header, for every
layer that reads photos (calibration, stack importers, the reconstruction's photo folders).
"""

from __future__ import annotations

from pathlib import Path

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")


def is_image_file(path: Path) -> bool:
    """True for a regular file with an image suffix (case-insensitive)."""
    return path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES


def image_files(folder: str | Path) -> list[Path]:
    """The image files directly inside the directory `folder`, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if is_image_file(p))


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
