"""A simulated continuous-batching GPU server (vLLM, SGLang): a real HTTP server on 127.0.0.1.

    from support.batching_server import ContinuousBatch, batching_server, batching_server_process
    with batching_server(capacity_tps=20_000, per_request_tps=200) as server:   # a FaultServer
        settings = LLMSettings(base_urls=[server.url], model=server.model)
        ...
        server.pacer.tokens, server.pacer.peak_in_flight, server.pacer.rejected

    with batching_server_process(20_000, 200) as server:     # the same in a process of its own
        ... server.url, server.model, server.books() ...     # books(): the pacer's counters

    PYTHONPATH=tests python -m support.batching_server --capacity 20000 --per-request 200 --backlog 5   # by hand

It is tests/support/fault_server.py (same endpoints, same answers: valid JSON for the request's schema,
decided by the body's hash; any of its faults can be added) whose answers take the time a
continuous-batching server would take:

- the server decodes at most `capacity_tps` completion tokens per second in all, and one
  request at most `per_request_tps`: with n requests decoding, each advances at
  min(per_request_tps, capacity_tps / n) tokens/s (fluid processor sharing, recomputed at every
  arrival and departure), so an answer of T tokens alone takes T / per_request_tps seconds and,
  with n steady, T / min(S, C / n);
- with `overload_above=N`, a request arriving while N are decoding is answered at once with
  HTTP 429 and `Retry-After: retry_after` (a server whose queue is full, or a rate limit);
- a request's completion tokens are len(content) // 4, as the fault server reports them
  (about 175 for a 20-object arrangement);
- `backlog=N` (`--backlog N`) is the listen backlog of its socket: how many connections the
  kernel holds completed but not yet accepted (512 unless set; cpp-httplib, llama.cpp's server,
  listens with 128). A burst of more new connections than that meets the kernel's answer to a
  full accept queue: a SYN dropped (the connect waits for its retransmission, 1 s, then 3 s...)
  or, where the kernel resets instead (Linux's tcp_abort_on_overflow, other systems), a
  connection reset before the request was sent. Connections already accepted are not affected.

One scheduler thread keeps the shared "virtual time" (tokens decoded per request so far) and
wakes each request when its own tokens are done: O(log n) per request, so hundreds of requests
in flight cost the machine little. Prompt processing is free (only completion tokens count).
Benchmarks run it in a process of its own (`batching_server_process`), as a GPU server is: in
the client's process, its hundreds of handler threads would compete with the client for the GIL.
"""

from __future__ import annotations

import heapq
import itertools
import multiprocessing
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection

from support.fault_server import FaultConfig, FaultServer, _Server


class ContinuousBatch:
    """The pacer of a FaultServer: fluid processor sharing of `capacity_tps` among requests."""

    def __init__(
        self,
        capacity_tps: float,
        per_request_tps: float,
        *,
        overload_above: int | None = None,
        retry_after: str = "1",
    ):
        if capacity_tps <= 0 or per_request_tps <= 0:
            raise ValueError("capacities must be positive")
        self.capacity_tps = capacity_tps
        self.per_request_tps = per_request_tps
        self.overload_above = overload_above
        self.retry_after = retry_after
        self.tokens = 0  # completion tokens decoded (answers sent)
        self.answered = 0
        self.rejected = 0  # 429s of the overload mode
        self.peak_in_flight = 0
        self._lock = threading.Condition()
        self._decoding: list[tuple[float, int, threading.Event]] = []  # heap of (virtual finish, seq, done)
        self._virtual = 0.0  # tokens each decoding request has received so far
        self._updated = time.monotonic()
        self._seq = itertools.count()
        self._closed = False
        self._scheduler = threading.Thread(target=self._schedule, daemon=True, name="continuous-batch")
        self._scheduler.start()

    def __repr__(self) -> str:
        return (
            f"ContinuousBatch(C={self.capacity_tps:g} tok/s, S={self.per_request_tps:g} tok/s, "
            f"overload_above={self.overload_above})"
        )

    def decode(self, tokens: int) -> bool:
        """Block until `tokens` are decoded; False at once when overloaded (or closed)."""
        done = threading.Event()
        with self._lock:
            if self._closed or (self.overload_above is not None and len(self._decoding) >= self.overload_above):
                self.rejected += 1
                return False
            self._advance()
            heapq.heappush(self._decoding, (self._virtual + tokens, next(self._seq), done))
            self.peak_in_flight = max(self.peak_in_flight, len(self._decoding))
            self._lock.notify()  # every request's speed changed: the scheduler recomputes
        done.wait()
        with self._lock:
            if self._closed:
                return False
            self.tokens += tokens
            self.answered += 1
        return True

    def close(self) -> None:
        with self._lock:
            self._closed = True
            for _, _, done in self._decoding:
                done.set()
            self._decoding.clear()
            self._lock.notify()
        self._scheduler.join(timeout=5)

    def _rate(self) -> float:
        """Tokens/s of each request decoding now."""
        return min(self.per_request_tps, self.capacity_tps / max(1, len(self._decoding)))

    def _advance(self) -> None:
        """Move virtual time to now (called under the lock before the number decoding changes)."""
        now = time.monotonic()
        if self._decoding:
            self._virtual += self._rate() * (now - self._updated)
        self._updated = now

    def _schedule(self) -> None:
        with self._lock:
            while not self._closed:
                self._advance()
                while self._decoding and self._decoding[0][0] <= self._virtual + 1e-9:
                    _, _, done = heapq.heappop(self._decoding)
                    done.set()
                timeout = (self._decoding[0][0] - self._virtual) / self._rate() if self._decoding else None
                self._lock.wait(timeout)


