"""Names that become paths: plant, bed, stack and job ids are checked here, once, where they enter.

An id is 1 to 64 characters of letters, digits, `.`, `_` and `-`, starting with a letter or a digit,
so it is always one path component: never empty, `.` or `..`, never containing a separator, never
hidden, never mistaken for a command-line option. Everything that builds a path from an id (stack
directories, reconstruction outputs, the queue's temporary directories) relies on this.
"""

from __future__ import annotations

import hashlib
import re

from rig.core.errors import RigError

__all__ = ["IdError", "check_id", "file_stem", "is_valid_id"]

_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


class IdError(ValueError, RigError):
    """An id is not a safe single path component; the message names the id, its kind and where it came from."""


def is_valid_id(value: object) -> bool:
    """True when `value` is a string that `check_id` accepts."""
    return isinstance(value, str) and _ID.fullmatch(value) is not None and ".." not in value


def check_id(value: object, kind: str, where: str = "") -> str:
    """Return `value` when it is a safe id, else raise IdError naming `kind` (e.g. "plant id") and
    `where` (file and key, CLI option, queue entry)."""
    if is_valid_id(value):
        return value  # type: ignore[return-value]
    at = f"{where}: " if where else ""
    raise IdError(
        f"{at}{kind} {value!r} is not a safe name: use 1-64 letters, digits, '.', '_' or '-', "
        f"starting with a letter or digit, without '..' (it becomes a directory name)"
    )


def file_stem(value: str) -> str:
    """A name for files made from `value` that is always one safe path component: `value` itself
    when it is a safe id, else its characters outside the id's set (and any '..') replaced by '_'
    and 8 hex digits of its SHA-256 added, so two ids that differ only there get two names. For
    ids read where nobody checked them (a foreign or hand-edited manifest's plant id), which must
    still name a file inside the folder it is written to."""
    if is_valid_id(value):
        return value
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", value).replace("..", "_").lstrip("._-")[:40]
    return f"{stem or 'id'}-{hashlib.sha256(value.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"
