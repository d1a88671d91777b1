"""Figures of a process read from Linux's /proc, for the memory a scheduler or benchmark watches."""

from __future__ import annotations


def proc_field_bytes(pid: int, file: str, field: str) -> int | None:
    """The value of `field` (e.g. "VmHWM" in "status", "Pss" in "smaps_rollup") of process `pid`,
    which /proc gives in kB, in bytes; None where the process, the file or the field is not there."""
    prefix = field + ":"
    try:
        with open(f"/proc/{pid}/{file}", encoding="ascii") as f:
            for line in f:
                if line.startswith(prefix):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None
