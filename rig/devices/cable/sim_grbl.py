"""A simulated grblHAL winch controller on a pty, so the real driver runs against it.

`SimGrblController` serves the Grbl 1.1 protocol on a pty (`port_name`) from one thread:
realtime bytes anywhere in the stream (`?` status, `!` feed hold, `~` cycle start, 0x18 soft
reset, 0x85 jog cancel); lines: G-code (G0 G1 G20 G21 G90 G91 G94 G17 G54, X Y Z A, F), `$$`,
`$H`, `$X`, `$I`, `$G`, `$J=` jogs and `$N=value` writes, each answered `ok` / `error:N`.

Behaviour follows grbl: it powers up in Alarm (homing enabled, "[MSG:'$H'|'$X' to unlock]");
G-code in Alarm is refused with error:9; motion blocks go into a 15-block planner (the `ok`
is held back while it is full) and run with grbl's acceleration planning (`sim_grbl_motion`);
a feed hold decelerates along the path (Hold:1, then Hold:0 at rest); a reset during motion
gives ALARM:3 and stops the steps at once.

Homing is the cable robot's parking-fixture cycle: the base rests in its fixture with every
cable a little slack (`park_slack_mm`); `$H` reels all four winches in together (positive
direction, grbl's default) until each cable's tension switch trips (cable taut against the held
base), then pays out the pull-off `$27` (a base hanging away from the fixture keeps its cables
taut, so the switches trip at once there: a wrong reference). MPos is then set as grbl does:
minus the pull-off, or zero when built with HOMING_FORCE_SET_ORIGIN (`force_set_origin`).
With `$20=1` (which needs `$22=1`, else error:10) targets must lie in [-$130.., 0] per axis (the
default homing direction; the same window in both builds): a G-code target outside feed-holds
the motion, then raises ALARM:2; a jog outside is error:15. Hard/soft limit alarms lock the
controller until a soft reset (lines are ignored; `?` is still answered, as grblHAL does).

Simulated time runs `time_scale` times faster than wall time. Axis positions are quantised to
whole steps of $100..$103. Optional encoder noise (std `encoder_noise_mm`, from the injected
`rng`) is added only to the reported MPos. Test hooks are the `sim_*` methods.
"""

from __future__ import annotations

import logging
import os
import re
import select
import threading
import time
from collections import deque
from collections.abc import Sequence

import numpy as np

from rig.devices.cable.sim_grbl_gcode import Modal, parse_block
from rig.devices.cable.sim_grbl_motion import N_AXES, AxisMotion, axis_settings
from rig.devices.sim_pty import PtyDevice

logger = logging.getLogger(__name__)

PLANNER_BLOCKS = 15
GREETING = "GrblHAL 1.1f ['$' or '$HELP' for help]"
UNLOCK_MSG = "[MSG:'$H'|'$X' to unlock]"


