"""Reading a process's memory figures from /proc."""

import os
import sys

import pytest

from rig.core.procfs import proc_field_bytes

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")


def test_this_process_peak_is_at_least_its_resident_set_now():
    with open("/proc/self/statm", encoding="ascii") as f:
        rss_bytes = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    peak = proc_field_bytes(os.getpid(), "status", "VmHWM")
    assert peak is not None and peak >= rss_bytes > 1_000_000
    assert 0 < proc_field_bytes(os.getpid(), "smaps_rollup", "Pss") <= peak


def test_a_missing_process_file_or_field_gives_none():
    assert proc_field_bytes(2**22 + 12345, "status", "VmHWM") is None  # above Linux's pid limit
    assert proc_field_bytes(os.getpid(), "no-such-file", "VmHWM") is None
    assert proc_field_bytes(os.getpid(), "status", "NoSuchField") is None
