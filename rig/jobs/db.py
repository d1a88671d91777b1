"""The jobs database: one SQLite file in WAL mode under the data directory, shared by the queue,
the workers and the scan records (no server on the board).

Every connection waits for locks (`busy_timeout`) instead of failing, writes with
`synchronous=FULL` so a committed transaction survives a power cut, and takes the write lock at the
start of each write transaction (`BEGIN IMMEDIATE`) so two workers never both read a job as free.
The schema is versioned with `PRAGMA user_version`.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import sqlite3
from collections.abc import Iterator
from pathlib import Path

from rig.jobs.errors import DamagedDatabase, QueueError

logger = logging.getLogger(__name__)

DB_NAME = "jobs.sqlite3"
SCHEMA_VERSION = 1
BUSY_TIMEOUT_MS = 30_000

_SCHEMA = """
CREATE TABLE jobs (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    kind          TEXT NOT NULL,
    key           TEXT NOT NULL UNIQUE,
    payload       TEXT NOT NULL,
    state         TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed', 'dead')),
    attempts      INTEGER NOT NULL DEFAULT 0,
    max_attempts  INTEGER NOT NULL,
    generation    INTEGER NOT NULL DEFAULT 0,
    not_before    REAL NOT NULL,
    lease_owner   TEXT,
    lease_token   TEXT,
    lease_expires REAL,
    created       REAL NOT NULL,
    updated       REAL NOT NULL,
    finished      REAL,
    last_error    TEXT,
    result        TEXT
);
CREATE INDEX jobs_ready ON jobs (state, not_before);
CREATE TABLE job_events (
    job_id  INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    at      REAL NOT NULL,
    event   TEXT NOT NULL,
    detail  TEXT
);
CREATE INDEX job_events_job ON job_events (job_id);
CREATE TABLE scans (
    id       INTEGER PRIMARY KEY AUTOINCREMENT,
    bed      TEXT NOT NULL,
    plan     TEXT NOT NULL,
    config   TEXT NOT NULL,
    state    TEXT NOT NULL CHECK (state IN ('running', 'done', 'interrupted')),
    started  REAL NOT NULL,
    ended    REAL,
    runs     INTEGER NOT NULL DEFAULT 1
);
CREATE TABLE scan_plants (
    scan_id   INTEGER NOT NULL REFERENCES scans (id) ON DELETE CASCADE,
    position  INTEGER NOT NULL,
    plant_id  TEXT NOT NULL,
    state     TEXT NOT NULL CHECK (state IN ('pending', 'capturing', 'done', 'failed')),
    stack     TEXT,
    job_id    INTEGER,
    reason    TEXT,
    started   REAL,
    ended     REAL,
    PRIMARY KEY (scan_id, plant_id)
);
"""


def db_path(data_dir: str | Path) -> Path:
    """The jobs database of a data directory."""
    return Path(data_dir) / DB_NAME


def connect(path: str | Path) -> sqlite3.Connection:
    """Open (creating if needed) the jobs database at `path`, in WAL mode with the current schema."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        conn = sqlite3.connect(path, timeout=BUSY_TIMEOUT_MS / 1000, isolation_level=None, check_same_thread=False)
        conn.row_factory = sqlite3.Row
        conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if mode != "wal":
            raise QueueError(f"{path}: SQLite refused WAL mode (journal_mode is {mode!r}); is it on a network file system?")
        conn.execute("PRAGMA synchronous = FULL")
        conn.execute("PRAGMA foreign_keys = ON")
        _migrate(conn, path)
    except sqlite3.Error as exc:
        kind = DamagedDatabase if damaged(exc) else QueueError
        raise kind(f"{path}: cannot open the jobs database: {why(exc)}{full_disk(path)}") from None
    except OSError as exc:
        raise QueueError(f"{path}: cannot create the jobs database: {exc}") from None
    return conn


def _migrate(conn: sqlite3.Connection, path: Path) -> None:
    with write_transaction(conn, path):
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version == SCHEMA_VERSION:
            return
        if version != 0:
            raise QueueError(f"{path}: schema version {version} is not the {SCHEMA_VERSION} this rig reads")
        for statement in _SCHEMA.split(";"):
            if statement.strip():
                conn.execute(statement)
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        logger.info("created jobs database %s", path)