class SimGrblController(PtyDevice):
    """Simulated 4-axis grblHAL controller. Use `start()`/`close()` or as a context manager."""

    def __init__(
        self,
        steps_per_mm: Sequence[float] = (80.0,) * N_AXES,
        *,
        max_rate_mm_min: Sequence[float] = (6000.0,) * N_AXES,
        accel_mm_s2: Sequence[float] = (200.0,) * N_AXES,
        max_travel_mm: Sequence[float] = (2000.0,) * N_AXES,
        time_scale: float = 1.0,
        homing_time_s: float = 2.0,
        encoder_noise_mm: float = 0.0,
        rng: np.random.Generator | None = None,
        homing_enabled: bool = True,
        soft_limits: bool = True,
        homing_pulloff_mm: float = 1.0,
        force_set_origin: bool = False,
        park_slack_mm: float = 3.0,
    ) -> None:
        if not time_scale >= 1.0:
            raise ValueError(f"time_scale must be >= 1, got {time_scale}")
        if encoder_noise_mm < 0:
            raise ValueError(f"encoder_noise_mm must be >= 0, got {encoder_noise_mm}")
        if encoder_noise_mm > 0 and rng is None:
            raise ValueError("encoder noise needs an injected numpy Generator (rng)")
        if park_slack_mm < 0 or (soft_limits and not homing_enabled):
            raise ValueError(f"need park_slack_mm >= 0 (got {park_slack_mm}) and, for soft limits ($20=1), "
                             "homing enabled ($22=1)")
        self._settings = axis_settings(steps_per_mm, max_rate_mm_min, accel_mm_s2, max_travel_mm)
        # $10 = 1025: machine position and (grblHAL) the alarm substate in the status report
        self._settings.update({0: 10.0, 1: 25.0, 10: 1025.0, 20: float(soft_limits), 21: 0.0, 22: float(homing_enabled)})
        self._settings.update({23: 0.0, 24: 100.0, 25: 1000.0, 26: 250.0, 27: float(homing_pulloff_mm)})
        self._force_origin = bool(force_set_origin)
        self._slack_mm = float(park_slack_mm)
        self._trip_mm = np.full(N_AXES, self._slack_mm)  # machine position of each cable's fixture length
        self._home_extra_mm = np.zeros(N_AXES)
        self._time_scale = float(time_scale)
        self._homing_time_s = float(homing_time_s)
        self._noise_mm = float(encoder_noise_mm)
        self._rng = rng
        super().__init__()
        self._lock = threading.RLock()
        # machine state
        self._motion = AxisMotion(self._settings)
        self._state = "Alarm" if homing_enabled else "Idle"
        self._alarm_code: int | None = 11 if homing_enabled else None  # grblHAL: homing required at power-up
        self._critical = False  # hard/soft limit: locked until soft reset
        self._after_hold: str | None = None  # at rest after the hold: "soft_limit" or "jog_cancel"
        self._home_until: float | None = None
        self._rx_line = bytearray()
        self._lines: deque[bytes] = deque()
        self._drop_replies = 0
        self._pending_alarm: int | None = None
        self._status_count = 0
        self._modal = Modal()

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> SimGrblController:
        """Open the pty and serve it from a thread; a no-op once started."""
        if self._thread is not None:
            return self
        port = self._open_port()
        self._t0_wall = time.monotonic()
        self._stop.clear()
        self._start_thread(self._run, "sim-grbl")
        logger.debug("sim grbl on %s", port.name)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._lock:
            if self._port is not None:
                self._port.close()

    # -- hooks ---------------------------------------------------------------------------------
    def sim_true_axes_mm(self) -> np.ndarray:
        """(4,) true axis positions (mm), without encoder noise."""
        with self._lock:
            self._advance(self._now())
            return self._motion.pos_mm.copy()

    def sim_true_payout_mm(self) -> np.ndarray:
        """(4,) cable paid out (mm) beyond each cable's taut length in the parking fixture: the
        winches' physical state, independent of the machine-coordinate origin."""
        with self._lock:
            self._advance(self._now())
            return self._trip_mm - self._motion.pos_mm

    def sim_speed_mm_s(self) -> float:
        """Current speed along the planned path (mm/s)."""
        with self._lock:
            self._advance(self._now())
            return self._motion.speed_mm_s

    def sim_state(self) -> str:
        with self._lock:
            self._advance(self._now())
            return self._state_text()

    def sim_disconnect(self) -> None:
        """Pull the cable: close the pty so the driver's port fails."""
        with self._lock:
            if self._port is not None:
                self._port.disconnect()

    def sim_drop_replies(self, n: int) -> None:
        """Swallow the next `n` line replies (`ok` / `error:N`)."""
        with self._lock:
            self._drop_replies += int(n)

    def sim_raise_alarm(self, code: int) -> None:
        """Raise ALARM:`code` now (1 = hard limit: stops motion and locks until reset)."""
        with self._lock:
            self._pending_alarm = int(code)

    # -- time and motion -----------------------------------------------------------------------
    def _now(self) -> float:
        return (time.monotonic() - self._t0_wall) * self._time_scale

    def _advance(self, now: float) -> None:
        if self._home_until is not None and now >= self._home_until:
            self._home_until = None
            pulloff = self._settings[27]
            origin = np.zeros(N_AXES) if self._force_origin else np.full(N_AXES, -pulloff)
            self._motion.pos_mm = self._motion.quantise(origin)
            self._trip_mm = self._motion.pos_mm + pulloff + self._home_extra_mm  # pull-off paid out past the trip
            self._state = "Idle"
            self._alarm_code = None
            self._reply(b"ok")
        if self._state not in ("Run", "Jog", "Hold"):
            self._motion.advance(now)  # keeps its clock
            return
        running = self._motion.advance(now)
        if self._state != "Hold":
            self._set_running(running)
        elif self._motion.at_rest and self._after_hold is not None:
            after, self._after_hold = self._after_hold, None
            if after == "soft_limit":
                self._alarm(2, critical=True)
            else:  # jog cancel: the rest of the jog is flushed
                self._motion.stop()
                self._state = "Idle"

    def _set_running(self, jog: bool | None) -> None:
        """State after the axes started or ran a block (`jog` its flag) or ran dry (None)."""
        self._state = "Idle" if jog is None else ("Jog" if jog else "Run")

    # -- output --------------------------------------------------------------------------------
    def _send(self, text: str | bytes) -> None:
        data = text.encode("ascii") if isinstance(text, str) else text
        if self._port is not None:
            self._port.write(data + b"\r\n")

    def _reply(self, text: bytes | str) -> None:
        """A line reply (ok / error:N), subject to `sim_drop_replies`."""
        if self._drop_replies > 0:
            self._drop_replies -= 1
            logger.debug("sim grbl: dropped reply %r", text)
            return
        self._send(text)

    def _error(self, code: int) -> None:
        self._reply(f"error:{code}")

    def _alarm(self, code: int, critical: bool) -> None:
        self._motion.stop()
        self._home_until = None
        self._after_hold = None
        self._state = "Alarm"
        self._alarm_code = code
        self._send(f"ALARM:{code}")
        if critical:
            self._critical = True
            self._send("[MSG:Reset to continue]")

    def _state_text(self) -> str:
        if self._state == "Hold":
            return "Hold:0" if self._motion.at_rest else "Hold:1"
        return self._state

    def _status_report(self) -> None:
        mpos = self._motion.pos_mm.copy()
        if self._noise_mm > 0:
            mpos = mpos + self._rng.normal(0.0, self._noise_mm, N_AXES)
        feed = self._motion.speed_mm_s * 60.0
        state = self._state_text()
        if state == "Alarm" and self._alarm_code is not None and int(self._settings[10]) & 1 << 10:  # $10 bit 10
            state = f"Alarm:{self._alarm_code}"  # grblHAL's alarm substate
        fields = [state, "MPos:" + ",".join(f"{v:.3f}" for v in mpos), f"FS:{feed:.0f},0"]
        if self._status_count % 10 == 0:
            fields.append("WCO:" + ",".join("0.000" for _ in range(N_AXES)))
        self._status_count += 1
        self._send("<" + "|".join(fields) + ">")

    # -- realtime ------------------------------------------------------------------------------
    def _realtime(self, byte: int, now: float) -> bool:
        if byte == 0x3F:  # ?
            self._status_report()
        elif byte == 0x18:
            self._soft_reset()
        elif self._critical:
            return byte in (0x21, 0x7E, 0x85)
        elif byte == 0x21:  # !
            if self._state in ("Run", "Jog", "Idle"):
                self._motion.hold()
                self._state = "Hold"
        elif byte == 0x7E:  # ~
            if self._state == "Hold" and self._motion.at_rest and self._after_hold is None:
                self._set_running(self._motion.release(now))
        elif byte == 0x85:  # jog cancel: decelerate to a stop, then flush the jog
            if self._state == "Jog":
                self._motion.hold()
                self._state = "Hold"
                self._after_hold = "jog_cancel"
        else:
            return False
        return True

    def _soft_reset(self) -> None:
        moving = self._state in ("Run", "Jog", "Home") or (self._state == "Hold" and not self._motion.at_rest)
        was_homing = self._state == "Home"
        self._motion.stop()
        self._home_until = None
        self._after_hold = None
        self._critical = False
        self._lines.clear()
        self._rx_line.clear()
        if moving:
            code = 6 if was_homing else 3
            self._state = "Alarm"
            self._alarm_code = code
            self._send(f"ALARM:{code}")
        elif self._state != "Alarm":
            self._state = "Idle"
        elif self._settings[22] and self._alarm_code not in (None, 2, 11):
            # grblHAL: the reset after a lost position clears the homed flags, so the controller
            # comes back asking for homing (Alarm:11), no longer saying which alarm lost it
            self._alarm_code = 11
        self._modal = Modal()
        self._send(b"")
        self._send(GREETING)
        if self._state == "Alarm":
            self._send(UNLOCK_MSG)

    # -- lines ---------------------------------------------------------------------------------
    def _busy(self) -> bool:
        """True while the next line must wait (homing, or the planner is full)."""
        return self._home_until is not None or len(self._motion.queue) >= PLANNER_BLOCKS

    def _line(self, raw: bytes) -> None:
        text = raw.decode("ascii", errors="replace")
        text = re.sub(r"\([^)]*\)", "", text).split(";", 1)[0]
        line = "".join(text.split()).upper()
        if self._critical:
            logger.debug("sim grbl: locked after a limit alarm, ignoring %r", line)
            return
        if len(raw) > 80:
            self._error(11)
        elif not line:
            self._reply(b"ok")
        elif line.startswith("$"):
            self._system(line)
        else:
            self._gcode(line, jog=False)

    def _system(self, line: str) -> None:
        idle_like = self._state in ("Idle", "Alarm")
        if line == "$$":
            if not idle_like:
                return self._error(8)
            for key in sorted(self._settings):
                value = self._settings[key]
                self._send(f"${key}={value:.3f}" if key >= 100 else f"${key}={value:g}")
            return self._reply(b"ok")
        if line == "$H":
            if not self._settings[22]:
                return self._error(5)
            if not idle_like:
                return self._error(8)
            self._state = "Home"
            # seek in at $25 to the switches, pull off and locate again at $24, pull off at $25
            payout = self._trip_mm - self._motion.pos_mm
            pulloff, seek, locate = self._settings[27], self._settings[25] / 60.0, self._settings[24] / 60.0
            # away from the fixture the cables carry the base: every switch trips at once, there
            self._home_extra_mm = np.where(payout > self._slack_mm + pulloff + 5.0, payout, 0.0)
            slack = float(np.max(np.clip(payout - self._home_extra_mm, 0.0, None)))
            cycle_s = (slack + 2.0 * pulloff) / seek + pulloff / locate
            self._home_until = self._now() + self._homing_time_s + cycle_s
            return  # the ok comes when homing has finished
        if line == "$X":
            if not idle_like:
                return self._error(8)
            if self._state == "Alarm":
                self._state = "Idle"
                self._alarm_code = None
                self._send("[MSG:Caution: Unlocked]")
            return self._reply(b"ok")
        if line == "$I":
            self._send("[VER:1.1f.sim:]")
            self._send("[OPT:VL,35,1024,4]")
            return self._reply(b"ok")
        if line == "$G":
            m = self._modal
            g = f"G{m.motion} G54 G17 {'G21' if m.mm_per_unit == 1.0 else 'G20'} {'G90' if m.absolute else 'G91'} G94"
            self._send(f"[GC:{g} M5 M9 T0 F{(m.feed_mm_min or 0) / m.mm_per_unit:g} S0]")
            return self._reply(b"ok")
        if line.startswith("$J="):
            return self._gcode(line[3:], jog=True)
        match = re.fullmatch(r"\$(\d+)=([-+]?\d*\.?\d+)", line)
        if match:
            if not idle_like:
                return self._error(8)
            key = int(match.group(1))
            if key not in self._settings:
                return self._error(3)
            if key == 20 and float(match.group(2)) and not self._settings[22]:
                return self._error(10)  # soft limits need homing enabled
            self._settings[key] = float(match.group(2))
            return self._reply(b"ok")
        return self._error(3)

    def _gcode(self, line: str, jog: bool) -> None:
        if self._state == "Alarm" or (self._state == "Jog" and not jog):
            return self._error(9)
        if jog and self._state not in ("Idle", "Jog"):
            return self._error(8)
        block = parse_block(line, self._modal, jog)
        if isinstance(block, int):
            return self._error(block)
        if not jog:  # modal state changes even without motion
            self._modal = block.modal
        if not block.axes:
            return self._error(26) if jog else self._reply(b"ok")
        if block.linear and not block.feed_mm_min:
            return self._error(22)
        start = self._motion.planned_end()
        target = self._motion.quantise(np.array(block.target_mm(start.tolist())))
        if self._settings[20]:
            travel = np.array([self._settings[130 + i] for i in range(N_AXES)])
            if np.any(target > 1e-9) or np.any(target < -travel - 1e-9):
                if jog:
                    return self._error(15)
                if self._state == "Idle":
                    return self._alarm(2, critical=True)
                self._motion.hold()  # grbl: feed hold, then the alarm once at rest
                self._state = "Hold"
                self._after_hold = "soft_limit"
                return
        delta = target - start
        if np.linalg.norm(delta) > 0:
            rate = self._motion.rate(delta, block.feed_mm_min if block.linear else None)
            if self._motion.push(target, rate, jog, self._now()) and self._state == "Idle":
                self._state = "Jog" if jog else "Run"
        self._reply(b"ok")

    # -- thread --------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = None if self._port is None else self._port.master
            if master is None:
                time.sleep(0.005)
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.002)
                data = os.read(master, 4096) if ready else b""
            except (OSError, ValueError):
                data = b""
                time.sleep(0.005)
            with self._lock:
                now = self._now()
                self._advance(now)
                if self._pending_alarm is not None:
                    code, self._pending_alarm = self._pending_alarm, None
                    self._alarm(code, critical=code == 1)
                for byte in data:
                    if self._realtime(byte, now):
                        continue
                    if byte in (0x0A, 0x0D):
                        self._lines.append(bytes(self._rx_line))
                        self._rx_line.clear()
                    elif byte >= 0x20:
                        self._rx_line.append(byte)
                while self._lines and not self._busy():
                    self._line(self._lines.popleft())
                    self._advance(self._now())
