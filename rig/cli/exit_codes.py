"""The exit statuses of every `rig` command (the README's "Exit status" lists them) and the
console summary that goes with a partial or interrupted run.

0: complete. 2: an error (bad input, a fault, nothing produced). 3: done, but partial (images
skipped, pairs failed, shots unreachable): what was skipped and why is printed on stderr.
130: interrupted (SIGINT), with what was kept and the command that continues. 141: the reader of
the standard output went away (`rig ... | head`), as a tool that SIGPIPE ends, with no message.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import click

OK = 0
ERROR = 2
PARTIAL = 3
INTERRUPTED = 130
PIPE_CLOSED = 141  # 128 + SIGPIPE, what a shell reports for `git log | head`


class Interrupted(click.exceptions.Exit):
    """Raised by a command that handled a SIGINT itself (saved its state, printed how to resume)."""

    def __init__(self) -> None:
        super().__init__(INTERRUPTED)


def warn(message: str) -> None:
    """One warning line on stderr (warnings go to the console, not only to a report)."""
    click.secho(f"rig: warning: {message}", err=True, fg="yellow")


def exit_partial(what: str, problems: list[str] | tuple[str, ...]) -> None:
    """Print `what` and every problem on stderr, then end the command with status 3."""
    click.secho(f"rig: partial: {what}", err=True, fg="yellow")
    for line in problems:
        click.echo(f"  {line}", err=True)
    raise click.exceptions.Exit(PARTIAL)


def exit_interrupted(what: str, details: list[str] | tuple[str, ...] = ()) -> None:
    """Print what the interrupt cut short (and what was kept, how to go on), then end with status 130."""
    click.secho(f"rig: interrupted: {what}", err=True, fg="yellow")
    for line in details:
        click.echo(f"  {line}", err=True)
    raise Interrupted()


@contextlib.contextmanager
def on_interrupt(what: str | Callable[[], str], *details: str) -> Iterator[None]:
    """Ctrl-C inside the block ends the command through `exit_interrupted(what, details)`; `what`
    may be a function, asked only then (e.g. for the state the interrupt left on disk)."""
    try:
        yield
    except KeyboardInterrupt:
        exit_interrupted(what() if callable(what) else what, list(details))


def exit_error(message: str, details: list[str] | tuple[str, ...] = ()) -> None:
    """Print the error (and details) on stderr, then end the command with status 2."""
    click.secho(f"rig: error: {message}", err=True, fg="red")
    for line in details:
        click.echo(f"  {line}", err=True)
    raise click.exceptions.Exit(ERROR)
