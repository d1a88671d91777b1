"""Typed YAML loading: YAML mapping -> frozen dataclass, with errors naming file, key and line.

`load_yaml(path)` keeps the line of every key; `build(cls, data, source)` converts a mapping into
an instance of the (possibly nested) frozen dataclass `cls`, rejecting unknown keys and values of
the wrong type. Supported field types: the scalars bool/int/float/str, `X | None`, nested
dataclasses, `tuple[T, ...]`, `tuple[A, B, C]`, `list[T]` (converted to tuple), `dict[str, T]`,
`Literal[...]`, and `numpy.ndarray` (given as nested lists; shapes are checked by the class's own
`__post_init__`). Numbers must be finite: a `.nan` or `.inf` compares false with every limit a
class checks, so it is refused here, by key and line. Exponent floats such as `1e9` or `1.5e2` are
numbers, as YAML 1.2 and every other tool read them, not PyYAML's 1.1 strings.
"""

from __future__ import annotations

import dataclasses
import math
import re
import reprlib
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import numpy as np
import yaml

from rig.core.errors import ConfigError


def _shown(value: Any) -> str:
    """`value` as an error message shows it: its repr, cut short (a whole file read as one string
    by mistake, a list of thousands of numbers, would otherwise be the message)."""
    short = reprlib.Repr()  # Python 3.11 takes the limits as attributes only
    short.maxlevel, short.maxdict, short.maxlist, short.maxtuple, short.maxset = 3, 6, 8, 8, 6
    short.maxstring, short.maxother, short.maxlong = 60, 60, 40
    return short.repr(value)


class _Located(dict):
    """A dict that remembers the 1-based line of each key (`lines[key]`) and its own line."""

    def __init__(self, *args, line: int | None = None, **kw):
        super().__init__(*args, **kw)
        self.lines: dict[str, int] = {}
        self.line = line


class _LineLoader(yaml.SafeLoader):
    pass


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> _Located:
    """A mapping with each key's line; a key written twice is an error, a key a merge (`<<:`)
    brought in may be overridden (flatten_mapping puts the merged pairs first)."""
    explicit = sum(1 for k, _ in node.value if k.tag != "tag:yaml.org,2002:merge")
    loader.flatten_mapping(node)
    merged = len(node.value) - explicit
    out = _Located(line=node.start_mark.line + 1)
    written: set = set()
    for k, (key_node, value_node) in enumerate(node.value):
        key = loader.construct_object(key_node, deep=True)
        line = key_node.start_mark.line + 1
        try:
            hash(key)
        except TypeError:
            raise ConfigError(f"line {line}: a key must be a name or a number, got a {type(key).__name__}") from None
        if k >= merged:
            if key in written:
                raise ConfigError(f"line {line}: duplicate key {key!r}")
            written.add(key)
        out[key] = loader.construct_object(value_node, deep=True)
        out.lines[str(key)] = line
    return out


_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
# YAML 1.2's exponent floats (1e9, 1.5e2, .5E-3): SafeLoader's 1.1 rules read them as text unless they
# have both a dot and an exponent sign
_LineLoader.add_implicit_resolver("tag:yaml.org,2002:float",
                                  re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
                                  list("-+.0123456789"))


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML text; syntax errors become `ConfigError` naming `source` and the line."""
    try:
        return yaml.load(text, Loader=_LineLoader)  # noqa: S506 - SafeLoader subclass
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{source}: invalid YAML: nested too deeply for a configuration file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{source}:{where}: invalid YAML: {problem}") from None


def load_yaml(path: str | Path) -> Any:
    """Read and parse a YAML file (see `load_yaml_text`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.object[exc.start:exc.start + 1]!r}); "
                          "a YAML file is UTF-8 text") from None
    return load_yaml_text(text, str(path))


