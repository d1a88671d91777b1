"""Durable atomic file writes: every writer of the project (stacks, reports, models, queues' outputs)
goes through here, so a reader sees the old file or the new one, never half of one, even after a
power cut.

The data goes to a temporary file in the target's own directory (a rename is atomic only within one
file system), is flushed and fsync'ed, renamed over the target, and the directory is fsync'ed so the
rename itself survives a crash. The file gets the mode an ordinary `open()` would give it (0666 less
the process umask), not mkstemp's private 0600, so other users can read the stacks a service writes.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from rig.core.file_kind import special_kind

__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_write_with", "atomic_writer", "creation_error", "fsync_directory",
           "umask_mode"]


def umask_mode(base: int = 0o666) -> int:
    """`base` less the process umask (read without changing it for other threads)."""
    try:  # Linux exposes the umask without the set-and-restore race
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return base & ~int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0)
    os.umask(mask)
    return base & ~mask


def fsync_directory(path: Path) -> None:
    """fsync the directory `path` so renames and creations inside it are durable."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def creation_error(path: Path, exc: OSError) -> OSError:
    """The error of making `path`'s folder or a temporary file beside it, named by `path` (what
    was asked for), not by the temporary name: a file in the folder's path, no permission, a
    file system that takes no files (/proc)."""
    if isinstance(exc, (FileExistsError, NotADirectoryError)):  # a part of the folder's path is a file
        blocker = next((p for p in reversed(path.parents) if p.exists() and not p.is_dir()), path.parent)
        return NotADirectoryError(errno.ENOTDIR, f"cannot write {path}: {blocker} is a file, not a folder")
    return type(exc)(exc.errno, f"cannot write {path}: {exc.strerror or exc} in {path.parent}")


@contextmanager
def atomic_writer(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Yield a binary file; on a clean exit it replaces `path` durably, on an exception it is removed
    and `path` is left as it was. A symbolic link is written through (the file it points to is
    replaced, the link stays); a folder, device, pipe or socket at `path` is refused, not replaced
    (`--out /dev/full` run as root had put a regular file where the device was)."""
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    kind = special_kind(path)  # None when missing (or unreadable): the write below says what is wrong
    if kind is not None:
        raise (IsADirectoryError if kind == "a folder" else OSError)(
            errno.EISDIR if kind == "a folder" else errno.EINVAL, f"cannot write {path}: it is {kind}, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise creation_error(path, exc) from None
    try:
        os.fchmod(fd, umask_mode())
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    fsync_directory(path.parent)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace `path` with `data` durably and atomically."""
    with atomic_writer(path) as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> None:
    """Replace `path` with `text` durably and atomically."""
    atomic_write_bytes(path, text.encode(encoding))


def atomic_write_with(path: str | os.PathLike[str], write: Callable[[BinaryIO], None]) -> None:
    """Replace `path` with what `write(file)` writes (for writers that want a file object, e.g. PLY)."""
    with atomic_writer(path) as f:
        write(f)
