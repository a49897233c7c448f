"""A real OpenAI-compatible HTTP server with injectable faults, for tests and benchmarks.

    from support.fault_server import FaultConfig, FaultServer      # bench scripts: sys.path += [tests/]
    with FaultServer(FaultConfig(http_500=0.2, truncated=0.1)) as server:
        settings = LLMSettings(base_urls=[server.url], model=server.model)
        ...
        assert server.stats.completions == ...

Endpoints: GET /v1/models and POST /v1/chat/completions, on 127.0.0.1 and a free port, served
by `http.server.ThreadingHTTPServer` in a background thread (HTTP/1.1 keep-alive, no sleeps
unless configured), so it behaves like a remote server over real sockets.

Answers are generated from the request's JSON Schema (found in the dialect's response_format,
or, when the server does not constrain the answer, in the prompt text), picking values with a
generator seeded by the hash of the request body: the same request always gets the same answer,
like llama.cpp with a fixed seed. So an arrangement answer is uniformly random over the room's
surfaces and UNPLACED. An `answerer` (FaultServer(config, answerer=answerer)) may answer instead, from the
messages and the schema (tests/support/simulated_users.py: a rule-following user of each profile).

Two kinds of faults:
- answer faults (malformed_json, schema_violation, truncated, unknown_surface, missing_object)
  are decided from the hash of the request body, so a rerun or a resumed run sees the same
  answers;
- transport faults (http_500, http_429, hang, drop) are decided per attempt (a seeded random
  draw, or `transport_script` for exact sequences): they never change an answer's content;
- `server.reset_next_connections(N)` resets the next N connections as they are accepted, before
  reading a byte (what a kernel does to connections its server has no room to take);
  `stats.connections` counts every connection accepted.

Dialect modes:
- "json_schema": honours response_format type json_schema (like vLLM); type json_object is
  answered with some JSON object that ignores the schema (like vLLM's JSON mode);
- "llama_cpp_python": HTTP 500 "Input should be 'text' or 'json_object'" to type json_schema,
  honours {"type": "json_object", "schema": S};
- "ignore_format": ignores response_format entirely.
Without a usable response_format the server answers from a JSON Schema written in the last
user turn when there is one (as a capable model would), else with prose.

Answers are instant unless `latency_s` is set, or a `pacer` decides how long each takes from its
completion tokens (len(content) // 4), as the simulated GPU server of tests/support/batching_server.py does.
"""

from __future__ import annotations

import hashlib
import json
import random
import socket
import struct
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Literal, Protocol

#: (messages, answer schema) -> the answer's JSON value, or None for a schema-random one
Answerer = Callable[[list, dict], "object | None"]
ANSWER_FAULTS = ("truncated", "malformed_json", "schema_violation", "unknown_surface", "missing_object")
TRANSPORT_FAULTS = ("http_500", "http_429", "hang", "drop")
LLAMA_CPP_PYTHON_DETAIL = (
    "1 validation error:\n  {'type': 'literal_error', 'loc': ('body', 'response_format', 'type'), "
    "'msg': \"Input should be 'text' or 'json_object'\", 'input': 'json_schema'}"
)
_WORDS = ("alpha", "bravo", "cedar", "delta", "ember", "fjord", "grove", "harbor", "iris", "juniper")


