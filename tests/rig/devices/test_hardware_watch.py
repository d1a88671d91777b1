"""The servo watch of `RigHardware.move_to` is over before move_to returns or raises, even when a
signal's exception (SIGTERM's CaptureStopped, Ctrl-C's KeyboardInterrupt) lands while move_to waits
for it: the watch may be in the middle of a bus exchange, and the safe stop that follows talks on
the same bus (a watch left running made that stop fail under load: `safe stop incomplete`)."""

import signal
import threading
import time

import numpy as np
import pytest

import rig.devices.hardware as hardware
from rig.core.errors import RigError
from rig.devices.config import default_rig_config
from rig.devices.drivers import RigDevices
from rig.devices.hardware import RigHardware


class Stopped(RigError):
    """Stands in for capture.run.CaptureStopped (raised by a signal handler in the main thread)."""


class Robot:
    def __init__(self, watching: threading.Event):
        self.watching = watching

    def move_to(self, xyz_m, *args):
        self.watching.wait(10.0)  # the move ends while the watch is in an exchange
        return np.asarray(xyz_m)

    def interrupt(self):
        pass


class Arm:
    def set_goal_positions_rad(self, goals):
        pass

    def wait_until_stopped(self, timeout_s):
        pass


@pytest.mark.parametrize("where", ["join", "start"])
def test_a_signal_while_waiting_for_the_watch_still_waits_for_it(monkeypatch, where):
    cfg = default_rig_config()
    watching, exchange_over = threading.Event(), threading.Event()
    in_watch = []

    def slow_check(bus, when):
        if when != "during the base move":
            return
        in_watch.append(time.monotonic())
        watching.set()
        time.sleep(0.4)  # one slow bus exchange on a loaded machine
        exchange_over.set()

    monkeypatch.setattr(hardware, "check_hardware_errors", slow_check)
    monkeypatch.setattr(hardware, "SERVO_WATCH_MIN_WALL_S", 0.001)
    hw = RigHardware(RigDevices(Robot(watching), Arm(), None, time_scale=400.0), cfg.cable, cfg.arm)
    solution = hw.solve_shot(type("Shot", (), {"camera_centre_m": np.array([1.0, 0.7, 0.25]),
                                               "target_m": np.array([1.2, 0.7, 0.05])})())

    def raise_stopped(signum, frame):
        raise Stopped("stopped by SIGUSR1")

    previous = signal.signal(signal.SIGUSR1, raise_stopped)
    try:
        if where == "start":  # the signal lands as the watch starts: the main thread waits in start()
            real_start = threading.Thread.start

            def start_then_signal(thread):
                real_start(thread)
                watching.wait(10.0)
                signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)

            monkeypatch.setattr(threading.Thread, "start", start_then_signal)
        else:  # the move is over and the main thread waits in join() while the watch is mid-exchange
            def send():
                watching.wait(10.0)
                time.sleep(0.1)
                signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)

            threading.Thread(target=send, daemon=True).start()
        with pytest.raises(Stopped):
            hw.move_to(solution)
        assert exchange_over.is_set()  # move_to came back only once the watch's exchange was over
        assert not [t for t in threading.enumerate() if t.name == "servo-watch"]
    finally:
        signal.signal(signal.SIGUSR1, previous)
