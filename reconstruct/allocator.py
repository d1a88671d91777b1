"""glibc allocator settings for the image workers (Linux only; elsewhere a no-op).

SIFT allocates and frees tens of megabytes of pyramid per image. With glibc's defaults those
blocks are mmap'd and unmapped on every call (or the heap top is trimmed and re-grown), so each
image pays for page faults on fresh, zeroed pages, a large part of OpenCV's SIFT time
(bench/RESULTS.md). Keeping such blocks in
the heap (a fixed mmap threshold, and no trimming below it) removes that cost; a worker then
holds on to its peak heap, which is a few hundred megabytes at most and is returned when the
pool shuts down.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging
import sys
from collections.abc import Callable

logger = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1  # mallopt parameter numbers from glibc's <malloc.h>
_M_MMAP_THRESHOLD = -3


@functools.cache
def _libc_function(name: str, argtypes: tuple[type, ...], restype: type) -> Callable[..., int] | None:
    """glibc's function `name` with its C signature set, looked up once per process (finding
    libc runs a helper program); None where there is none (not Linux/glibc)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        function = getattr(ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6"), name)
    except (OSError, AttributeError):
        return None
    function.argtypes, function.restype = argtypes, restype
    return function


def keep_large_blocks_in_heap(mmap_threshold_bytes: int = 256 << 20, trim_threshold_bytes: int = 512 << 20) -> bool:
    """Set glibc's mmap and trim thresholds (mallopt). Returns False where that is not
    possible (not Linux/glibc); the process then runs with the platform's defaults."""
    mallopt = _libc_function("mallopt", (ctypes.c_int, ctypes.c_int), ctypes.c_int)
    if mallopt is None:
        if sys.platform.startswith("linux"):
            logger.debug("no glibc mallopt: allocator left at its defaults")
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, mmap_threshold_bytes)) and bool(mallopt(_M_TRIM_THRESHOLD, trim_threshold_bytes))


def release_free_heap() -> bool:
    """Hand the heap's free pages back to the system (glibc malloc_trim), so that what a stage
    freed (with `keep_large_blocks_in_heap` the heap is never trimmed by itself) does not stay
    in the process's resident memory beside the next stage's. False where that is not possible."""
    trim = _libc_function("malloc_trim", (ctypes.c_size_t,), ctypes.c_int)
    return False if trim is None else bool(trim(0))
