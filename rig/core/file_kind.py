"""What a path that is no regular file is, for every layer that must refuse one before it opens it:
a named pipe blocks a read for ever, a device swallows a write, a folder or a dangling link is a
mistake to name (the atomic writer, `rig calibrate`'s inputs, `rig frames`' video).
"""

from __future__ import annotations

import os
import stat

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str | None:
    return next((kind for test, kind in _KINDS if test(mode)), None)


def special_kind(path: str | os.PathLike[str]) -> str | None:
    """What the existing `path` is when it is not a regular file, a link followed ("a folder", "a
    character device", "a block device", "a named pipe", "a socket"); None for a regular file or
    when nothing can be examined there (missing, no permission)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    return _kind(mode)


def not_a_regular_file(path: str | os.PathLike[str]) -> str | None:
    """Why `path` is no regular file to read, as the end of a sentence that starts with the path:
    "not found", "is a broken symbolic link (its target ... is missing)", "is a named pipe, not a
    regular file", "cannot be examined: Permission denied"; None for a regular file (or a link to one)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        if os.path.islink(path):
            return f"is a broken symbolic link (its target {os.readlink(path)} is missing)"
        return "not found"
    except OSError as exc:  # a link loop, a folder on the way without permission
        return f"cannot be examined: {exc.strerror or exc}"
    if stat.S_ISREG(mode):
        return None
    return f"is {_kind(mode) or 'no regular file'}, not a regular file"