class _BacklogServer(_Server):
    """The fault server's socket server, listening with a backlog of `backlog` connections."""

    def __init__(self, backlog: int, config: FaultConfig, pacer: ContinuousBatch):
        self.request_queue_size = backlog  # what TCPServer.__init__ passes to listen()
        super().__init__(config, pacer)


class BatchingServer(FaultServer):
    """A FaultServer paced by a ContinuousBatch, listening with `backlog` (None: the fault server's 512)."""

    def __init__(self, pacer: ContinuousBatch, config: FaultConfig | None = None, *, backlog: int | None = None):
        super().__init__(config, pacer=pacer)
        self.backlog = backlog

    def _make_server(self) -> _Server:
        if self.backlog is None:
            return super()._make_server()
        assert isinstance(self.pacer, ContinuousBatch)
        return _BacklogServer(self.backlog, self.config, self.pacer)


def batching_server(
    capacity_tps: float,
    per_request_tps: float,
    *,
    overload_above: int | None = None,
    retry_after: str = "1",
    faults: FaultConfig | None = None,
    backlog: int | None = None,
) -> BatchingServer:
    """A BatchingServer (not started: use `with` or `.start()`); the module docstring says what
    each argument does."""
    if backlog is not None and backlog < 1:
        raise ValueError(f"the listen backlog must be at least 1, got {backlog}")
    pacer = ContinuousBatch(capacity_tps, per_request_tps, overload_above=overload_above, retry_after=retry_after)
    return BatchingServer(pacer, faults, backlog=backlog)


@dataclass
class ServerProcess:
    url: str
    model: str
    _conn: Connection

    def books(self) -> dict[str, float]:
        """The pacer's counters now: tokens, answered, rejected, peak_in_flight."""
        self._conn.send("books")
        return self._conn.recv()


def _serve(
    conn: Connection, capacity_tps: float, per_request_tps: float, overload_above: int | None, backlog: int | None
) -> None:
    with batching_server(capacity_tps, per_request_tps, overload_above=overload_above, backlog=backlog) as server:
        conn.send((server.url, server.model))
        while conn.recv() == "books":
            pacer = server.pacer
            conn.send({name: getattr(pacer, name) for name in ("tokens", "answered", "rejected", "peak_in_flight")})


@contextmanager
def batching_server_process(
    capacity_tps: float, per_request_tps: float, *, overload_above: int | None = None, backlog: int | None = None
) -> Iterator[ServerProcess]:
    """`batching_server` (no other faults) in a child process, stopped on exit."""
    ours, theirs = multiprocessing.Pipe()
    process = multiprocessing.Process(
        target=_serve, args=(theirs, capacity_tps, per_request_tps, overload_above, backlog), daemon=True
    )
    process.start()
    try:
        url, model = ours.recv()
        yield ServerProcess(url, model, ours)
    finally:
        ours.send("stop")
        process.join(timeout=10)
        if process.is_alive():
            process.kill()


if __name__ == "__main__":  # a manual run: PYTHONPATH=tests python -m support.batching_server --backlog 5
    import argparse

    parser = argparse.ArgumentParser(description="The simulated continuous-batching GPU server on 127.0.0.1.")
    parser.add_argument("--capacity", type=float, default=20_000, help="completion tokens/s in all")
    parser.add_argument("--per-request", type=float, default=200, help="completion tokens/s of one request at most")
    parser.add_argument("--overload-above", type=int, default=None, help="answer 429 above this many decoding")
    parser.add_argument("--backlog", type=int, default=None, help="the listen backlog of its socket (default 512)")
    args = parser.parse_args()
    server = batching_server(args.capacity, args.per_request, overload_above=args.overload_above, backlog=args.backlog)
    with server as s:
        listening = f"{s.url} (model {s.model}, {s.pacer}, listen backlog {args.backlog or 512})"
        print(f"batching server at {listening}; Ctrl-C to stop", flush=True)
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