@dataclass(frozen=True)
class FaultConfig:
    # Answer faults, decided by the request body's hash: rates in [0, 1].
    truncated: float = 0.0  # finish_reason "length", content cut in half
    malformed_json: float = 0.0  # not JSON
    schema_violation: float = 0.0  # an enum property holds a value of the wrong type (12345)
    unknown_surface: float = 0.0  # an enum property holds a made-up surface id
    missing_object: float = 0.0  # a required property is left out
    # Transport faults, decided per attempt.
    http_500: float = 0.0
    http_429: float = 0.0
    retry_after: str | None = "0"  # Retry-After header sent with 429 (None: no header)
    hang: float = 0.0  # wait `hang_s` (past the client's timeout), then close without answering
    hang_s: float = 3.0
    drop: float = 0.0  # close the connection without any response
    transport_script: tuple[str, ...] = ()  # faults of the first attempts of every distinct body
    transport_seed: int = 0
    dialect: Literal["json_schema", "llama_cpp_python", "ignore_format"] = "json_schema"
    models: tuple[str, ...] = ("fault-model",)
    strict_model: bool = True  # HTTP 404 for a model not in `models`
    api_key: str | None = None  # require "Authorization: Bearer <api_key>" (HTTP 401 otherwise)
    latency_s: float = 0.0  # wait before every chat answer (lets concurrent requests overlap)
    gemma_roles: bool = True  # HTTP 400 unless turns alternate user/assistant from the user, no system
    reject_marker: str | None = None  # HTTP 400 ("context too long") when the last turn contains it
    follows_prompt_schema: bool = True  # unconstrained answers follow a JSON Schema found in the prompt
    echo_auth_in_errors: bool = False  # error bodies quote the Authorization header (a careless proxy)

    @classmethod
    def instant(cls, **overrides: object) -> FaultConfig:
        """No faults, no delays: for overhead benchmarks."""
        return cls(**overrides)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        for name in ANSWER_FAULTS + TRANSPORT_FAULTS:
            rate = getattr(self, name)
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {rate}")
        if sum(getattr(self, n) for n in TRANSPORT_FAULTS) > 1.0:
            raise ValueError("transport fault rates must sum to at most 1")
        unknown = set(self.transport_script) - {"500", "429", "hang", "drop"}
        if unknown:
            raise ValueError(f"unknown transport_script entries {sorted(unknown)}")


@dataclass
class ServerStats:
    """What the server saw; read it from the test thread (`FaultServer.stats` is a snapshot)."""

    connections: int = 0  # every connection accepted (reset ones included)
    requests: int = 0  # every HTTP request
    models_requests: int = 0
    completions: int = 0  # POST /v1/chat/completions, faults included
    answered: int = 0  # HTTP 200 completions
    faults: Counter = field(default_factory=Counter)  # kind -> count (answer and transport faults)
    per_body: Counter = field(default_factory=Counter)  # body hash -> completion attempts
    answered_per_body: Counter = field(default_factory=Counter)  # body hash -> 200 answers
    auth_headers: Counter = field(default_factory=Counter)  # Authorization values seen
    response_formats: Counter = field(default_factory=Counter)  # response_format type (or "none")
    models_asked: Counter = field(default_factory=Counter)
    max_concurrent: int = 0  # completions being handled at once, at most


def keyed_enum_schema(objects: list[str], surfaces: list[str]) -> dict:
    """The arrangement answer schema: one required property per object, each an enum of surfaces."""
    return {
        "type": "object",
        "properties": {name: {"type": "string", "enum": list(surfaces)} for name in objects},
        "required": list(objects),
        "additionalProperties": False,
    }


def body_hash(body: object) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def completion_body(content: str, model: object, digest: str, finish_reason: str = "stop", prompt_tokens: int = 1,
                    completion_tokens: int = 1) -> dict:
    """An OpenAI chat completion answering `content`."""
    return {
        "id": f"chatcmpl-{digest[:12]}",
        "object": "chat.completion",
        "created": 0,
        "model": model,
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": finish_reason}],
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens,
        },
    }


def _unit(text: str) -> float:
    """A number in [0, 1) fixed by `text`."""
    return int(hashlib.sha256(text.encode()).hexdigest()[:16], 16) / 2**64


# ------------------------------------------------------------------------- schema instances


