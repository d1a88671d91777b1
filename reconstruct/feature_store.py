"""The feature and match store: one SQLite file (`STORE_FILE`, in the reconstruction's output
folder, as COLMAP keeps its `database.db` in the workspace) holding each image's keypoints and
descriptors and each pair's matches, fundamental fit and verification, so that a re-run whose
front-end settings did not change skips extraction and matching.

Every entry is keyed by a hash of everything that produced it (`image_key`, `pair_key`): the image
file's content and the decoding, SIFT and texture-filter settings for an image; the two images'
keys and the stage's settings for a pair. A changed setting misses the store instead of returning
stale data. Arrays are stored compactly: keypoints float32, SIFT descriptors uint8 (OpenCV's float
descriptors are integers 0..255, `descriptors_uint8` checks that they are, so the round trip is
exact; others stay float32), matches and inliers int32. Each entry carries a BLAKE2 digest of its
bytes: an entry that fails it (or any read) is reported, dropped and recomputed, never trusted.

SQLite does the atomic, durable writes (its own journal, WAL mode), one commit per image or pair
as it finishes; workers open the file read-only and read one image's descriptors per pair task.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as load_arrays, save as save_arrays

from reconstruct.errors import ReconstructError
from reconstruct.types import Features, ViewInput
from rig.core.camera import Intrinsics

logger = logging.getLogger(__name__)

STORE_FILE = "features.db"
STORE_VERSION = 2
_CHUNK = 1 << 20
_TABLES = ("images", "descriptors", "pairs")


@dataclass(frozen=True, slots=True)
class StoreConfig:
    """The feature store and the front end's memory.

    reuse: read what an earlier run stored under the same settings (False: start the store over).
    memory_budget_mb: extractions run at once only while their estimated working sets
        (`reconstruct.extraction_budget.SIFT_BYTES_PER_PX` per decoded pixel) fit in this beside
        the main process and the idle workers (at least one always runs). The default leaves half
        a GB of a 2 GB board to the system.
    """

    reuse: bool = True
    memory_budget_mb: float = 1536.0

    def __post_init__(self) -> None:
        if not self.memory_budget_mb > 0:
            raise ValueError(f"StoreConfig.memory_budget_mb must be > 0, got {self.memory_budget_mb}")


class StoreError(OSError, ReconstructError):
    """The feature store cannot be opened or written (a disk error, not a corrupt entry)."""


_dtype_name = functools.cache(str)  # str(dtype) runs Python code; a run hashes a few keys per pair


def _plain(value):
    """A JSON-stable form of a settings value (dataclasses, arrays, tuples, None). A dataclass's
    fields are walked as `dataclasses.asdict` would give them, without its deep copy of every
    value, and a dtype's name is made once (`_dtype_name`)."""
    if type(value) in (str, int, float, bool) or value is None:
        return value
    if isinstance(value, np.ndarray):
        return [_dtype_name(value.dtype), list(value.shape), value.tobytes().hex()]
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in sorted(value.items())}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.generic,)):
        return value.item()
    return value


def settings_hash(*parts) -> str:
    """Hex BLAKE2 of the JSON form of `parts` (settings, keys, arrays) and the store version."""
    text = json.dumps([STORE_VERSION, *map(_plain, parts)], sort_keys=True, separators=(",", ":"))
    return hashlib.blake2b(text.encode(), digest_size=20).hexdigest()


def file_digest(path: str | Path) -> str:
    """Hex BLAKE2 of a file's bytes ("unreadable: ..." when it cannot be read: that image's
    extraction then reports the error itself)."""
    h = hashlib.blake2b(digest_size=20)
    try:
        with open(path, "rb") as f:
            while chunk := f.read(_CHUNK):
                h.update(chunk)
    except OSError as exc:
        return f"unreadable: {exc}"
    return h.hexdigest()


def image_key(view: ViewInput, max_image_px: int | None, sift, texture) -> str:
    """The store key of one view's features: its file's content, its given intrinsics (they
    scale with the image) and the decoding, SIFT and texture-filter settings."""
    intr = None if view.intrinsics is None else (view.intrinsics.K, view.intrinsics.dist,
                                                 view.intrinsics.width_px, view.intrinsics.height_px)
    return settings_hash("image", file_digest(view.path), intr, max_image_px, sift, texture)


def pair_key(stage: str, *parts) -> str:
    """The store key of a pair's product of `stage` ("matches", "fundamental", "verification")."""
    return settings_hash(stage, *parts)


def descriptors_uint8(descriptors: np.ndarray) -> np.ndarray:
    """`descriptors` as uint8 when every value is an integer in 0..255 (SIFT's), else as float32."""
    d = np.asarray(descriptors)
    if d.size and (d.min() < 0 or d.max() > 255 or not np.array_equal(d, np.rint(d))):
        return np.ascontiguousarray(d, np.float32)
    return d.astype(np.uint8)


