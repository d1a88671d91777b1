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


@pytest.fixture
def damage_jobs_database():
    """`damage(path)`: a jobs database at `path` with 300 queued jobs, checkpointed, then one of its
    pages overwritten, as an SD card can leave it after a power cut."""
    from rig.jobs.queue import JobQueue

    def damage(path: Path) -> Path:
        with JobQueue(path) as q:
            for k in range(300):
                q.add("reconstruct", f"stack:{path.parent}/s{k}", {"pad": "x" * 300})
            q.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        with open(path, "r+b") as f:
            f.seek(4096 * 5)
            f.write(b"\xff" * 4096)
        return path

    return damage
