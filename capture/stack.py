"""The image-stack directory, the contract between capture, missions, importers, the queue and the
reconstruction, specified in capture/STACK_FORMAT.md: `StackWriter` creates, fills, resumes and
completes a stack (every file through `rig.core.atomic`), `read_stack` validates and loads one.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from capture.errors import StackError
from capture.stack_header import StackHeader, check_prior_sigmas
from rig.core.atomic import atomic_write_bytes, atomic_writer, fsync_directory
from rig.core.jsonfile import is_one_of

logger = logging.getLogger(__name__)

FORMAT = "rig-stack"
VERSION = 1
MANIFEST = "manifest.json"
COMPLETE = "COMPLETE"
IMAGES = "images"
STATUSES = ("in_progress", "incomplete", "complete")


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


@dataclass(frozen=True, slots=True)
class StackImage:
    """One image of a stack. world_T_cam: (4, 4) float64, the pose the shot was tagged with;
    world_T_cam_commanded: (4, 4) the pose the plan asked for (None for imported stacks);
    prior_sigmas: this tag's own (position_m, rotation_deg) sigmas, None where the stack's apply."""

    index: int
    file: str
    world_T_cam: np.ndarray
    world_T_cam_source: str
    world_T_cam_commanded: np.ndarray | None
    record: dict  # the full manifest entry (stack, sector_deg, joints_rad, ...)
    prior_sigmas: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class Stack:
    """A loaded stack. K: (3, 3), dist: (5,) (None when the stack carries no intrinsics)."""

    path: Path
    manifest: dict
    images: tuple[StackImage, ...]

    @property
    def status(self) -> str:
        return self.manifest["status"]

    @property
    def complete(self) -> bool:
        return (self.path / COMPLETE).exists() and self.status == "complete"

    def image_path(self, image: StackImage) -> Path:
        return self.path / image.file


def _matrix(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise StackError(f"{where}: expected a numeric {shape} array") from None
    if arr.shape != shape:
        raise StackError(f"{where}: expected shape {shape}, got {arr.shape}")
    return arr


def read_json_file(path: Path, what: str, missing: str, error: type[Exception] = StackError) -> Any:
    """The JSON document `what` at `path`; `error(missing)` when the file is absent, an `error`
    naming the file and the problem when it cannot be read or parsed."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(missing) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise error(f"{path}: cannot read {what}: {exc}") from None


def _kind(value: Any, kinds: tuple[type, ...], where: str, what: str) -> Any:
    """`value` when it is one of `kinds` (a bool is no int), else a StackError naming `where`."""
    if not is_one_of(value, kinds):
        raise StackError(f"{where}: expected {what}, got {value!r}")
    return value


def _check_structure(manifest: dict, mpath: Path) -> None:
    """The manifest's keys have the types every reader of a stack relies on (a hand-edited or
    damaged manifest is a StackError naming the key, not a traceback in whichever command reads it)."""
    for key in ("stack_id", "created_utc", "updated_utc"):
        if key in manifest:
            _kind(manifest[key], (str,), f"{mpath}: {key}", "a string")
    if manifest.get("status") not in STATUSES:
        raise StackError(f"{mpath}: status: expected one of {', '.join(STATUSES)}, got {manifest.get('status')!r}")
    for key in ("plant_id", "incomplete_reason"):
        _kind(manifest.get(key), (str, type(None)), f"{mpath}: {key}", "a string or null")
    for key in ("rig", "camera"):
        _kind(manifest.get(key), (dict, type(None)), f"{mpath}: {key}", "an object or null")
    if manifest.get("pose_prior_sigmas") is not None:
        check_prior_sigmas(manifest["pose_prior_sigmas"], str(mpath))
    plan = _kind(manifest.get("plan", {}), (dict,), f"{mpath}: plan", "an object with the planned shots")
    for name, records in (("plan.shots", _kind(plan.get("shots", []), (list,), f"{mpath}: plan.shots", "a list")),
                          ("images", _kind(manifest.get("images", []), (list,), f"{mpath}: images", "a list"))):
        for k, rec in enumerate(records):
            where = f"{mpath}: {name}[{k}]"
            _kind(rec, (dict,), where, "an object")
            _kind(rec.get("index"), (int,), f"{where}.index", "an integer shot index")
            if name == "images":
                _kind(rec.get("file"), (str,), f"{where}.file", "a file name")


