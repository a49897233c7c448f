"""The viewer's connections, bounded: uvicorn's h11 protocol with the two bounds it lacks.

uvicorn (0.57) times out a connection only between requests (`timeout_keep_alive`), and any byte
received cancels that timer; a connection that sends a request line and one header and then
nothing is kept for ever. Nor does it bound open connections (`limit_concurrency` answers 503 only
to complete requests): a few thousand such clients exhaust the process's file descriptors, and
then accept() fails, logging fails, and the viewer stops answering or exits. So `BoundedH11Protocol`

* closes a connection that has not sent a complete request's headers within HEADER_TIMEOUT_S
  (counted from the connect, or from the previous response; more bytes do not extend it);
* keeps at most `connection_limit()` connections, well inside RLIMIT_NOFILE: at the limit, a new
  connection closes the one that has waited longest without sending a complete request (a
  half-sent or idle one, never one being answered), or, when every one is being answered, is
  itself answered 503 and closed.

The limit leaves RESERVED_FDS descriptors: asyncio accepts up to BACKLOG connections in one go
before any of them is seen here, and closes the ones they displace only on its next turn (uvicorn's default backlog, 2,048, is set down to it), and the
dataset's files, SQLite and its WAL per worker thread need some. Should accept() still run out,
`lifespan` has asyncio report it as one line: its default handler logs a traceback through the
CLI's rich handler, which imports modules lazily, fails with no descriptors left, and that
failure stopped the event loop (the viewer exited).

Request bodies are bounded by guard.read_body (size and time); headers by
`h11_max_incomplete_event_size` (a larger head is a 400).
"""

from __future__ import annotations

import asyncio
import os
import resource
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from functools import partial
from typing import Any

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from apor.llm.untrusted import escape_controls

#: Seconds a connection may take to send a request's headers.
HEADER_TIMEOUT_S = 10.0
#: Seconds an idle connection is kept between requests (uvicorn's default, said here).
KEEP_ALIVE_S = 5
#: Bytes of request line and headers (uvicorn's h11 default, said here).
MAX_HEAD_BYTES = 16 * 1024
#: Connections at most, whatever the descriptor limit (a local viewer has a few readers).
MAX_CONNECTIONS = 1000
#: Listen backlog, and so the most connections asyncio accepts in one go.
BACKLOG = 128
#: Descriptors left for two accept bursts (one being opened, the connections it closes not yet
#: closed) and everything else (dataset files, SQLite and its WAL per worker thread).
RESERVED_FDS = 2 * BACKLOG + 64
_BUSY_TEXT = b"every connection is being answered; try again\n"
BUSY = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: text/plain; charset=utf-8\r\nconnection: close\r\n"
        b"content-length: %d\r\n\r\n%s" % (len(_BUSY_TEXT), _BUSY_TEXT))


def connection_limit() -> int:
    """MAX_CONNECTIONS, or fewer when the soft RLIMIT_NOFILE leaves less after RESERVED_FDS."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return MAX_CONNECTIONS
    return max(8, min(MAX_CONNECTIONS, soft - RESERVED_FDS))


class BoundedH11Protocol(H11Protocol):
    """See the module docstring. `max_connections` counts this server's open connections."""

    def __init__(self, *args: Any, max_connections: int, header_timeout: float = HEADER_TIMEOUT_S, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.max_connections = max_connections
        self.header_timeout = header_timeout
        self.waiting_since = 0.0
        self._header_deadline: Any = None

    def connection_made(self, transport: Any) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self.max_connections and not self._close_longest_waiting():
            transport.write(BUSY)
            transport.close()
            return
        self._wait_for_request()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._wait_for_request()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._header_deadline is not None:
            self._header_deadline.cancel()
        super().connection_lost(exc)

    @property
    def waiting_for_request(self) -> bool:
        """Open, and no request being answered: before the first one's headers or between two."""
        return (
            not self.transport.is_closing()
            and self.conn.their_state is h11.IDLE
            and (self.cycle is None or self.cycle.response_complete)
        )

    def _wait_for_request(self) -> None:
        self.waiting_since = self.loop.time()
        if self._header_deadline is not None:
            self._header_deadline.cancel()
        self._header_deadline = self.loop.call_later(self.header_timeout, self._headers_late, self.cycle)

    def _headers_late(self, cycle: Any) -> None:
        """The deadline armed when `cycle` ended (None: at connect) passed: close unless a request came since."""
        if self.cycle is cycle and self.waiting_for_request:
            self.transport.close()

    def _close_longest_waiting(self) -> bool:
        """Close the other connection that has waited longest for a request; False if none waits."""
        waiting = [c for c in self.connections if c is not self and isinstance(c, BoundedH11Protocol) and c.waiting_for_request]
        if not waiting:
            return False
        min(waiting, key=lambda c: c.waiting_since).transport.close()
        return True


def uvicorn_config(app: Any) -> uvicorn.Config:
    """The viewer's uvicorn settings: BoundedH11Protocol, the backlog, keep-alive and head size."""
    return uvicorn.Config(
        app, log_level="warning", access_log=False, backlog=BACKLOG,
        http=partial(BoundedH11Protocol, max_connections=connection_limit()),  # type: ignore[arg-type]
        timeout_keep_alive=KEEP_ALIVE_S, h11_max_incomplete_event_size=MAX_HEAD_BYTES,
    )


def report_loop_error(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
    """asyncio's own errors (accept() out of descriptors, a task that failed) as one line on
    stderr, written without importing or opening anything, and never raising."""
    exc = context.get("exception")
    line = f"apor view: {context.get('message', 'event loop error')}" + (f": {exc!r}" if exc else "")
    try:
        os.write(2, (escape_controls(line) + "\n").encode("utf-8", "replace"))
    except OSError:
        pass  # stderr gone: nothing left to tell


@asynccontextmanager
async def lifespan(app: Any) -> AsyncIterator[None]:
    """The app's lifespan: asyncio errors go to `report_loop_error` while it serves."""
    asyncio.get_running_loop().set_exception_handler(report_loop_error)
    yield