@contextlib.contextmanager
def write_transaction(conn: sqlite3.Connection, where: str | Path) -> Iterator[sqlite3.Connection]:
    """`BEGIN IMMEDIATE` ... `COMMIT`, rolled back on any error; SQLite errors (a full disk, a
    corrupt file) become QueueError naming `where`, and leave the database as it was."""
    try:
        conn.execute("BEGIN IMMEDIATE")
    except sqlite3.Error as exc:
        raise QueueError(f"{where}: cannot start a write: {why(exc)}{full_disk(where)}") from None
    try:
        yield conn
        conn.execute("COMMIT")
    except BaseException as exc:
        try:
            conn.execute("ROLLBACK")
        except sqlite3.Error:
            pass  # SQLite already rolled back (e.g. SQLITE_FULL ends the transaction itself)
        if isinstance(exc, sqlite3.Error):
            raise QueueError(f"{where}: write failed, nothing changed: {why(exc)}{full_disk(where)}") from None
        raise


@contextlib.contextmanager
def reading(where: str | Path, what: str) -> Iterator[None]:
    """SQLite errors of the reads in the block become a QueueError naming `where` and `what`."""
    try:
        yield
    except sqlite3.Error as exc:
        raise QueueError(f"{where}: cannot read {what}: {why(exc)}") from None


def damaged(exc: sqlite3.Error) -> bool:
    """Whether SQLite says the file itself is damaged (the primary code of an extended one)."""
    return ((getattr(exc, "sqlite_errorcode", None) or 0) & 0xFF) in _DAMAGED


def why(exc: sqlite3.Error) -> str:
    """SQLite's words, and what to do when they say the file is damaged."""
    return f"{exc}; {DAMAGED_HINT}" if damaged(exc) else str(exc)


def full_disk(path: str | Path) -> str:
    """'; the disk holding it is full (N kB free)' when the disk of the database at `path` has less
    than FULL_BELOW_BYTES free, else ''. SQLite says 'disk I/O error' when it cannot make the WAL's
    -shm file, which reads like a failing card, not a full one."""
    try:
        free = shutil.disk_usage(Path(path).parent).free
    except OSError:
        return ""
    return f"; the disk holding it is full ({free // 1024} kB free)" if free < FULL_BELOW_BYTES else ""


FULL_BELOW_BYTES = 1 << 20
_DAMAGED = (sqlite3.SQLITE_CORRUPT, sqlite3.SQLITE_NOTADB)
DAMAGED_HINT = "the file is damaged: move it aside with its -wal and -shm files and queue the stacks again (rig queue add)"


def integrity_check(conn: sqlite3.Connection) -> list[str]:
    """`PRAGMA integrity_check`'s findings (['ok'] when the file is sound)."""
    return [row[0] for row in conn.execute("PRAGMA integrity_check")]


def quick_check(conn: sqlite3.Connection, where: str | Path) -> str | None:
    """What `PRAGMA quick_check` finds wrong with the open jobs database (None when sound): a file
    whose header opens can still hold damaged pages that only a later read meets."""
    try:
        rows = [row[0] for row in conn.execute("PRAGMA quick_check")]
    except sqlite3.Error as exc:
        if damaged(exc):
            return str(exc)
        raise QueueError(f"{where}: cannot check the jobs database: {why(exc)}") from None
    return None if rows == ["ok"] else "; ".join(rows[:3])


def set_aside(path: str | Path, stamp: str) -> Path:
    """Rename the damaged jobs database at `path`, with its -wal and -shm files, to
    PATH.damaged-STAMP (kept for a look, never deleted) so that a new one can be made; returns
    the new name of the database file."""
    path = Path(path)
    aside = path.with_name(f"{path.name}.damaged-{stamp}")
    try:
        for suffix in ("-wal", "-shm", ""):  # the database file last: no new file meets an old WAL
            part = path.with_name(path.name + suffix)
            if part.exists():
                part.rename(aside.with_name(aside.name + suffix))
    except OSError as exc:
        raise QueueError(f"{path}: cannot set the damaged jobs database aside: {exc}") from None
    return aside
