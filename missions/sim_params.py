"""The simulated vehicle's parameters and the MAVLink parameter protocol it answers, as ArduPilot
does: PARAM_REQUEST_LIST (every parameter, one PARAM_VALUE each), PARAM_REQUEST_READ (by name, or
by index when it is not -1) and PARAM_SET (set, then PARAM_VALUE with the value now held; a name it
does not know is ignored, as ArduPilot ignores it, so the ground station's read-back times out).
Integer parameters are sent as float values with their MAV_PARAM_TYPE, as ArduPilot sends them.

The table holds what the sim acts on (the geofence's FENCE_* parameters, `sim_fence`); a test or
`rig sim vehicle --param` gives other starting values, as SITL's defaults file does.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

from missions.link import mavlink
from missions.sim_fence import FENCE_PARAMS

logger = logging.getLogger(__name__)

INTEGER_PARAMS = {"FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION"}  # INT8 on ArduPilot; the others are REAL32


class SimParams:
    """Name -> value (float). `values` is live: the fence reads it on every check."""

    def __init__(self, initial: Mapping[str, float] | None = None) -> None:
        self.values: dict[str, float] = dict(FENCE_PARAMS)
        for name, value in (initial or {}).items():
            if name not in self.values:
                raise ValueError(f"sim vehicle parameter {name!r} is not one it has "
                                 f"(it has {', '.join(sorted(self.values))})")
            self.values[name] = self._coerce(name, value)
        self._names = sorted(self.values)

    def _coerce(self, name: str, value: float) -> float:
        value = float(value)
        return float(round(value)) if name in INTEGER_PARAMS else value

    def _value_msg(self, name: str):
        kind = mavlink.MAV_PARAM_TYPE_INT8 if name in INTEGER_PARAMS else mavlink.MAV_PARAM_TYPE_REAL32
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), self.values[name], kind, len(self._names),
                                                   self._names.index(name))

    def handle(self, msg) -> tuple[list, str | None]:
        """Answer one PARAM_* message: (replies, the name of a parameter it set or None)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._value_msg(name) for name in self._names], None
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\0")
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                return ([self._value_msg(self._names[msg.param_index])]
                        if msg.param_index < len(self._names) else []), None
            return ([self._value_msg(name)] if name in self.values else []), None
        if kind == "PARAM_SET":
            if name not in self.values:
                logger.info("sim vehicle: PARAM_SET of unknown parameter %r ignored", name)
                return [], None
            self.values[name] = self._coerce(name, msg.param_value)
            logger.info("sim vehicle: %s = %g", name, self.values[name])
            return [self._value_msg(name)], name
        return [], None
