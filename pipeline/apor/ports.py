"""TCP ports given on the command line (`apor view --port`, `apor llm serve --port`), checked
before anything binds: a port out of range is one line, not the socket library's OverflowError."""

from __future__ import annotations

from apor.errors import AporError

HIGHEST_PORT = 65535


def check_ports(first: int, count: int = 1) -> None:
    """AporError unless `first` is 0 (any free port) or `first` and the `count - 1` ports after it
    (one server each) are all TCP ports, 1 to 65535."""
    if first == 0:
        return
    if not 1 <= first <= HIGHEST_PORT:
        raise AporError(f"--port {first}: must be 0 to {HIGHEST_PORT} (0: any free port)")
    last = first + count - 1
    if last > HIGHEST_PORT:
        raise AporError(
            f"--port {first}: {count} servers take ports {first} to {last}, past {HIGHEST_PORT}; "
            f"give at most {HIGHEST_PORT - count + 1} (0: any free ports)"
        )
