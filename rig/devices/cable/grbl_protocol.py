"""The Grbl 1.1 / grblHAL wire protocol, pure (no I/O): realtime bytes, the error and alarm code
tables, the `<...>` status report parser and the errors a reply maps to.

Code tables: Grbl v1.1 error and alarm codes (grbl doc/markdown/error_codes.md and the gnea
wiki); alarms 10 and 11 are grblHAL additions.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig.core.errors import DeviceError, HardwareFault

GRBL_AXES = "XYZABC"  # grbl's axis order: index i uses settings $100+i, $110+i, $120+i, $130+i
SOFT_RESET = b"\x18"
STATUS_QUERY = b"?"
FEED_HOLD = b"!"
CYCLE_START = b"~"
JOG_CANCEL = b"\x85"
MAX_LINE_CHARS = 80  # grbl's LINE_BUFFER_SIZE; longer lines are rejected with error:11
BUSY_STATES = ("Run", "Hold", "Jog", "Home", "Door")  # states in which grbl may withhold a line's `ok`

ERROR_MESSAGES: dict[int, str] = {
    1: "expected command letter: G-code words consist of a letter and a value; letter not found",
    2: "bad number format: missing or invalid numeric value",
    3: "invalid statement: '$' system command not recognized or supported",
    4: "value < 0: negative value received for an expected positive value",
    5: "setting disabled: homing cycle is not enabled via settings",
    6: "value < 3 usec: minimum step pulse time must be greater than 3 usec",
    7: "EEPROM read fail: reset and restored to default values",
    8: "not idle: '$' command cannot be used unless Grbl is IDLE",
    9: "G-code lock: G-code locked out during alarm or jog state",
    10: "homing not enabled: soft limits cannot be enabled without homing",
    11: "line overflow: max characters per line exceeded, line not executed",
    12: "step rate > 30 kHz: '$' setting value exceeds the maximum step rate",
    13: "check door: safety door detected as opened",
    14: "line length exceeded: build info or startup line too long",
    15: "travel exceeded: jog target exceeds machine travel, command ignored",
    16: "invalid jog command: no '=' or contains prohibited g-code",
    17: "setting disabled laser: laser mode requires PWM output",
    20: "unsupported command: unsupported or invalid g-code command in block",
    21: "modal group violation: more than one g-code command from the same modal group",
    22: "undefined feed rate: feed rate has not yet been set or is undefined",
    23: "invalid gcode ID:23: g-code command requires an integer value",
    24: "invalid gcode ID:24: two g-code commands that both require XYZ axis words",
    25: "invalid gcode ID:25: a g-code word was repeated in the block",
    26: "invalid gcode ID:26: command requires XYZ axis words, none detected",
    27: "invalid gcode ID:27: N line number out of range 1 - 9,999,999",
    28: "invalid gcode ID:28: command missing required P or L value words",
    29: "invalid gcode ID:29: unsupported work coordinate system (G59.1-G59.3)",
    30: "invalid gcode ID:30: G53 requires G0 or G1 motion mode",
    31: "invalid gcode ID:31: unused axis words in block while G80 is active",
    32: "invalid gcode ID:32: G2/G3 arc without axis words in the selected plane",
    33: "invalid gcode ID:33: motion command has an invalid target",
    34: "invalid gcode ID:34: arc radius definition error",
    35: "invalid gcode ID:35: arc offset definition missing IJK word in the plane",
    36: "invalid gcode ID:36: unused, leftover g-code words in the block",
    37: "invalid gcode ID:37: G43.1 offset applied to a non-configured axis",
    38: "invalid gcode ID:38: tool number greater than max supported value",
}

ALARM_MESSAGES: dict[int, str] = {
    1: "hard limit triggered; machine position likely lost, re-homing recommended",
    2: "soft limit: motion target exceeds machine travel; position retained, alarm may be unlocked",
    3: "abort during cycle: reset while in motion; position likely lost, re-homing recommended",
    4: "probe fail: probe not in the expected initial state before the probe cycle",
    5: "probe fail: probe did not contact the workpiece within the programmed travel",
    6: "homing fail: the active homing cycle was reset",
    7: "homing fail: safety door opened during the homing cycle",
    8: "homing fail: pull-off travel failed to clear the limit switch",
    9: "homing fail: could not find the limit switch within the search distance",
    10: "e-stop asserted (grblHAL)",
    11: "homing required (grblHAL): execute homing ($H) to continue",
}

# Alarms after which the controller's position is still the base's: 2 (soft limit: the motion was
# held before the target), 4 and 5 (a probe cycle's failures, motion stopped as planned) and 11
# (grblHAL's "homing required", at power-up, or after the reset that follows a lost position:
# the capture layer's record tells which). Every other alarm, known or not (1 hard limit, 3 reset
# in motion, 6-9 homing failed, 10 e-stop, grblHAL's 12-18: limits engaged, motor fault, ...), is
# taken to have lost it: homing where the base then hangs would set a wrong reference.
POSITION_KEPT_ALARMS = frozenset({2, 4, 5, 11})


def loses_position(code: int | None) -> bool:
    """Whether ALARM:`code` leaves the controller's position no longer the base's (None: no alarm)."""
    return code is not None and code not in POSITION_KEPT_ALARMS


ALARM_SUBSTATE_BIT = 1 << 10  # grblHAL $10 bit: the status report says Alarm:N, not just Alarm

STATES = ("Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep", "Tool")
GREETING = re.compile(r"^Grbl(HAL)?\s+\S+\s+\[")


def error_message(code: int) -> str:
    return ERROR_MESSAGES.get(code, "unknown error code")


def alarm_message(code: int) -> str:
    return ALARM_MESSAGES.get(code, "unknown alarm code")


class GrblError(DeviceError):
    """The controller answered a line with `error:N`; `code` is N."""


class GrblAlarm(HardwareFault):
    """The controller is in (or reported) `ALARM:N`; `code` is N (None if not reported)."""


@dataclass(frozen=True, slots=True)
class WinchSpec:
    """One winch: drum radius (m) and motor counts (steps) per metre of cable."""

    drum_radius_m: float
    counts_per_m: float

    def __post_init__(self) -> None:
        if not (self.drum_radius_m > 0 and math.isfinite(self.drum_radius_m)):
            raise ValueError(f"drum_radius_m must be > 0, got {self.drum_radius_m}")
        if not (self.counts_per_m > 0 and math.isfinite(self.counts_per_m)):
            raise ValueError(f"counts_per_m must be > 0, got {self.counts_per_m}")

    @property
    def steps_per_mm(self) -> float:
        """grbl $100.. value for this winch's axis."""
        return self.counts_per_m / 1000.0

    @property
    def counts_per_rev(self) -> float:
        return self.counts_per_m * 2.0 * math.pi * self.drum_radius_m