def pack(arrays: dict[str, np.ndarray]) -> bytes:
    """The numeric arrays as one safetensors byte string (a JSON header of names, dtypes and
    shapes, then the raw bytes: no pickles, and read back without the per-member parsing of an
    .npz, which dominated a pair task's reads)."""
    return save_arrays({k: np.ascontiguousarray(v) for k, v in arrays.items()})


def unpack(blob: bytes) -> dict[str, np.ndarray]:
    """`pack`'s inverse (raises ValueError on damaged bytes)."""
    try:
        return load_arrays(blob)
    except SafetensorError as exc:
        raise ValueError(f"not a store entry: {exc}") from None


def _digest(blob: bytes) -> bytes:
    return hashlib.blake2b(blob, digest_size=16).digest()


@dataclass(frozen=True, slots=True)
class StoredImage:
    """One image's stored front-end product, without its descriptors: features with (N, 0)
    descriptors (points float64 from the stored float32, colours), the intrinsics of the image as
    loaded, the detected count before the texture filter, the filter's clusters (None: not run)."""

    features: Features
    intrinsics: Intrinsics
    num_detected: int
    num_clusters: int | None


def image_record(features: Features, intrinsics: Intrinsics, num_detected: int,
                 num_clusters: int | None) -> tuple[bytes, bytes]:
    """(meta blob, descriptor blob) of one image's features, in the store's compact types."""
    meta = pack({"points_px": features.points_px.astype(np.float32), "colors_rgb": features.colors_rgb,
                 "K": intrinsics.K, "dist": intrinsics.dist,
                 "counts": np.array([intrinsics.width_px, intrinsics.height_px, num_detected,
                                     -1 if num_clusters is None else num_clusters], np.int64)})
    return meta, pack({"descriptors": descriptors_uint8(features.descriptors)})


def stored_image(meta: dict[str, np.ndarray]) -> StoredImage:
    """A `StoredImage` from an unpacked meta blob (ValueError when its arrays do not fit)."""
    pts = meta["points_px"].astype(np.float64).reshape(-1, 2)
    w, h, detected, clusters = (int(v) for v in meta["counts"])
    feats = Features(pts, np.zeros((len(pts), 0), np.float32), np.ascontiguousarray(meta["colors_rgb"], np.uint8))
    intr = Intrinsics(np.asarray(meta["K"], np.float64), np.asarray(meta["dist"], np.float64), w, h)
    return StoredImage(feats, intr, detected, None if clusters < 0 else clusters)