def schema_instance(schema: dict, rng: random.Random) -> object:
    """A value valid under a (simple) JSON Schema: object, required, properties, enum, const,
    anyOf/oneOf, array (minItems/maxItems), string (min/maxLength), integer, number, boolean, null."""
    if "const" in schema:
        return schema["const"]
    if "enum" in schema:
        return rng.choice(list(schema["enum"]))
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return schema_instance(rng.choice(schema[key]), rng)
    if "allOf" in schema and schema["allOf"]:
        return schema_instance(schema["allOf"][0], rng)
    kind = schema.get("type")
    if isinstance(kind, list):
        kind = next((k for k in kind if k != "null"), "null")
    if kind is None:
        kind = "object" if "properties" in schema else "array" if "items" in schema else "string"
    if kind == "object":
        props = schema.get("properties", {})
        required = schema.get("required", list(props))
        out: dict[str, object] = {}
        for name, sub in props.items():
            if name in required or rng.random() < 0.5:
                out[name] = schema_instance(sub, rng)
        for name in required:
            out.setdefault(name, "x")
        return out
    if kind == "array":
        low = int(schema.get("minItems", 0))
        high = int(schema.get("maxItems", low + 3))
        return [schema_instance(schema.get("items", {}), rng) for _ in range(rng.randint(low, max(low, high)))]
    if kind == "string":
        low, high = int(schema.get("minLength", 0)), int(schema.get("maxLength", 40))
        words = " ".join(rng.choice(_WORDS) for _ in range(rng.randint(1, 6)))[:high].strip()
        return words.ljust(low, "x")
    if kind == "integer":
        low, high = int(schema.get("minimum", 0)), int(schema.get("maximum", 100))
        return rng.randint(low, max(low, high))
    if kind == "number":
        low, high = float(schema.get("minimum", 0.0)), float(schema.get("maximum", 1.0))
        return round(rng.uniform(low, max(low, high)), 3)
    if kind == "boolean":
        return rng.random() < 0.5
    return None


def schema_in_text(text: str) -> dict | None:
    """The last top-level JSON object in `text` that looks like a JSON Schema, if any."""
    decoder = json.JSONDecoder()
    found, i = None, 0
    while (start := text.find("{", i)) >= 0:
        try:
            value, end = decoder.raw_decode(text, start)
        except json.JSONDecodeError:
            i = start + 1
            continue
        if isinstance(value, dict) and ("properties" in value or value.get("type") == "object"):
            found = value
        i = end
    return found


def _enum_properties(value: object, schema: dict) -> list[tuple[str, list]]:
    if not isinstance(value, dict):
        return []
    props = schema.get("properties", {})
    return [(k, props[k]["enum"]) for k in value if isinstance(props.get(k), dict) and "enum" in props[k]]