def read_stack(path: str | Path) -> Stack:
    """Load and validate a stack directory. Raises StackError naming the file and entry."""
    path = Path(path)
    mpath = path / MANIFEST
    manifest = read_json_file(mpath, "manifest", f"{path}: not a stack (no {MANIFEST})")
    if not isinstance(manifest, dict):
        raise StackError(f"{mpath}: expected a JSON object, got {type(manifest).__name__}")
    if manifest.get("format") != FORMAT:
        raise StackError(f"{mpath}: format is {manifest.get('format')!r}, expected {FORMAT!r}")
    if manifest.get("version") != VERSION:
        raise StackError(f"{mpath}: version {manifest.get('version')!r} not supported (this rig reads {VERSION})")
    _check_structure(manifest, mpath)
    images = []
    for k, rec in enumerate(manifest.get("images", [])):
        where = f"{mpath}: images[{k}]"
        try:
            cmd = rec.get("world_T_cam_commanded")
            sigmas = rec.get("pose_prior_sigmas")
            images.append(
                StackImage(
                    int(rec["index"]),
                    str(rec["file"]),
                    _matrix(rec["world_T_cam"], (4, 4), f"{where}.world_T_cam"),
                    str(rec.get("world_T_cam_source", "unknown")),
                    None if cmd is None else _matrix(cmd, (4, 4), f"{where}.world_T_cam_commanded"),
                    rec,
                    None if sigmas is None else check_prior_sigmas(sigmas, where),
                )
            )
        except KeyError as exc:
            raise StackError(f"{where}: missing key {exc.args[0]!r}") from None
    cam = manifest.get("camera")
    if cam is not None:
        _matrix(cam.get("K"), (3, 3), f"{mpath}: camera.K")
        _matrix(cam.get("dist"), (5,), f"{mpath}: camera.dist")
    return Stack(path, manifest, tuple(images))


