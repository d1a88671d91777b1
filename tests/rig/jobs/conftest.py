import os
import subprocess
import sys
from pathlib import Path

import pytest

# jobs_synthetic.py is imported by name in worker child processes and Dask workers too: they get
# this directory through the executors' sys.path hand-over.
HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)


@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A 256 KiB tmpfs (root only): a real full disk."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a tmpfs needs root: the injected-ENOSPC test covers the same path")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=True)