def _where(source: str, key_path: str, data: Any, key: str | None) -> str:
    line = None
    if isinstance(data, _Located):
        line = data.lines.get(key) if key is not None else data.line
    return f"{source}: {key_path}" + (f" (line {line})" if line else "")


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, source: str, key_path: str, parent: Any, key: str | None) -> Any:
    origin = get_origin(tp)
    where = lambda: _where(source, key_path, parent, key)  # noqa: E731
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, source, key_path, parent, key)
            except ConfigError as exc:
                errors.append(str(exc))
        if len(errors) == 1:  # `X | None` given something that is not None: X's own reason, which names the key
            raise ConfigError(errors[0])
        raise ConfigError(f"{where()}: expected {_type_name(tp)}, got {_shown(value)}")
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(f"{where()}: expected one of {', '.join(map(repr, choices))}, got {_shown(value)}")
        return value
    if dataclasses.is_dataclass(tp):
        return build(tp, value, source, key_path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where()}: expected true or false, got {_shown(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where()}: expected an integer, got {_shown(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where()}: expected a number, got {_shown(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer beyond every float
            raise ConfigError(f"{where()}: expected a finite number, got {value!r:.40}") from None
        if not math.isfinite(number):
            raise ConfigError(f"{where()}: expected a finite number, got {_shown(value)}")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where()}: expected a string, got {_shown(value)}")
        return value
    if tp is np.ndarray:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ConfigError(f"{where()}: expected a numeric array, got {_shown(value)}") from None
        if arr.dtype == object:
            raise ConfigError(f"{where()}: expected a rectangular numeric array, got {_shown(value)}")
        if not np.isfinite(arr).all():
            raise ConfigError(f"{where()}: expected finite numbers, got {_shown(value)}")
        return arr
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where()}: expected a list, got {_shown(value)}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where()}: expected a list of {len(args)} items, got {len(value)}")
            return tuple(
                _convert(a, v, source, f"{key_path}[{i}]", parent, key) for i, (a, v) in enumerate(zip(args, value))
            )
        item_tp = args[0] if args else Any
        return tuple(_convert(item_tp, v, source, f"{key_path}[{i}]", parent, key) for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where()}: expected a mapping, got {_shown(value)}")
        _, val_tp = get_args(tp) or (str, Any)
        return {
            str(k): _convert(val_tp, v, source, f"{key_path}.{k}", value, str(k)) for k, v in value.items()
        }
    raise ConfigError(f"{where()}: unsupported field type {_type_name(tp)}")


def build(cls: type, data: Any, source: str, key_path: str = "") -> Any:
    """Build dataclass `cls` from mapping `data`. Missing fields take their defaults; unknown keys,
    missing required keys and wrong types raise `ConfigError` naming `source`, the key and line.
    A `ValueError` raised by the class's own `__post_init__` is re-raised as `ConfigError` with
    the same location."""
    label = key_path or "<top level>"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {label}: expected a mapping of {cls.__name__} fields, got {_shown(data)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{_where(source, _join(key_path, key), data, str(key))}: unknown key {key!r} (expected one of: {known})")
    kwargs = {}
    for name, field in fields.items():
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], source, _join(key_path, name), data, name)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{_where(source, label, data, None)}: missing required key {name!r}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        key = _named_key(str(exc), data)
        where = _where(source, label, data, None) if key is None else _where(source, _join(key_path, key), data, key)
        raise ConfigError(f"{where}: {exc}") from None


def _named_key(message: str, data: dict) -> str | None:
    """The key of `data` that a `__post_init__` message names first (so the error points at the
    key's own line, not the section's), or None."""
    best = None
    for key in data:
        m = re.search(rf"(?<![\w.]){re.escape(str(key))}(?!\w)", message)
        if m and (best is None or m.start() < best[0]):
            best = (m.start(), str(key))
    return None if best is None else best[1]


def _join(prefix: str, key: Any) -> str:
    return f"{prefix}.{key}" if prefix else str(key)


def to_plain(obj: Any, finite: bool = False) -> Any:
    """Dataclass tree -> plain YAML/JSON-able Python values (tuples to lists, arrays to lists);
    finite: NaN and infinities become None (strict JSON has neither)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name), finite) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        return to_plain(obj.tolist(), finite) if finite else obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [to_plain(v, finite) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_plain(v, finite) for k, v in obj.items()}
    if isinstance(obj, np.generic):
        obj = obj.item()
    if finite and isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
