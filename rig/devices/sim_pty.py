"""A pseudo-terminal standing in for a serial port, so a real driver can talk to a simulated device.

The driver opens `PtyPort.name` (the slave path) with pyserial or dynamixel-sdk as it would a USB
adapter; the simulated device reads and writes the master end. The slave is put in raw mode so
no byte is translated or echoed. `disconnect()` pulls the cable: the driver's next read or write
fails as with an unplugged adapter. `PtyDevice` is the lifecycle the simulated serial devices
share: a pty opened by `start()`, served by one thread.
"""

from __future__ import annotations

import logging
import os
import threading
import tty
from collections.abc import Callable

from rig.core.errors import RigError

logger = logging.getLogger(__name__)


class PtyPort:
    """One open pty pair (created by the constructor; `close()` releases it, twice is harmless)."""

    def __init__(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.name = os.ttyname(self._slave)

    @property
    def master(self) -> int | None:
        """The simulated device's end (None once disconnected or closed)."""
        return self._master

    def write(self, data: bytes) -> None:
        """Send `data` to the driver; dropped without error once the port is disconnected."""
        if self._master is None:
            return
        try:
            os.write(self._master, data)
        except OSError as exc:
            logger.debug("pty %s: write failed: %s", self.name, exc)

    def disconnect(self) -> None:
        """Close both ends held here, so the port vanishes under the driver."""
        for name in ("_master", "_slave"):
            fd = getattr(self, name)
            if fd is not None:
                setattr(self, name, None)
                try:
                    os.close(fd)
                except OSError:
                    pass
        logger.debug("pty %s disconnected", self.name)

    close = disconnect


class PtyDevice:
    """Base of a simulated serial device served on a `PtyPort` by one thread: `port_name` exists
    only once `start()` has opened the pty, and a second start is refused, as it would leak the
    first's thread and pty. Subclasses call `_open_port()` then `_start_thread()` in `start()`,
    and their thread ends when `_stop` is set. A context manager: started on entry, closed on exit."""

    def __init__(self) -> None:
        self._port: PtyPort | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    @property
    def port_name(self) -> str:
        """Path of the pty slave the real driver opens (after `start()`)."""
        if self._port is None:
            raise RigError(f"{type(self).__name__} not started: port_name is only available after start()")
        return self._port.name

    def _open_port(self) -> PtyPort:
        """Open the device's pty; RigError when a thread already serves it."""
        if self._thread is not None:
            raise RigError(f"{type(self).__name__} already started")
        self._port = PtyPort()
        return self._port

    def _start_thread(self, target: Callable[[], None], name: str) -> None:
        """Serve the pty with `target` in a daemon thread called `name`."""
        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()
