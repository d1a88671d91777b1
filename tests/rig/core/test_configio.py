"""Typed YAML loading: numbers that are not finite, YAML 1.2 exponent floats, files that are not
UTF-8, and the reason an optional section was refused."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from rig.core.configio import build, load_yaml, load_yaml_text
from rig.core.errors import ConfigError


@dataclass(frozen=True)
class _Camera:
    width_mm: float = 6.0

    def __post_init__(self) -> None:
        if not self.width_mm > 0:
            raise ValueError(f"width_mm must be > 0, got {self.width_mm}")


@dataclass(frozen=True)
class _File:
    altitude_m: float = 10.0
    K: np.ndarray | None = None
    camera: _Camera | None = None


def _load(text: str) -> _File:
    return build(_File, load_yaml_text(text, "f.yaml"), "f.yaml")


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf", ".NaN"])
def test_a_number_that_is_not_finite_is_refused_by_key_and_line(value):
    with pytest.raises(ConfigError) as err:
        _load(f"# a mission\naltitude_m: {value}\n")
    assert str(err.value).startswith("f.yaml: altitude_m (line 2): expected a finite number, got"), err.value


def test_an_array_with_a_nan_is_refused():
    with pytest.raises(ConfigError, match=r"f.yaml: K \(line 1\): expected finite numbers"):
        _load("K: [[1, 0], [0, .nan]]\n")
    assert _load("K: [[1, 0], [0, 2]]\n").K.tolist() == [[1, 0], [0, 2]]


def test_exponent_floats_are_numbers_as_in_yaml_1_2():
    assert load_yaml_text("a: 1e9\nb: -2E-3\nc: 1.5e2\nd: '1e9'\ne: 12\nf: .5e1\n", "x") == \
        {"a": 1e9, "b": -2e-3, "c": 150.0, "d": "1e9", "e": 12, "f": 5.0}
    assert _load("altitude_m: 1e2\n").altitude_m == 100.0


def test_a_file_that_is_not_utf8_is_a_config_error(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_bytes(b"altitude_m: 10\n\xff\xfe bad\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not a UTF-8 text file \(byte 15: b'\\xff'\)"):
        load_yaml(path)


def test_an_optional_section_is_refused_with_its_own_reason():
    with pytest.raises(ConfigError) as err:
        _load("camera:\n  width_mm: -1\n")
    assert str(err.value) == "f.yaml: camera.width_mm (line 2): width_mm must be > 0, got -1.0", err.value
    assert _load("camera: null\n").camera is None
    assert _load("camera:\n  width_mm: 4\n").camera == _Camera(4.0)


def test_an_integer_beyond_every_float_is_refused():
    with pytest.raises(ConfigError, match=r"f.yaml: altitude_m \(line 1\): expected a finite number"):
        _load("altitude_m: " + "9" * 400 + "\n")
    with pytest.raises(ConfigError, match=r"f.yaml: K \(line 1\): expected a numeric array"):
        _load("K: [[" + "9" * 400 + ", 0], [0, 1]]\n")


def test_merge_overrides_unhashable_keys_and_deep_nesting(tmp_path):
    """A standard merge override was refused as a duplicate key; a list used as a key and 5000
    nested lists ended in TypeError and RecursionError tracebacks."""
    from rig.core.configio import load_yaml_text

    text = "b: &b {baudrate: 57600, timeout_s: 0.1}\nbackend: {<<: *b, baudrate: 1000000}\n"
    assert load_yaml_text(text, "m.yaml")["backend"] == {"baudrate": 1000000, "timeout_s": 0.1}
    with pytest.raises(ConfigError, match=r"m.yaml: line 2: duplicate key 'baudrate'"):
        load_yaml_text("b: &b {baudrate: 1}\nbackend: {<<: *b, baudrate: 2, baudrate: 3}\n", "m.yaml")
    with pytest.raises(ConfigError, match=r"k.yaml: line 1: a key must be a name or a number, got a list"):
        load_yaml_text("? [a, b]\n: 1\n", "k.yaml")
    with pytest.raises(ConfigError, match=r"d.yaml: invalid YAML: nested too deeply"):
        load_yaml_text("name: " + "[" * 5000 + "]" * 5000 + "\n", "d.yaml")


def test_a_file_that_is_no_mapping_is_named_without_its_whole_text(tmp_path):
    """`rig scan --plan /etc/passwd` (any text file that YAML reads as one string) printed the
    whole file on the error line; the value shown is cut to a readable length."""
    text = " ".join(f"user{k}:x:{k}:{k}::/home/user{k}:/bin/sh" for k in range(200))
    with pytest.raises(ConfigError) as err:
        build(_File, load_yaml_text(text, "f.yaml"), "f.yaml")
    message = str(err.value)
    assert message.startswith("f.yaml: <top level>: expected a mapping of _File fields, got 'user0:x:0:0::/home/user0")
    assert len(message) < 200 and "\n" not in message, message
    with pytest.raises(ConfigError) as err:
        _load("altitude_m: [" + ", ".join(map(str, range(500))) + "]\n")
    assert len(str(err.value)) < 200, err.value
