"""Preloaded by the forkserver in test_workers.py: notes how SIGINT is handled while the server
imports (the file named by RIG_SIGINT_PROBE)."""

import os
import signal

with open(os.environ["RIG_SIGINT_PROBE"], "w") as probe:
    probe.write("ignored" if signal.getsignal(signal.SIGINT) is signal.SIG_IGN else "raises")
