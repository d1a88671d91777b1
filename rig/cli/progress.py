"""Console progress of long commands: a tqdm bar per stage on a terminal, a few plain lines per
stage otherwise (journald keeps each line; no carriage returns), nothing with `-q`.

`StageProgress` is the `(stage, done, total[, detail])` callback of `reconstruct.progress`; an
event with a detail (a bundle adjustment's iteration) shows it beside the bar on a terminal and as
a line every `DETAIL_EVERY` iterations otherwise. `shot_progress` adapts it to the capture
engine's `(done, total)` callback.
"""

from __future__ import annotations

import sys
import time

import click

UNITS = {"features": "image", "matching": "pair", "self_calibration": "pair", "verification": "pair",
         "capture": "shot"}
_MILESTONES = (0.25, 0.5, 0.75)
DETAIL_EVERY = 5  # off a terminal, a detailed step (iteration) gets a line at 1, then every 5th


def quiet() -> bool:
    """True when the command line asked for -q (set by the `rig` group on the context)."""
    ctx = click.get_current_context(silent=True)
    return bool(ctx and ctx.find_root().meta.get("rig.quiet"))


class StageProgress:
    """Renders `(stage, done, total)` events: a stage opens at its first event and closes when
    done reaches total (total None: at the next event with done == total)."""

    def __init__(self, command: str, enabled: bool | None = None, tty: bool | None = None, stream=None,
                 unit: str | None = None):
        self.command = command
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = (not quiet()) if enabled is None else enabled
        self.tty = self.stream.isatty() if tty is None else tty
        self.stage: str | None = None
        self.closed = True
        self.total: int | None = None
        self.t0 = 0.0
        self.bar = None
        self.next_milestone = 0

    def __call__(self, stage: str, done: int, total: int | None, detail: str | None = None) -> None:
        if not self.enabled:
            return
        if detail is not None:
            self._detail(stage, done, detail)
            return
        if stage == self.stage and self.closed and total is not None and done == total:
            return  # the stage's end after its last item was counted
        if stage != self.stage or self.closed:
            self._open(stage, total)
        self._update(done, total)
        if total is not None and done >= total:
            self._close(done)

    def _unit(self) -> str:
        return self.unit or UNITS.get(self.stage or "", "step")

    def _open(self, stage: str, total: int | None) -> None:
        self.close()
        self.stage, self.closed, self.total, self.t0, self.next_milestone = stage, False, total, time.monotonic(), 0
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=f"{self.command} {stage}", unit=self._unit(), file=self.stream,
                            leave=True, dynamic_ncols=True)
        else:
            count = "" if total is None else f" ({total} {self._unit()}s)"
            self._line(f"{stage}{count} ...")

    def _update(self, done: int, total: int | None) -> None:
        if self.bar is not None:
            if total is not None and self.bar.total != total:
                self.bar.total = total
            self.bar.update(max(0, done - self.bar.n))
            return
        if not total or self.next_milestone >= len(_MILESTONES) or done >= total:
            return
        if done / total >= _MILESTONES[self.next_milestone]:
            while self.next_milestone < len(_MILESTONES) and done / total >= _MILESTONES[self.next_milestone]:
                self.next_milestone += 1
            elapsed = time.monotonic() - self.t0
            eta = elapsed * (total - done) / max(done, 1)
            self._line(f"{self.stage}: {done}/{total} {self._unit()}s, {elapsed:.0f} s, about {eta:.0f} s left")

    def _detail(self, stage: str, step: int, detail: str) -> None:
        """One step of the open stage (opening it when needed), e.g. an iteration and its error."""
        if stage != self.stage or self.closed:
            self._open(stage, None)
        if self.bar is not None:
            self.bar.set_postfix_str(detail)
        elif step == 1 or step % DETAIL_EVERY == 0:
            self._line(f"{stage}: {detail}")

    def _close(self, done: int) -> None:
        elapsed = time.monotonic() - self.t0
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        else:
            count = "" if self.total is None else f" {done}/{self.total} {self._unit()}s"
            self._line(f"{self.stage}: done{count} in {elapsed:.1f} s")
        self.closed = True

    def _line(self, text: str) -> None:
        print(f"{self.command}: {text}", file=self.stream, flush=True)

    def close(self) -> None:
        """Close an open bar (e.g. when the command stops)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.closed = True

    def __enter__(self) -> StageProgress:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


def shot_progress(progress: StageProgress, label: str):
    """The capture engine's `(done, total)` callback drawing `progress` as stage `label`, or None when quiet."""
    if not progress.enabled:
        return None
    return lambda done, total: progress(label, done, total)
