"""The `rig` command group: logging set-up, the rig file lookup and the exit statuses.

Errors of the rig's packages end the command with one clear line (exit status 2), an interrupt
with status 130 (`rig.cli.exit_codes` lists them all); logging goes to stderr in a
journald-friendly format (no timestamps when run under systemd). WARNING is the default level
on a console and INFO under systemd; -v shows INFO, -vv DEBUG; -q shows errors only and no progress.
"""

from __future__ import annotations

import atexit
import gc
import logging
import os
import sys

import click

from rig.cli.exit_codes import ERROR, INTERRUPTED, PIPE_CLOSED

logger = logging.getLogger("rig.cli")


def setup_logging(verbose: int, quiet: bool = False) -> None:
    """WARNING by default on a console, INFO under systemd (the journal is the service's record);
    -v INFO, -vv DEBUG, -q ERROR; no timestamps under systemd (the journal adds them)."""
    under_systemd = any(k in os.environ for k in ("INVOCATION_ID", "JOURNAL_STREAM", "NOTIFY_SOCKET"))
    default = logging.INFO if under_systemd else logging.WARNING
    level = logging.ERROR if quiet else min(default, logging.WARNING - 10 * min(verbose, 2))
    fmt = "%(levelname)s %(name)s: %(message)s" if under_systemd else "%(asctime)s %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=level, format=fmt, stream=sys.stderr, force=True)


def load_config(path: str | None):
    """The rig file at `path`, or the shipped simulated rig when none is given."""
    from rig.devices.config import default_rig_config, load_rig_config

    return load_rig_config(path) if path else default_rig_config()


def _freeze_at_exit() -> None:
    """Move every object to the garbage collector's permanent generation as the interpreter
    exits, so that its finalization's collections do not trace them all (the modules of gtsam,
    SciPy and OpenCV hold many): the process ends sooner and the system takes the memory back
    as it would. The commands close their files, stores and pools before they return; objects
    alive at exit are not guaranteed their finalizers by Python in any case."""
    gc.freeze()


class _Group(click.Group):
    """Turns the project's own exceptions and OS errors into one line on stderr and exit status 2,
    an interrupt no command handled itself into one line and status 130."""

    def invoke(self, ctx):
        from capture.errors import CaptureError
        from missions.errors import MissionError
        from reconstruct.errors import ReconstructError
        from rig.core.errors import RigError

        roots: tuple[type[BaseException], ...] = (RigError, CaptureError, ReconstructError, MissionError)
        try:
            return super().invoke(ctx)
        except roots as exc:
            click.secho(f"rig: error: {exc}", err=True, fg="red")
            ctx.exit(ERROR)
        except OSError as exc:  # a file or device the system refused (permission, disk full, ...): not a bug
            if isinstance(exc, BrokenPipeError) and _stdout_closed():
                _quiet_stdout()
                ctx.exit(PIPE_CLOSED)
            click.secho(f"rig: error: {exc}", err=True, fg="red")
            ctx.exit(ERROR)
        except KeyboardInterrupt:
            click.secho("rig: interrupted (Ctrl-C)", err=True, fg="yellow")
            ctx.exit(INTERRUPTED)
        except ImportError as exc:  # a Ctrl-C in a native module's import (gtsam's) arrives as its ImportError
            if not _caused_by_interrupt(exc):
                raise
            click.secho("rig: interrupted (Ctrl-C)", err=True, fg="yellow")
            ctx.exit(INTERRUPTED)


def _stdout_closed() -> bool:
    """Whether the standard output is a pipe whose reader has gone (`rig queue ls | head`), as
    poll reports it, rather than some other pipe the command wrote to."""
    import select

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (OSError, ValueError, AttributeError):  # no file descriptor (a test runner's buffer)
        return False


def _quiet_stdout() -> None:
    """Point the standard output at /dev/null, so that the interpreter's last flush of what the
    reader did not take does not raise again at exit."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def _caused_by_interrupt(exc: BaseException) -> bool:
    """A KeyboardInterrupt is among the exceptions that led to `exc`."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option("-v", "--verbose", count=True, help="More logging (-v info, -vv debug with wire traffic).")
@click.option("-q", "--quiet", is_flag=True, help="Errors only: no progress, no warnings.")
@click.version_option(package_name="rig")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """Capture-and-process controller for plant-monitoring robots.

    Exit status: 0 complete, 3 done but partial (what was skipped is printed), 2 error,
    130 interrupted.
    """
    if verbose and quiet:
        raise click.UsageError("-v and -q exclude each other")
    ctx.meta["rig.quiet"] = quiet
    setup_logging(verbose, quiet)
    atexit.unregister(_freeze_at_exit)  # once per process, however often the group is invoked (tests)
    atexit.register(_freeze_at_exit)
