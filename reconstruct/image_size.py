"""The size images are reconstructed at: the default longer side and a user's setting of it.

Imports nothing but the package's errors, so that a command line checks its options before it
starts the workers' server and imports the engine.
"""

from __future__ import annotations

from reconstruct.errors import InputError

#: Images are downscaled so that their longer side is at most this, px: a 12 MP photo then fits a
#: 2 GB board's memory (`reconstruct.config.ImagesConfig.max_image_px`).
DEFAULT_MAX_IMAGE_PX = 2000
#: The words a user gives for full size.
FULL_SIZE_WORDS = ("0", "full")


MIN_IMAGE_PX = 16  # a smaller image leaves SIFT no octave to work in


def parse_max_image_px(text: str | int | None) -> int | None:
    """A user's max-image-px setting: absent -> the library default (DEFAULT_MAX_IMAGE_PX),
    "0" or "full" -> None (full size), else a positive pixel count."""
    if text is None:
        return DEFAULT_MAX_IMAGE_PX
    word = str(text).strip().lower()
    if word in FULL_SIZE_WORDS:
        return None
    try:
        value = int(word)
    except ValueError:
        raise InputError(f"max-image-px must be a positive pixel count, 0 or 'full', got {text!r}") from None
    if value < 0:
        raise InputError(f"max-image-px must be a positive pixel count, 0 or 'full', got {text!r}")
    if 0 < value < MIN_IMAGE_PX:
        raise InputError(f"max-image-px must be at least {MIN_IMAGE_PX} pixels (or 0 / 'full'), got {text!r}")
    return value or None