@dataclass(frozen=True, slots=True, eq=False)
class GrblStatus:
    """A parsed realtime status report.

    state: one of `STATES`; substate: the number after ':' (e.g. Hold:0) or None.
    mpos_mm / wpos_mm: (n_axes,) float64 machine / work positions of the driver's axes (mm).
    feed_mm_min: current feed rate (FS: or F: field) or None. raw: the report line.
    """

    state: str
    substate: int | None
    mpos_mm: np.ndarray
    wpos_mm: np.ndarray
    feed_mm_min: float | None
    raw: str

    @property
    def is_idle(self) -> bool:
        return self.state == "Idle"


def _floats(text: str, what: str, line: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise DeviceError(f"winch controller status {line!r}: bad {what} field {text!r}") from None


def parse_status(line: str, axis_indices: Sequence[int], wco_mm: np.ndarray | None) -> tuple[GrblStatus, np.ndarray]:
    """Parse "<Idle|MPos:1.000,2.000,3.000,4.000|FS:0,0>" for the grbl axes `axis_indices`.

    `wco_mm` is the last known work coordinate offset (all grbl axes; None = unknown, zero);
    returns the status and the (possibly updated) WCO. MPos = WPos + WCO.
    """
    if not (line.startswith("<") and line.endswith(">")):
        raise DeviceError(f"winch controller status {line!r} is not a <...> report")
    fields = line[1:-1].split("|")
    state, _, sub = fields[0].partition(":")
    if state not in STATES:
        raise DeviceError(f"winch controller status {line!r}: unknown state {state!r}")
    substate = int(sub) if sub.isdigit() else None
    mpos = wpos = None
    feed = None
    wco = wco_mm
    for field in fields[1:]:
        key, _, value = field.partition(":")
        if key == "MPos":
            mpos = np.array(_floats(value, key, line))
        elif key == "WPos":
            wpos = np.array(_floats(value, key, line))
        elif key == "WCO":
            wco = np.array(_floats(value, key, line))
        elif key in ("FS", "F"):
            feed = _floats(value, key, line)[0]
    if mpos is None and wpos is None:
        raise DeviceError(f"winch controller status {line!r} has neither MPos nor WPos")
    n = len(mpos if mpos is not None else wpos)
    offset = np.zeros(n) if wco is None or len(wco) != n else wco
    if mpos is None:
        mpos = wpos + offset
    else:
        wpos = mpos - offset
    idx = list(axis_indices)
    if max(idx) >= n:
        raise DeviceError(f"winch controller status {line!r} reports {n} axes, driver needs {max(idx) + 1}")
    status = GrblStatus(state, substate, mpos[idx].copy(), wpos[idx].copy(), feed, line)
    status.mpos_mm.setflags(write=False)
    status.wpos_mm.setflags(write=False)
    return status, wco



def reply_code(line: str, name: str) -> int:
    """N of an `error:N` / `ALARM:N` reply from the device called `name`."""
    try:
        return int(line.split(":", 1)[1])
    except (IndexError, ValueError):
        raise DeviceError(f"{name}: malformed reply {line!r}") from None
