"""Running one job body, wherever it runs (a child process of the worker, a Dask worker).

A job kind's body is named by reference, "package.module:function", so that it crosses a process
or network boundary as a string; it is called as `body(payload, work_dir)`, writes its outputs into
the empty directory `work_dir` and returns a small JSON-able summary (or None). `run_body` never
raises: it returns an `Outcome` saying whether the attempt failed for good (`PermanentJobError`) or
may be retried (anything else). A body whose last part keeps one core busy says so
(`mark_one_core`), and the worker may run the next body beside it.
"""

from __future__ import annotations

import importlib
import logging
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.jobs.errors import PermanentJobError

logger = logging.getLogger(__name__)

#: The file a body creates in its work directory once the rest of its work keeps one core busy
#: (`mark_one_core`); the worker may then start the next job's body beside it. The commit removes it.
ONE_CORE_MARK = ".job-one-core"
#: The payload key through which the worker tells a body started beside others their resident
#: memory, MB, so that a body with a memory budget takes it off (`Worker`'s overlap).
BESIDE_MB = "beside_mb"


@dataclass(frozen=True, slots=True)
class Outcome:
    """How an attempt's body ended: `ok` with `result`, or not with `error` (one line) and `permanent`."""

    ok: bool
    result: dict[str, Any] | None = None
    error: str | None = None
    permanent: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "result": self.result, "error": self.error, "permanent": self.permanent}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Outcome":
        return cls(bool(d["ok"]), d.get("result"), d.get("error"), bool(d.get("permanent")))


def mark_one_core(work_dir: Path) -> None:
    """Tell the worker that the rest of this body keeps one core busy (a reconstruction's bundle
    adjustment), so that the next job's body may start beside it."""
    (Path(work_dir) / ONE_CORE_MARK).touch()


def marked_one_core(work_dir: Path) -> bool:
    """Whether the body writing into `work_dir` said the rest of its work keeps one core busy."""
    return (Path(work_dir) / ONE_CORE_MARK).exists()


def resolve(ref: str) -> Callable[..., Any]:
    """The function named by "package.module:function"; PermanentJobError when there is none."""
    module_name, _, attr = ref.partition(":")
    try:
        return getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError, ValueError) as exc:
        raise PermanentJobError(f"job body {ref!r} cannot be loaded: {exc}") from None


def run_body(ref: str, payload: dict[str, Any], work_dir: str) -> Outcome:
    """Call the body `ref` on `payload` into `work_dir`; every exception becomes a failed Outcome."""
    try:
        result = resolve(ref)(payload, Path(work_dir))
        return Outcome(True, result)
    except PermanentJobError as exc:
        return Outcome(False, error=str(exc), permanent=True)
    except Exception as exc:  # noqa: BLE001 - any failure of a body is data for the queue, never a worker crash
        logger.debug("job body %s failed:\n%s", ref, traceback.format_exc())
        return Outcome(False, error=f"{type(exc).__name__}: {exc}")
