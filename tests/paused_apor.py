"""`apor` with a stop at a chosen point, for tests that need a run to be exactly there when they
act (a second run starts, a signal arrives). Usage:

    python tests/paused_apor.py MARKER STEM apor-args...

runs `apor apor-args...`; when a Parquet file whose name starts with STEM has been written under
its temporary name (so a `.tmp` file exists, and during `apor run` the half-built `.<name>.new-*`
folder too), it writes its pid into MARKER and waits there until SIGUSR1, then carries on.
Any other signal is handled by apor as usual."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import apor.io
from apor.cli import main

marker, stem, args = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
released = False


def release(signum: int, frame: object) -> None:
    global released
    released = True


signal.signal(signal.SIGUSR1, release)
write_table = apor.io.pq.write_table


def write_then_stop(table, where, *a, **kw):
    write_table(table, where, *a, **kw)
    if Path(where).name.startswith(f".{stem}") and not marker.exists():
        marker.write_text(str(__import__("os").getpid()))
        while not released:
            time.sleep(0.01)  # a signal's handler runs here (SIGTERM: apor's, raising KeyboardInterrupt)


apor.io.pq.write_table = write_then_stop
sys.argv = ["apor", *args]
main()
