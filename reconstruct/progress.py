"""Progress of a reconstruction as plain calls: `progress(stage, done, total)`.

The library reports and the caller renders (the CLI draws a bar on a terminal and one line per
stage otherwise), so nothing here writes to a console. A stage starts with `done == 0`, reports
per item where its items are counted (images, pairs) and ends with `done == total`; `total` is
None while a stage cannot count its work (e.g. the incremental registration). Inside a stage
whose work is iterative (the bundle adjustment), each iteration is reported as it ends with
`done` the iteration, `total` None and `detail` a short text (round, error, time).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol


class ProgressCallback(Protocol):
    """(stage name, items done, items in the stage or None[, what the latest step did])."""

    def __call__(self, stage: str, done: int, total: int | None, detail: str | None = None) -> None: ...


#: The stages that run in the calling process alone, after the front end's worker processes have
#: ended: from the first of them on, a reconstruction keeps one core busy (the bundle adjustment's
#: single thread; GTSAM's pip wheel has no TBB), so a scheduler may give the other to other work.
ONE_CORE_STAGES = frozenset({"triangulation", "incremental", "bundle", "export"})


def no_progress(stage: str, done: int, total: int | None, detail: str | None = None) -> None:
    """The callback of a caller that does not watch: does nothing."""


def item_counter(progress: ProgressCallback | None, stage: str, total: int) -> Callable[[int], None] | None:
    """A `done -> None` callback for the `total` items of `stage`, or None when nobody watches."""
    if progress is None:
        return None
    return lambda done: progress(stage, done, total)


def iteration_reporter(progress: ProgressCallback | None, stage: str,
                       label: str = "") -> Callable[[int, float, float], None] | None:
    """A bundle adjustment's `(iteration, graph error, seconds) -> None` callback
    (`reconstruct.bundle.IterationCallback`) reporting each iteration inside `stage`, its detail
    prefixed with `label` (e.g. the round's name); None when nobody watches."""
    if progress is None:
        return None
    prefix = f"{label}: " if label else ""
    return lambda iteration, error, elapsed_s: progress(
        stage, iteration, None, f"{prefix}iteration {iteration}, error {error:.6g}, {elapsed_s:.1f} s")
