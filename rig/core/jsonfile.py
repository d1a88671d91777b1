"""Reading a JSON document that must be an object, with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def is_one_of(value: Any, kinds: type | tuple[type, ...]) -> bool:
    """Whether the JSON `value` is one of `kinds`, a bool counting as an int only when `bool` is
    named (Python's True is an int, JSON's true is no number)."""
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    return isinstance(value, kinds) and (not isinstance(value, bool) or bool in kinds)


def read_json_object(path: Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """The JSON object (`what`, for the message) at `path`; `error` naming the file when it cannot
    be read, is not UTF-8 JSON, or is not an object at the top level."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{path}: cannot read {what}: {exc}") from None
    if not isinstance(data, dict):
        raise error(f"{path}: {what} must be a JSON object at the top level, got {type(data).__name__}")
    return data
