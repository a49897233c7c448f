"""The simulated continuous-batching server: answers over real HTTP, its overload mode, its books."""

from __future__ import annotations

import json
import socket
import struct
import sys
import threading
import time

import httpx2
import pytest
from support.batching_server import ContinuousBatch, batching_server
from support.fault_server import keyed_enum_schema

pytestmark = pytest.mark.timeout(60)

SCHEMA = keyed_enum_schema(["mug", "book"], ["shelf_a.top", "UNPLACED"])


def body(i: int) -> dict:
    return {
        "model": "fault-model",
        "messages": [{"role": "user", "content": f"Arrangement {i}"}],
        "response_format": {"type": "json_schema", "json_schema": {"name": "a", "schema": SCHEMA, "strict": True}},
    }


def wait_until(condition, what: str) -> None:
    deadline = time.monotonic() + 30
    while not condition():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.01)


def test_answers_are_the_fault_servers_and_every_token_is_accounted_for():
    with batching_server(capacity_tps=1e6, per_request_tps=1e5) as server:
        answers = [httpx2.post(f"{server.url}/chat/completions", json=body(i)).json() for i in range(5)]
        pacer = server.pacer
    assert all(set(json.loads(a["choices"][0]["message"]["content"])) == {"mug", "book"} for a in answers)
    assert pacer.answered == 5 and pacer.tokens == sum(a["usage"]["completion_tokens"] for a in answers)


def test_above_n_decoding_it_answers_429_with_retry_after():
    # One token per hour: the two admitted requests decode until the server stops.
    server = batching_server(capacity_tps=2 / 3600, per_request_tps=1 / 3600, overload_above=2, retry_after="3")
    with server:
        url = f"{server.url}/chat/completions"
        blocked = [threading.Thread(target=post_quietly, args=(url, body(i)), daemon=True) for i in range(2)]
        for thread in blocked:
            thread.start()
        wait_until(lambda: server.pacer.peak_in_flight == 2, "two requests decoding")
        refused = httpx2.post(url, json=body(9))
        assert refused.status_code == 429 and refused.headers["retry-after"] == "3"
        assert server.stats.faults["overloaded"] == 1 and server.pacer.rejected == 1
    for thread in blocked:
        thread.join(timeout=10)
        assert not thread.is_alive()  # stopping the server released them


def post_quietly(url: str, payload: dict) -> None:
    try:
        httpx2.post(url, json=payload, timeout=60)
    except httpx2.HTTPError:
        pass  # the server stopped while it decoded


def listen_backlog(server) -> int:
    """The backlog the kernel holds for the server's listening socket (Linux TCP_INFO: for a
    listener, tcpi_sacked is the accept queue's maximum, as `ss -l` shows it in Send-Q)."""
    info = server._server.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 104)
    return struct.unpack_from("I", info, 28)[0]  # after 8 one-byte fields and 5 u32 (rto ... unacked)


@pytest.mark.skipif(sys.platform != "linux", reason="reads the backlog with Linux's TCP_INFO")
def test_backlog_sets_the_listen_backlog_of_the_real_socket():
    with batching_server(capacity_tps=1e6, per_request_tps=1e5, backlog=5) as small:
        assert small.backlog == 5 and listen_backlog(small) == 5
        answer = httpx2.post(f"{small.url}/chat/completions", json=body(1))  # it still answers
        assert answer.status_code == 200
    with batching_server(capacity_tps=1e6, per_request_tps=1e5) as default:
        assert listen_backlog(default) == 512  # the fault server's, for hundreds of connections at once


def test_capacities_and_the_backlog_must_be_positive():
    with pytest.raises(ValueError):
        ContinuousBatch(0, 10)
    with pytest.raises(ValueError, match="backlog"):
        batching_server(capacity_tps=1e6, per_request_tps=1e5, backlog=0)