class StackWriter:
    """Writes one stack. Create with `StackWriter.create(...)` or continue with `.resume(path)`."""

    def __init__(self, path: Path, manifest: dict, image_format: str = "png", jpeg_quality: int = 95):
        self.path = path
        self.manifest = manifest
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality

    @classmethod
    def create(cls, path: str | Path, header: StackHeader | Mapping, image_format: str = "png",
               jpeg_quality: int = 95) -> "StackWriter":
        """Start a new stack at `path` (must not exist or be empty) with the producer's `header`
        (plain data is checked as `StackHeader.from_json`). image_format: "png" or "jpg" for
        `add_image`."""
        path = Path(path)
        if not isinstance(header, StackHeader):
            header = StackHeader.from_json(header, f"{path}: header")
        if image_format not in ("png", "jpg"):
            raise StackError(f"{path}: image_format must be 'png' or 'jpg', got {image_format!r}")
        if path.exists() and any(path.iterdir()):
            raise StackError(f"{path}: already exists and is not empty (use --resume to continue a stack)")
        (path / IMAGES).mkdir(parents=True, exist_ok=True)
        now = utc_now()
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            **header.to_json(),
            "created_utc": now,
            "updated_utc": now,
            "status": "in_progress",
            "incomplete_reason": None,
            "images": [],
        }
        writer = cls(path, manifest, image_format, jpeg_quality)
        writer._write_manifest()
        return writer

    @classmethod
    def resume(cls, path: str | Path, image_format: str = "png", jpeg_quality: int = 95) -> "StackWriter":
        """Continue the incomplete stack at `path`; refused when it is complete or misses files it lists."""
        stack = read_stack(path)
        if stack.complete:
            raise StackError(f"{path}: stack is already complete ({len(stack.images)} images)")
        missing = [im.file for im in stack.images if not (stack.path / im.file).is_file()]
        if missing:
            raise StackError(f"{path}: manifest lists images that are missing on disk: {', '.join(missing[:5])}")
        manifest = dict(stack.manifest)
        manifest["status"] = "in_progress"
        manifest["incomplete_reason"] = None
        return cls(stack.path, manifest, image_format, jpeg_quality)

    @property
    def done_indices(self) -> set[int]:
        return {int(rec["index"]) for rec in self.manifest["images"]}

    def _write_manifest(self, manifest: dict | None = None) -> None:
        """Write `manifest` (default: the current one) and make it the writer's only once it is on
        disk, so that a failed write (a full disk) leaves the writer saying what the file says."""
        new = {**(self.manifest if manifest is None else manifest), "updated_utc": utc_now()}
        atomic_write_bytes(self.path / MANIFEST, json.dumps(new, indent=1).encode())
        self.manifest = new

    def add_image(self, index: int, image_bgr: np.ndarray, record: dict) -> str:
        """Encode image `index` (uint8 BGR (H, W, 3)), write it, then its manifest entry. Re-adding
        an index is refused."""
        self._check_new(index)
        name = f"{IMAGES}/{index:04d}.{self.image_format}"
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.image_format == "jpg" else []
        ok, buf = cv2.imencode(f".{self.image_format}", image_bgr, params)
        if not ok:
            raise StackError(f"{self.path}: could not encode shot {index} as {self.image_format}")
        atomic_write_bytes(self.path / name, buf.tobytes())
        return self._add_record(index, name, record)

    def add_file(self, index: int, source: str | Path, record: dict) -> str:
        """Put the existing image file `source` in the stack as image `index` (hard-linked, or
        copied across file systems; its suffix kept), then its manifest entry. For importers and
        cameras that deliver encoded files."""
        self._check_new(index)
        source = Path(source)
        name = f"{IMAGES}/{index:04d}{source.suffix.lower()}"
        target = self.path / name
        try:
            os.link(source, target)  # a link appears whole or not at all
            fsync_directory(target.parent)
        except FileNotFoundError:
            raise StackError(f"{source}: image file missing") from None
        except OSError:
            with open(source, "rb") as src, atomic_writer(target) as dst:
                shutil.copyfileobj(src, dst)
        return self._add_record(index, name, record)

    def add_encoded_image(self, index: int, data: bytes, suffix: str, record: dict) -> str:
        """Write an already encoded image file (e.g. a camera's JPEG with its EXIF) as shot `index`,
        then its manifest entry."""
        self._check_new(index)
        name = f"{IMAGES}/{index:04d}.{suffix}"
        atomic_write_bytes(self.path / name, data)
        return self._add_record(index, name, record)

    def _check_new(self, index: int) -> None:
        if index in self.done_indices:
            raise StackError(f"{self.path}: shot {index} is already in the stack")

    def _add_record(self, index: int, name: str, record: dict) -> str:
        images = sorted([*self.manifest["images"], {"index": index, "file": name, "timestamp_utc": utc_now(), **record}],
                        key=lambda r: r["index"])
        self._write_manifest({**self.manifest, "images": images})
        return name

    def mark_incomplete(self, reason: str, position_lost: bool = False) -> None:
        """Record why the stack stopped short (a fault, an interrupt); it stays resumable.
        `position_lost`: the winch controller lost its position away from the parking fixture
        (resuming then needs the base parked: `rig capture --resume DIR --parked`)."""
        self._write_manifest({**self.manifest, "status": "incomplete", "incomplete_reason": reason,
                              "position_lost": position_lost})
        logger.warning("stack %s left incomplete: %s", self.path, reason)

    def mark_complete(self) -> None:
        """Mark the stack complete (the COMPLETE file last); refused unless every planned shot is present."""
        planned = len(self.manifest["plan"]["shots"])
        have = len(self.manifest["images"])
        if have != planned:
            raise StackError(f"{self.path}: {have} of {planned} shots present, cannot mark complete")
        self._write_manifest({**self.manifest, "status": "complete", "incomplete_reason": None, "position_lost": False})
        atomic_write_bytes(self.path / COMPLETE, f"{utc_now()}\n".encode())
