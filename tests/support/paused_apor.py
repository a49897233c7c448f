"""`apor` with a stop at a chosen point, for tests that need a run to be exactly there when they
act (a second run starts, a signal arrives). Usage:

    python tests/support/paused_apor.py MARKER STOP apor-args...

runs `apor apor-args...` and stops at STOP: it writes its pid into MARKER and waits there until
SIGUSR1, then carries on. Any other signal is handled by apor as usual. STOP is either

- a file-name stem: the stop comes when a Parquet file whose name starts with STEM has been
  written under its temporary name (so a `.tmp` file exists, and during `apor run` the
  half-built `.<name>.new-*` folder too); or
- `rename:PATTERN`: the stop comes right after the first `os.rename` whose destination path
  matches the fnmatch PATTERN (e.g. `rename:*/.apor-mini.new-*/reviews`: the export has moved the
  reviews into its new folder); or
- `exchange`: the stop comes right after the export's swap traded the new folder and the dataset
  (apor.stages.export.exchange_paths), before the old folder is deleted.
"""

from __future__ import annotations

import fnmatch
import os
import signal
import sys
import time
from pathlib import Path

import apor.io
from apor.cli import main

marker, stop, args = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
released = False


def release(signum: int, frame: object) -> None:
    global released
    released = True


def wait_here() -> None:
    if marker.exists():
        return  # stop once
    marker.write_text(str(os.getpid()))
    while not released:
        time.sleep(0.01)  # a signal's handler runs here (SIGTERM: apor's, raising KeyboardInterrupt)


signal.signal(signal.SIGUSR1, release)

if stop.startswith("rename:"):
    pattern, rename = stop.removeprefix("rename:"), os.rename

    def rename_then_stop(src, dst, *a, **kw):
        rename(src, dst, *a, **kw)
        if fnmatch.fnmatchcase(os.fspath(dst), pattern):
            wait_here()

    os.rename = rename_then_stop
elif stop == "exchange":
    import apor.stages.export as export

    exchange = export.exchange_paths

    def exchange_then_stop(a, b):
        traded = exchange(a, b)
        if traded:
            wait_here()
        return traded

    export.exchange_paths = exchange_then_stop
else:
    write_table = apor.io.pq.write_table

    def write_then_stop(table, where, *a, **kw):
        write_table(table, where, *a, **kw)
        if Path(where).name.startswith(f".{stop}"):
            wait_here()

    apor.io.pq.write_table = write_then_stop

sys.argv = ["apor", *args]
main()
