"""Errors of the unattended layer (queue, worker, scans); all are RigErrors.

A job body raises `PermanentJobError` for a failure that goes straight to dead; any other
exception is retried with backoff up to the job's cap.
"""

from __future__ import annotations

from rig.core.errors import RigError


class JobsError(RigError):
    """Root of the queue, worker and scan errors."""


class QueueError(RuntimeError, JobsError):
    """The queue database cannot be opened, read or written (the message names the file)."""


class DamagedDatabase(QueueError):
    """SQLite says the queue database's file is damaged (SQLITE_CORRUPT, SQLITE_NOTADB): no retry
    will read it; `rig scan` sets it aside and starts a new one (`rig.jobs.db.set_aside`)."""


class NoSuchJob(LookupError, JobsError):
    """No job has the given id."""


class NotQueueable(ValueError, JobsError):
    """A stack cannot be queued (no COMPLETE marker, unreadable manifest, unsafe id)."""


class LeaseLost(JobsError):
    """The worker no longer holds the job's lease (it expired and another worker took the job, or
    the job was cancelled); the worker must drop the attempt without committing anything."""


class PermanentJobError(ValueError, JobsError):
    """A job that can never succeed as it stands (corrupt stack, malformed payload): dead at once."""


class ScanError(JobsError):
    """A scan cannot start or continue (another scan holds the rig, unknown bed or plan)."""
