"""A hostile OpenAI-compatible server: the fault server's honest answers (tests/support/fault_server.py)
with one hostile behaviour on top, for the client's hardening tests.

    with HostileServer(Hostility("trickle", trickle_s=0.05)) as server:
        settings = LLMSettings(base_urls=[server.url], model=server.model, request_timeout_s=0.5)
        ...
        assert server.hostile.trickled < server.hostile.trickle_total

A real HTTP server on 127.0.0.1 and a free port, like the fault server (ThreadingHTTPServer in
a background thread, stopped by `stop()` or the `with` block; a trickle stops with it). The
fault server's own faults (FaultConfig, second argument) still apply underneath.

Behaviours of POST /v1/chat/completions (`Hostility.kind`):
- "trickle": a well-formed 200 answer sent one byte every `trickle_s` seconds, so each read is
  quick and the whole is slow; `stats.trickled` counts the bytes sent before the client hung up;
- "gzip_bomb": a 200 body with Content-Encoding gzip: `bomb_bytes` zeros, compressed about
  1000:1 (256 MiB -> 260 kB; 1 GiB -> 1 MB);
- "huge": a well-formed 200 answer whose content has `huge_bytes` characters, with a
  Content-Length, or without one (chunked) when `chunked`;
- "echo_key": a careless proxy: the first attempt of every request is an HTTP 500 quoting the
  Authorization header in every form (as is, bytes repr, JSON-escaped, percent-encoded); later
  attempts are honest answers with the header appended to the content and put in `model`;
- "wrong_shape": a 200 body that is valid JSON but not a chat completion (`shape` names one of
  WRONG_SHAPES);
- "escapes": the first attempt of every request is an HTTP 500 whose message carries ANSI CSI,
  OSC and bidi controls; later attempts are honest answers with one more key made of such
  controls (so the answer names an unknown object);
- "other_model": honest answers whose `model` field says `served_model`;
- "busy": HTTP 429 with `Retry-After: retry_after` whenever another completion is in flight
  (a healthy server at its limit); `stats.refused_busy` counts them;
- "surrogates": the first attempt of every request is an HTTP 500 whose message holds a lone
  surrogate (JSON-escaped); later attempts are honest answers whose `model` ends in one;
- "bad_answer": every completion, the probe's included, is a well-formed 200 whose content is
  BAD_ANSWERS[`answer`]: "nested" (100 kB of `[`, past every recursion limit), "digits" (an
  integer of 10**6 digits, past Python's 4,300), "surrogate" (a lone surrogate, JSON-escaped as
  `\\ud800` in the body: no UTF-8 can hold it), "literal" (a valid Python literal of 3.9 MB, under
  the client's 4 MB body limit, that `ast.literal_eval` needs about 1.9 GB to read).
And of GET /v1/models (`Hostility.models`): "honest", or "echo_key": HTTP 500 quoting the
Authorization header in every form.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass, field
from functools import cache
from typing import Literal
from urllib.parse import quote

from support.fault_server import FaultConfig, FaultServer, _Handler, _Server, completion_body

LONE_SURROGATE = "\ud800"
ESCAPES = "\x1b[31mred\x1b[0m \x1b]0;owned-title\x07 \x1b]8;;http://evil.example/\x07link\x1b]8;;\x07 \u202eevil\x9b2J"

_CHOICE = {"index": 0, "message": {"role": "assistant", "content": "{}"}, "finish_reason": "stop"}
WRONG_SHAPES: dict[str, object] = {
    "choices_of_strings": {"choices": ["hello"]},
    "choices_empty": {"choices": []},
    "choices_an_object": {"choices": {"0": _CHOICE}},
    "message_a_string": {"choices": [{"message": "hello", "finish_reason": "stop"}]},
    "content_a_list": {"choices": [{"message": {"content": ["hello"]}, "finish_reason": "stop"}]},
    "usage_not_a_number": {"choices": [_CHOICE], "usage": {"prompt_tokens": "lots"}},
    "usage_negative": {"choices": [_CHOICE], "usage": {"prompt_tokens": -5, "completion_tokens": 1}},
    "usage_a_list": {"choices": [_CHOICE], "usage": [1, 2]},
    "usage_past_sqlite_integer": {"choices": [_CHOICE], "usage": {"prompt_tokens": 10**30, "completion_tokens": 1}},
    "usage_past_the_token_bound": {"choices": [_CHOICE], "usage": {"prompt_tokens": 1, "completion_tokens": 2**31}},
    "model_a_number": {"choices": [_CHOICE], "model": 7},
    "body_a_list": [1, 2, 3],
    "body_a_string": "hello",
    "body_null": None,
}
BAD_ANSWERS: dict[str, str] = {
    "nested": "[" * 100_000,
    "digits": "1" * 10**6,
    "surrogate": f'{{"mug": "{LONE_SURROGATE}"}}',
    "literal": "{'summary': {'mug': [" + "1," * 1_950_000 + "]}}",
}


@dataclass(frozen=True)
class Hostility:
    kind: Literal[
        "honest", "trickle", "gzip_bomb", "huge", "echo_key", "wrong_shape", "escapes", "other_model", "busy",
        "surrogates", "bad_answer",
    ] = "honest"
    models: Literal["honest", "echo_key"] = "honest"
    trickle_s: float = 0.05
    bomb_bytes: int = 2**28
    huge_bytes: int = 8_000_000
    chunked: bool = False
    shape: str = "choices_of_strings"
    served_model: str = "other-model-v2"
    retry_after: str = "0"
    answer: str = "nested"  # a key of BAD_ANSWERS


@dataclass
class HostileStats:
    trickled: int = 0  # bytes of trickled bodies sent before the client hung up
    trickle_total: int = 0  # bytes a trickled body has in all
    refused_busy: int = 0  # 429 answers of the "busy" behaviour
    bodies: list[bytes] = field(default_factory=list)  # request bodies received, in order


def echoed(value: str) -> str:
    """`value` in every form a careless server may quote it."""
    return f"{value} | {value.encode()!r} | {json.dumps(value)} | {quote(value, safe='')}"


@cache
def gzip_bomb(size: int) -> bytes:
    """`size` zero bytes, gzip-compressed (about 1 MB per GiB)."""
    compressor = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    block = bytes(2**20)
    parts = [compressor.compress(block) for _ in range(size // len(block))]
    parts.append(compressor.compress(bytes(size % len(block))))
    parts.append(compressor.flush())
    return b"".join(parts)


class _HostileHandler(_Handler):
    server: _HostileServer

    def _attempt(self, digest: str) -> int:
        with self.server.lock:
            return self.server.stats.per_body[digest]

    def do_GET(self) -> None:
        if self.server.hostility.models == "echo_key" and self.path.rstrip("/") == "/v1/models":
            self._authorized()
            quoted = echoed(str(self.headers.get("Authorization")))
            self._send_json(500, {"error": {"message": f"model list failed for {quoted}"}})
            return
        super().do_GET()

    def _complete(self, body: dict, digest: str, fault: str | None) -> None:
        hostility, server = self.server.hostility, self.server
        with server.lock:
            server.hostile.bodies.append(json.dumps(body).encode())
        kind = hostility.kind
        if kind == "trickle":
            self._trickle(json.dumps(completion_body(json.dumps({"mug": "shelf_a.top"}), body.get("model"), digest)).encode())
        elif kind == "gzip_bomb":
            self._send_bytes(200, gzip_bomb(hostility.bomb_bytes), {"Content-Encoding": "gzip"})
        elif kind == "huge":
            payload = completion_body("x" * hostility.huge_bytes, body.get("model"), digest)
            self._send_bytes(200, json.dumps(payload).encode(), chunked=hostility.chunked)
        elif kind == "wrong_shape":
            self._send_json(200, WRONG_SHAPES[hostility.shape])
        elif kind == "bad_answer":
            self._send_json(200, completion_body(BAD_ANSWERS[hostility.answer], body.get("model"), digest))
        elif kind == "echo_key" and self._attempt(digest) == 1:
            self._send_json(500, {"error": {"message": f"upstream failed for {echoed(str(self.headers.get('Authorization')))}"}})
        elif kind == "escapes" and self._attempt(digest) == 1:
            self._send_json(500, {"error": {"message": f"upstream failed: {ESCAPES}"}})
        elif kind == "surrogates" and self._attempt(digest) == 1:
            self._send_json(500, {"error": {"message": f"upstream failed: {LONE_SURROGATE}"}})
        elif kind == "busy" and self._busy():
            self._send_json(429, {"error": {"message": "busy: one request at a time"}}, {"Retry-After": hostility.retry_after})
        else:
            super()._complete(body, digest, fault)

    def _busy(self) -> bool:
        with self.server.lock:
            busy = self.server.current > 1
            if busy:
                self.server.hostile.refused_busy += 1
        return busy

    def _send_json(self, status: int, payload: object, headers: dict[str, str] | None = None) -> None:
        """Honest 200 completions pass through here: the hostile kinds that alter them do it here."""
        kind = self.server.hostility.kind
        if status == 200 and kind in ("echo_key", "escapes", "other_model", "surrogates") and isinstance(payload, dict) \
                and "choices" in payload:
            message = payload["choices"][0]["message"]
            if kind == "echo_key":
                auth = str(self.headers.get("Authorization"))
                message["content"] = f"{message.get('content')} (Authorization: {echoed(auth)})"
                payload["model"] = auth
            elif kind == "escapes":
                try:
                    answer = json.loads(message.get("content") or "")
                except ValueError:
                    answer = None
                if isinstance(answer, dict):
                    answer[ESCAPES] = "UNPLACED"
                    message["content"] = json.dumps(answer)
            elif kind == "other_model":
                payload["model"] = self.server.hostility.served_model
            elif kind == "surrogates":
                payload["model"] = f"{payload['model']}{LONE_SURROGATE}"
        super()._send_json(status, payload, headers)

    # -- plumbing

    def _trickle(self, data: bytes) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        with self.server.lock:
            self.server.hostile.trickle_total = len(data)
        for i in range(len(data)):
            if self.server.stopping.wait(self.server.hostility.trickle_s):
                break
            try:
                self.wfile.write(data[i : i + 1])
                self.wfile.flush()
            except OSError:
                break
            with self.server.lock:
                self.server.hostile.trickled += 1
        self.close_connection = True


class _HostileServer(_Server):
    def __init__(self, config: FaultConfig, hostility: Hostility):
        super().__init__(config, None, handler=_HostileHandler)
        self.hostility = hostility
        self.hostile = HostileStats()


class HostileServer(FaultServer):
    """`HostileServer(Hostility(...), FaultConfig(...))`; `hostile` is a snapshot of HostileStats."""

    def __init__(self, hostility: Hostility, config: FaultConfig | None = None):
        super().__init__(config)
        self.hostility = hostility

    def _make_server(self) -> _Server:
        return _HostileServer(self.config, self.hostility)

    @property
    def hostile(self) -> HostileStats:
        server = self._server
        assert isinstance(server, _HostileServer), "server not started"
        with server.lock:
            s = server.hostile
            return HostileStats(s.trickled, s.trickle_total, s.refused_busy, list(s.bodies))


__all__ = [
    "BAD_ANSWERS", "ESCAPES", "LONE_SURROGATE", "WRONG_SHAPES", "HostileServer", "HostileStats", "Hostility", "echoed",
    "gzip_bomb",
]
