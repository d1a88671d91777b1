"""Fixtures shared by every test package: where the real data sets live (the reconstruction's
acceptance tests and the importers' tests read them).

The data directory is `../shared/data` next to the repository, or `$RIG_SHARED_DATA`. Tests that
need a data set skip with a message naming the missing folder.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (CI must not go red on a draw that the last
# run did not make); `pytest --hypothesis-profile=explore` draws new ones to look for failures.
settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile("repeatable")

# A suite started in the background of a non-interactive shell inherits SIGINT ignored, and an
# ignored SIGINT is inherited across exec: the Ctrl-C tests (a SIGINT sent to a real `rig`
# process, or to this one inside a dynamixel-sdk call) would then test nothing. Python's own
# handler here makes the children start with the default disposition, as from a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def shared_data_dir() -> Path:
    env = os.environ.get("RIG_SHARED_DATA")
    return Path(env) if env else Path(__file__).parents[1].parent / "shared" / "data"


@pytest.fixture
def shared_data():
    """Return a function name -> Path of a real data set; skips when it is absent."""

    def get(name: str) -> Path:
        path = shared_data_dir() / name
        if not path.is_dir():
            pytest.skip(f"real data set {name!r} not found at {path} (set RIG_SHARED_DATA)")
        return path

    return get


@pytest.fixture(autouse=True)
def _own_data_dir(tmp_path_factory, monkeypatch):
    """Each test's captures keep their records (the jobs database, the winch-position record) in a
    data directory of its own, not in ~/rig-data, where one test's lost winch position would
    refuse the next test's homing. A test that sets RIG_DATA_DIR itself overrides this."""
    if "RIG_DATA_DIR" not in os.environ:
        monkeypatch.setenv("RIG_DATA_DIR", str(tmp_path_factory.mktemp("rig-data")))