class FeatureStore:
    """The store file at `path` (created when missing); `readonly` for the workers' reads.

    Reads return None for a missing entry and for a damaged one (logged, and deleted when
    writable, so it is recomputed); a file that is not a store at all is moved aside as
    `<name>.corrupt` and a new one started.
    """

    def __init__(self, path: str | Path, readonly: bool = False):
        self.path, self.readonly = Path(path), readonly
        self.corrupt_entries = 0
        try:
            self._conn = self._open()
        except sqlite3.DatabaseError as exc:
            if readonly:
                raise StoreError(f"{self.path}: cannot read the feature store: {exc}") from None
            aside = self.path.with_name(self.path.name + ".corrupt")
            logger.warning("feature store %s is damaged (%s): moved to %s, starting a new one", self.path, exc, aside)
            for suffix in ("", "-wal", "-shm"):  # SQLite would replay the old journal into the new file
                old = self.path.with_name(self.path.name + suffix)
                if old.exists():
                    old.replace(aside.with_name(aside.name + suffix))
            self._conn = self._open()

    def _open(self) -> sqlite3.Connection:
        if self.readonly:
            conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, timeout=30, isolation_level=None)
            conn.execute("PRAGMA query_only = ON")
            return conn
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            conn = sqlite3.connect(self.path, timeout=30, isolation_level=None)
        except (OSError, sqlite3.OperationalError) as exc:
            raise StoreError(f"{self.path}: cannot create the feature store: {exc}") from None
        try:
            check = conn.execute("PRAGMA quick_check(1)").fetchone()[0]  # pages and indexes, not blob contents
            if check != "ok":
                raise sqlite3.DatabaseError(f"integrity check: {check}")
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute("PRAGMA synchronous = NORMAL")  # WAL + NORMAL: a power cut loses the last commits, never the file
            conn.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            for table in _TABLES:
                conn.execute(f"CREATE TABLE IF NOT EXISTS {table} (key TEXT PRIMARY KEY, name TEXT NOT NULL, "
                             "data BLOB NOT NULL, digest BLOB NOT NULL)")
            row = conn.execute("SELECT value FROM meta WHERE key = 'version'").fetchone()
            if row is None:
                conn.execute("INSERT INTO meta VALUES ('version', ?)", (str(STORE_VERSION),))
            elif row[0] != str(STORE_VERSION):
                logger.info("feature store %s has format version %s, not %d: starting it over", self.path, row[0],
                            STORE_VERSION)
                for table in _TABLES:
                    conn.execute(f"DELETE FROM {table}")
                conn.execute("UPDATE meta SET value = ? WHERE key = 'version'", (str(STORE_VERSION),))
            conn.execute("SELECT count(*) FROM images").fetchone()
        except sqlite3.DatabaseError:
            conn.close()
            raise
        return conn

    def close(self) -> None:
        """Close the connection; a writer first copies its journal (WAL) into the file and empties
        it, which SQLite does by itself only when no other connection is open: the workers' read
        connections end with their processes, unclosed, and a features.db copied or moved without
        its -wal would lack the run's last entries."""
        if not self.readonly:
            try:
                self._conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            except sqlite3.Error as exc:  # the entries stay in the journal, which the next open replays
                logger.warning("feature store %s: journal not folded into the file: %s", self.path, exc)
        self._conn.close()

    def __enter__(self) -> FeatureStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __reduce__(self):  # a worker gets its own read-only connection to the same file
        return FeatureStore, (str(self.path), True)

    # ------------------------------------------------------------------ raw entries

    def put(self, table: str, key: str, name: str, arrays: dict[str, np.ndarray] | bytes) -> None:
        """Store one entry (replacing any with the same key) in its own transaction."""
        blob = arrays if isinstance(arrays, bytes) else pack(arrays)
        try:
            self._conn.execute(f"INSERT OR REPLACE INTO {table} VALUES (?, ?, ?, ?)", (key, name, blob, _digest(blob)))
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot write {name}: {exc}") from None

    def get(self, table: str, key: str) -> dict[str, np.ndarray] | None:
        """One entry's arrays, or None when it is missing or damaged (reported)."""
        try:
            row = self._conn.execute(f"SELECT name, data, digest FROM {table} WHERE key = ?", (key,)).fetchone()
        except sqlite3.DatabaseError as exc:
            return self.damaged(table, key, key, exc)
        if row is None:
            return None
        name, blob, digest = row
        if _digest(blob) != digest:
            return self.damaged(table, key, name, "digest mismatch")
        try:
            return unpack(blob)
        except (ValueError, OSError, EOFError) as exc:
            return self.damaged(table, key, name, exc)

    def keys(self, table: str) -> set[str]:
        """Every key of `table` (an unreadable table counts as empty)."""
        try:
            return {r[0] for r in self._conn.execute(f"SELECT key FROM {table}")}
        except sqlite3.DatabaseError as exc:
            logger.warning("feature store %s: cannot list %s (%s): recomputing them", self.path, table, exc)
            return set()

    def damaged(self, table: str, key: str, name: str, why) -> None:
        """Report a damaged entry, drop it (when writable) and return None: it is recomputed."""
        self.corrupt_entries += 1
        logger.warning("feature store %s: the entry of %s is damaged (%s): recomputing it", self.path, name, why)
        if not self.readonly:
            try:
                self._conn.execute(f"DELETE FROM {table} WHERE key = ?", (key,))
            except sqlite3.Error:
                pass
        return None

    # ------------------------------------------------------------------ images

    def put_image(self, key: str, name: str, features: Features, intrinsics: Intrinsics, num_detected: int,
                  num_clusters: int | None) -> None:
        """Store one image's features (descriptors in their own row, read only by pair tasks)."""
        meta, desc = image_record(features, intrinsics, num_detected, num_clusters)
        self.put("descriptors", key, name, desc)
        self.put("images", key, name, meta)

    def image(self, key: str) -> StoredImage | None:
        """One image's stored features without descriptors, or None (missing or damaged)."""
        meta = self.get("images", key)
        if meta is None:
            return None
        try:
            return stored_image(meta)
        except (KeyError, ValueError, TypeError) as exc:
            return self.damaged("images", key, key, exc)

    def descriptors(self, key: str) -> np.ndarray | None:
        """(N, D) float32 descriptors of one image, or None (missing or damaged)."""
        entry = self.get("descriptors", key)
        if entry is None or "descriptors" not in entry:
            return None
        return entry["descriptors"].astype(np.float32)

    def image_keys(self) -> Iterator[str]:
        """Keys of the images whose features and descriptors are both stored."""
        return iter(self.keys("images") & self.keys("descriptors"))
