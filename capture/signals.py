"""Process signals during a capture (`stop_signals`): the first Ctrl-C or SIGTERM (what
`systemctl stop` sends) ends the capture (KeyboardInterrupt, or CaptureStopped: a fault the engine
handles like any other), and every later one is logged and dropped until the capture is over, so
that the safe stop and the stack's marking run to their end. A double-tapped Ctrl-C cut the safe
stop short and left the winches in feed hold with their move queued and the stack unmarked; a
second SIGTERM was taken for a winch controller that did not answer.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator

from capture.errors import CaptureError

logger = logging.getLogger(__name__)

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class CaptureStopped(CaptureError):
    """The process was asked to stop (SIGTERM) during a capture."""


class _StopOnce:
    """A signal handler: the first signal raises, the later ones are only logged."""

    def __init__(self) -> None:
        self.stopping: str | None = None

    def __call__(self, signum: int, _frame) -> None:
        name = signal.Signals(signum).name
        if self.stopping is not None:
            logger.warning("%s again: the capture is already stopping on %s (safe stop, then the stack's marking) "
                           "and ends by itself; SIGKILL ends it now, leaving the devices as they are", name, self.stopping)
            return
        self.stopping = name
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise CaptureStopped(f"stopped by {name}")


_active: _StopOnce | None = None


def stopping(what: str) -> None:
    """The capture has begun to stop on its own (a fault): from now on a Ctrl-C or SIGTERM is
    only logged, so that it cannot cut the safe stop short (no-op outside `stop_signals`)."""
    if _active is not None and _active.stopping is None:
        _active.stopping = what


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """While inside (in the main thread), Ctrl-C and SIGTERM stop the capture once (see the module
    docstring); elsewhere, and in other threads, the signals keep their handlers. Nests: `rig
    scan` holds it around all its captures, and a capture inside shares its once."""
    global _active
    if threading.current_thread() is not threading.main_thread() or _active is not None:
        yield
        return
    _active = _StopOnce()
    previous = {s: signal.signal(s, _active) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():  # None: the previous handler was not set from Python
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        _active = None
