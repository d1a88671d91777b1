"""The stacks of a data directory: listing them with their state, showing one, verifying one
against its manifest and re-shooting what is missing or corrupt.

Verification reads every image the plan asked for: a shot not in the manifest, a file that is
missing, one that does not decode (PNG carries a CRC per chunk, so a flipped or truncated byte
fails) or has the wrong size is named with its index and file. Repair removes the COMPLETE marker
first (so the queue never takes a stack with holes), drops the bad shots from the manifest and
resumes the capture, which shoots only the shots that are missing.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from capture.errors import StackError
from capture.run import resume_capture
from capture.stack import COMPLETE, MANIFEST, read_stack
from rig.core.atomic import atomic_write_text, fsync_directory
from rig.core.ids import check_id
from rig.jobs.pipeline import stack_job_key
from rig.jobs.queue import JobQueue

logger = logging.getLogger(__name__)

STACKS_DIR = "stacks"


@dataclass(frozen=True, slots=True)
class StackSummary:
    """One stack as `rig stack ls` shows it; `job_state` is its queue job's state (None: not queued)."""

    id: str
    path: str
    plant_id: str | None
    plan: str | None
    status: str  # complete | incomplete | in_progress | unreadable
    images: int
    planned: int
    created_utc: str | None
    reason: str | None
    job_id: int | None
    job_state: str | None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class ShotProblem:
    index: int
    file: str | None
    problem: str


def stacks_root(data_dir: Path) -> Path:
    return Path(data_dir) / STACKS_DIR


def resolve_stack(data_dir: Path, name_or_path: str) -> Path:
    """A stack given by path, or by id under the data directory's stacks/ (the id checked first)."""
    path = Path(name_or_path)
    if path.is_dir():
        return path.resolve()
    check_id(name_or_path, "stack id", "STACK argument")
    return (stacks_root(data_dir) / name_or_path).resolve()


def summarise(stack_dir: Path, queue: JobQueue | None = None) -> StackSummary:
    job_id = job_state = None
    if queue is not None:
        found = queue.job_of_key(stack_job_key(stack_dir))
        if found is not None:
            job_id, job_state = found
    try:
        stack = read_stack(stack_dir)
    except StackError as exc:
        return StackSummary(stack_dir.name, str(stack_dir), None, None, "unreadable", 0, 0, None, str(exc), job_id, job_state)
    m = stack.manifest
    status = "complete" if stack.complete else m.get("status", "unknown")
    plan = m.get("plan") or {}
    return StackSummary(stack_dir.name, str(stack_dir), m.get("plant_id"), plan.get("name"), status, len(stack.images),
                        len(plan.get("shots", [])) or len(stack.images), m.get("created_utc"), m.get("incomplete_reason"),
                        job_id, job_state)


def list_stacks(data_dir: Path, queue: JobQueue | None = None) -> list[StackSummary]:
    root = stacks_root(data_dir)
    if not root.is_dir():
        return []
    return [summarise(p, queue) for p in sorted(root.iterdir()) if (p / MANIFEST).is_file()]


def verify_stack(stack_dir: Path) -> list[ShotProblem]:
    """Every planned shot that is not in the stack whole (empty list: the stack is sound)."""
    stack = read_stack(stack_dir)
    cam = stack.manifest.get("camera") or {}
    size = (cam.get("height_px"), cam.get("width_px")) if cam else None
    problems = []
    by_index = {im.index: im for im in stack.images}
    planned = [int(s["index"]) for s in (stack.manifest.get("plan") or {}).get("shots", [])] or sorted(by_index)
    for index in planned:
        im = by_index.get(index)
        if im is None:
            problems.append(ShotProblem(index, None, "not captured (not in the manifest)"))
            continue
        path = stack.image_path(im)
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError as exc:
            problems.append(ShotProblem(index, im.file, f"missing: {exc.strerror or exc}"))
            continue
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if image is None:
            problems.append(ShotProblem(index, im.file, f"corrupt: does not decode ({data.size} bytes)"))
        elif size is not None and image.shape[:2] != size:
            problems.append(ShotProblem(index, im.file, f"corrupt: {image.shape[1]}x{image.shape[0]} px, expected {size[1]}x{size[0]}"))
    if not problems and stack.status == "complete" and not (stack.path / COMPLETE).exists():
        problems.append(ShotProblem(-1, COMPLETE, "missing: the manifest says complete but the marker is absent"))
    return problems


def repair_stack(stack_dir: Path, problems: list[ShotProblem], config_file: str | None = None,
                 progress: Callable[[int, int], None] | None = None) -> Any:
    """Re-shoot the shots in `problems` on the rig (the stack's own configuration unless
    `config_file`): the bad files and manifest entries go, then the capture resumes. Returns the
    capture's result."""
    stack = read_stack(stack_dir)
    if not (stack.manifest.get("plan") or {}).get("shots") or "rig" not in stack.manifest:
        raise StackError(f"{stack_dir}: was not captured by this rig (no plan or rig in its manifest): it cannot be re-shot")
    bad = {p.index for p in problems if p.index >= 0}
    marker = stack.path / COMPLETE
    if marker.exists():
        marker.unlink()
        fsync_directory(stack.path)
    manifest = dict(stack.manifest)
    manifest["images"] = [rec for rec in manifest["images"] if int(rec["index"]) not in bad]
    manifest["status"] = "incomplete"
    manifest["incomplete_reason"] = f"repair: re-shooting shots {', '.join(map(str, sorted(bad)))}"
    for p in problems:
        if p.file and p.index >= 0 and (stack.path / p.file).exists():
            os.unlink(stack.path / p.file)
    atomic_write_text(stack.path / MANIFEST, json.dumps(manifest, indent=1))
    logger.info("%s: re-shooting %d shots: %s", stack_dir, len(bad), sorted(bad))
    return resume_capture(stack.path, config_file, progress=progress)