# ------------------------------------------------------------------------- the server


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: _Server

    def setup(self) -> None:
        super().setup()
        self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self.server.lock:
            self.server.connections.add(self.connection)

    def finish(self) -> None:
        try:
            super().finish()
        finally:
            with self.server.lock:
                self.server.connections.discard(self.connection)

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - quiet
        pass

    # -- plumbing

    def _send_json(self, status: int, payload: object, headers: dict[str, str] | None = None) -> None:
        self._send_bytes(status, json.dumps(payload).encode(), headers)

    def _send_bytes(self, status: int, data: bytes, headers: dict[str, str] | None = None, chunked: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        if chunked:
            self.send_header("Transfer-Encoding", "chunked")
        else:
            self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        try:
            if not chunked:
                self.wfile.write(data)
                return
            step = 2**16
            for i in range(0, len(data), step):
                piece = data[i : i + step]
                self.wfile.write(f"{len(piece):x}\r\n".encode() + piece + b"\r\n")
            self.wfile.write(b"0\r\n\r\n")
        except OSError:  # the client hung up early (its deadline, or a body it refuses to read)
            self.close_connection = True

    def _error(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
        if self.server.config.echo_auth_in_errors:
            message += f" (request had Authorization: {self.headers.get('Authorization')})"
        self._send_json(status, {"error": {"message": message, "type": "fault_server", "code": status}}, headers)

    def _authorized(self) -> bool:
        auth = self.headers.get("Authorization")
        with self.server.lock:
            self.server.stats.requests += 1
            if auth is not None:
                self.server.stats.auth_headers[auth] += 1
        key = self.server.config.api_key
        if key is not None and auth != f"Bearer {key}":
            self._error(401, "invalid or missing API key")
            return False
        return True

    def _drop(self) -> None:
        self.close_connection = True
        try:
            self.connection.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    # -- endpoints

    def do_GET(self) -> None:
        if not self._authorized():
            return
        if self.path.rstrip("/") == "/v1/models":
            with self.server.lock:
                self.server.stats.models_requests += 1
            data = [{"id": m, "object": "model", "owned_by": "fault_server"} for m in self.server.config.models]
            self._send_json(200, {"object": "list", "data": data})
        else:
            self._error(404, f"no route {self.path}")

    def do_POST(self) -> None:
        length = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(length)
        if not self._authorized():
            return
        if self.path.rstrip("/") != "/v1/chat/completions":
            self._error(404, f"no route {self.path}")
            return
        try:
            body = json.loads(raw)
        except json.JSONDecodeError:
            self._error(400, "request body is not JSON")
            return
        server = self.server
        digest = body_hash(body)
        with server.lock:
            stats = server.stats
            stats.completions += 1
            stats.per_body[digest] += 1
            attempt = stats.per_body[digest]
            server.current += 1
            stats.max_concurrent = max(stats.max_concurrent, server.current)
            fault = server.transport_fault(attempt)
            if fault:
                stats.faults[fault] += 1
        try:
            self._complete(body, digest, fault)
        finally:
            with server.lock:
                server.current -= 1

    def _complete(self, body: dict, digest: str, fault: str | None) -> None:
        server, config = self.server, self.server.config
        if fault == "http_500":
            self._error(500, "injected internal server error")
            return
        if fault == "http_429":
            headers = {"Retry-After": config.retry_after} if config.retry_after is not None else {}
            self._error(429, "injected rate limit", headers)
            return
        if fault == "hang":
            server.stopping.wait(config.hang_s)
            self._drop()
            return
        if fault == "drop":
            self._drop()
            return
        model = body.get("model")
        with server.lock:
            server.stats.models_asked[str(model)] += 1
        if config.strict_model and model not in config.models:
            self._error(404, f"The model `{model}` does not exist.")
            return
        messages = body.get("messages")
        if not isinstance(messages, list) or not messages:
            self._error(400, "messages must be a non-empty list")
            return
        roles = [m.get("role") if isinstance(m, dict) else None for m in messages]
        if config.gemma_roles and (
            roles[0] != "user"
            or any(r not in ("user", "assistant") for r in roles)
            or any(a == b for a, b in zip(roles, roles[1:]))
        ):
            self._error(400, "Conversation roles must alternate user/assistant/user/assistant/...")
            return
        if config.reject_marker and config.reject_marker in str(messages[-1].get("content", "")):
            self._error(400, "This model's maximum context length is 8192 tokens (injected rejection)")
            return
        fmt = body.get("response_format") or {"type": "text"}
        with server.lock:
            server.stats.response_formats[str(fmt.get("type")) if body.get("response_format") else "none"] += 1
        if config.dialect == "llama_cpp_python" and fmt.get("type") not in ("text", "json_object"):
            self._error(500, LLAMA_CPP_PYTHON_DETAIL)
            return
        content, finish_reason, applied = self._answer(body, messages, fmt, digest)
        prompt_tokens = sum(len(str(m.get("content", "")).split()) for m in messages if isinstance(m, dict))
        completion_tokens = max(1, len(content) // 4)
        if config.latency_s:
            server.stopping.wait(config.latency_s)
        if server.pacer is not None and not server.pacer.decode(completion_tokens):
            with server.lock:
                server.stats.faults["overloaded"] += 1
            self._error(429, "server overloaded", {"Retry-After": server.pacer.retry_after})
            return
        with server.lock:
            server.stats.answered += 1
            server.stats.answered_per_body[digest] += 1
            if applied:
                server.stats.faults[applied] += 1
        self._send_json(200, completion_body(content, body.get("model"), digest, finish_reason, prompt_tokens,
                                             completion_tokens))

    def _answer(self, body: dict, messages: list, fmt: dict, digest: str) -> tuple[str, str, str | None]:
        """(content, finish_reason, answer fault applied)."""
        config = self.server.config
        rng = random.Random(digest)
        schema: dict | None = None
        generic_json = False
        kind = fmt.get("type")
        if config.dialect != "ignore_format":
            if kind == "json_schema" and config.dialect == "json_schema":
                schema = (fmt.get("json_schema") or {}).get("schema")
            elif kind == "json_object":
                if config.dialect == "llama_cpp_python" and isinstance(fmt.get("schema"), dict):
                    schema = fmt["schema"]
                else:
                    generic_json = True
        if schema is None and not generic_json and config.follows_prompt_schema:
            last_user = next((m for m in reversed(messages) if m.get("role") == "user"), {})
            schema = schema_in_text(str(last_user.get("content", "")))
        answerer = self.server.answerer
        if schema is not None:
            value = answerer(messages, schema) if answerer is not None else None
            if value is None:
                value = schema_instance(schema, rng)
        elif generic_json:
            value = {"response": " ".join(rng.choice(_WORDS) for _ in range(3))}
        else:
            value = None
        applied: str | None = None
        if value is not None:
            for fault in ("schema_violation", "unknown_surface", "missing_object"):
                if _unit(f"{digest}:{fault}") < getattr(config, fault) and schema is not None:
                    if self._corrupt(fault, value, schema, rng):
                        applied = fault
                        break
            content = json.dumps(value)
        else:
            content = "I would put the mug on the shelf and leave the rest where it is."
        if applied is None and _unit(f"{digest}:malformed_json") < config.malformed_json:
            content, applied = "Sure! " + content.replace('"', "'"), "malformed_json"
        finish_reason = "stop"
        if applied is None and _unit(f"{digest}:truncated") < config.truncated:
            content, finish_reason, applied = content[: max(1, len(content) // 2)], "length", "truncated"
        max_tokens = body.get("max_tokens")
        if isinstance(max_tokens, int) and len(content) > 4 * max_tokens:
            content, finish_reason = content[: 4 * max_tokens], "length"
        return content, finish_reason, applied

    @staticmethod
    def _corrupt(fault: str, value: object, schema: dict, rng: random.Random) -> bool:
        if not isinstance(value, dict) or not value:
            return False
        enums = _enum_properties(value, schema)
        if fault == "schema_violation" and enums:
            value[rng.choice(enums)[0]] = 12345
            return True
        if fault == "unknown_surface" and enums:
            name, options = rng.choice(enums)
            dotted = [o for o in options if isinstance(o, str) and "." in o]
            prefix = dotted[0].split(".", 1)[0] if dotted else "furniture_z"
            value[name] = f"{prefix}.made_up_surface_9"
            return True
        if fault == "missing_object":
            required = [k for k in schema.get("required", []) if k in value]
            if required:
                del value[rng.choice(required)]
                return True
        return False


class Pacer(Protocol):
    """How long answers take (tests/support/batching_server.py): `decode(tokens)` blocks while the answer
    is generated, or returns False at once when the server is overloaded (HTTP 429 with
    `retry_after`)."""

    retry_after: str

    def decode(self, tokens: int) -> bool: ...

    def close(self) -> None:
        """Release every request still decoding (the server is stopping)."""


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 512  # a simulated GPU server takes hundreds of connections at once

    def __init__(
        self,
        config: FaultConfig,
        pacer: Pacer | None,
        answerer: Answerer | None = None,
        handler: type[_Handler] = _Handler,
    ):
        super().__init__(("127.0.0.1", 0), handler)
        self.config = config
        self.pacer = pacer
        self.answerer = answerer
        self.lock = threading.Lock()
        self.stats = ServerStats()
        self.current = 0
        self.stopping = threading.Event()
        self.rng = random.Random(config.transport_seed)
        self.connections: set[socket.socket] = set()
        self.resets_left = 0  # connections still to reset as they are accepted

    def verify_request(self, request: socket.socket, client_address: object) -> bool:  # type: ignore[override]
        """Count the connection; reset it (SO_LINGER 0, then close) before reading anything while
        `resets_left`."""
        with self.lock:
            self.stats.connections += 1
            reset = self.resets_left > 0
            self.resets_left -= reset
        if reset:
            request.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            request.close()
        return not reset

    def close_connections(self) -> None:
        """Close every open (keep-alive) connection, as a dying server would."""
        with self.lock:
            connections = list(self.connections)
        for conn in connections:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def transport_fault(self, attempt: int) -> str | None:
        """Called under the lock: the transport fault of this attempt, if any."""
        script = self.config.transport_script
        if attempt <= len(script):
            return {"500": "http_500", "429": "http_429", "hang": "hang", "drop": "drop"}[script[attempt - 1]]
        u, edge = self.rng.random(), 0.0
        for name in TRANSPORT_FAULTS:
            edge += getattr(self.config, name)
            if u < edge:
                return name
        return None


class FaultServer:
    """Start with `start()` or `with`; `url` is the OpenAI base URL (ending in /v1)."""

    def __init__(self, config: FaultConfig | None = None, pacer: Pacer | None = None, answerer: Answerer | None = None):
        self.config = config or FaultConfig()
        self.pacer = pacer
        self.answerer = answerer
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    def _make_server(self) -> _Server:
        """The socket server (tests/support/hostile_server.py makes one with its own handler)."""
        return _Server(self.config, self.pacer, self.answerer)

    def start(self) -> FaultServer:
        self._server = self._make_server()
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._server is None:
            return
        self._server.stopping.set()
        if self.pacer is not None:
            self.pacer.close()
        self._server.shutdown()
        self._server.server_close()
        self._server.close_connections()
        assert self._thread is not None
        self._thread.join(timeout=5)
        self._server = None

    def __enter__(self) -> FaultServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        assert self._server is not None, "server not started"
        return self._server.server_address[1]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    @property
    def model(self) -> str:
        return self.config.models[0]

    @property
    def stats(self) -> ServerStats:
        """A snapshot of the counters."""
        assert self._server is not None, "server not started"
        with self._server.lock:
            s = self._server.stats
            return ServerStats(
                connections=s.connections,
                requests=s.requests,
                models_requests=s.models_requests,
                completions=s.completions,
                answered=s.answered,
                faults=Counter(s.faults),
                per_body=Counter(s.per_body),
                answered_per_body=Counter(s.answered_per_body),
                auth_headers=Counter(s.auth_headers),
                response_formats=Counter(s.response_formats),
                models_asked=Counter(s.models_asked),
                max_concurrent=s.max_concurrent,
            )

    def reset_next_connections(self, n: int) -> None:
        """Reset the next `n` connections as they are accepted, their request unread."""
        assert self._server is not None, "server not started"
        with self._server.lock:
            self._server.resets_left = n

    def reset_stats(self) -> None:
        assert self._server is not None, "server not started"
        with self._server.lock:
            self._server.stats = ServerStats()


if __name__ == "__main__":  # a manual run: python tests/support/fault_server.py
    import time

    with FaultServer() as s:
        print(f"fault server at {s.url} (model {s.model}); Ctrl-C to stop", flush=True)
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
