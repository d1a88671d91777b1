"""Exceptions of the missions package: one root, `MissionError`; each subclass also inherits the
builtin that best matches it."""

from __future__ import annotations

from rig.core.errors import RigError


class MissionError(RigError):
    """Root of every error raised by the `missions` package."""


class MissionFileError(ValueError, MissionError):
    """A mission, .plan, WPL or KML file is malformed; the message names the file, key and line."""


class PlanningError(ValueError, MissionError):
    """The survey cannot be planned (self-intersecting polygon, spacing larger than the area, ...)."""


class LinkTimeout(TimeoutError, MissionError):
    """The vehicle did not answer within the protocol's timeout (after the retries)."""


class LinkLost(ConnectionError, MissionError):
    """The MAVLink link dropped (nothing from the vehicle, not even its heartbeat) during an operation."""
