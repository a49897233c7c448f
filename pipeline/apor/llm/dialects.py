"""Structured-output dialects of OpenAI-compatible servers, and probing which one a server speaks.

    json_schema  response_format {"type": "json_schema", "json_schema": {"name", "schema", "strict"}}
                 (vLLM, llama.cpp's server, Ollama, SGLang)
    json_object  response_format {"type": "json_object", "schema": S}  (llama-cpp-python's server,
                 which answers HTTP 500 "Input should be 'text' or 'json_object'" to json_schema)
    prompt       no response_format; the schema is appended to the last user turn as text
                 (any server; nothing constrains the decoding, the answer is validated locally)

Servers fail open (an unknown field or format is often ignored silently), so the probe does not
trust an HTTP 200: for each candidate it asks for an answer whose schema admits exactly one
value, an odd string the model cannot guess, and takes the first dialect whose answer parses and
validates. The probe prompt does not contain that value; only the schema does. So a server that
ignores a dialect's format is caught, and only the `prompt` dialect (where the schema is in the
text) can pass without constrained decoding.
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import jsonschema

from apor.llm.answers import read_json
from apor.llm.errors import AnswerError

DIALECTS: tuple[str, ...] = ("json_schema", "json_object", "prompt")

PROMPT_SCHEMA_INTRO = (
    "Answer with a single JSON object and nothing else (no prose, no code fence). "
    "It must follow this JSON Schema:"
)

PROBE_VALUE = "apor-probe-q7x3"
PROBE_SCHEMA: dict = {
    "type": "object",
    "properties": {"probe": {"type": "string", "enum": [PROBE_VALUE]}},
    "required": ["probe"],
    "additionalProperties": False,
}
PROBE_MESSAGES: list[dict[str, str]] = [{"role": "user", "content": "Reply with a JSON object."}]
PROBE_MAX_TOKENS = 48


def response_format(dialect: str, schema: dict | None) -> dict | None:
    """The `response_format` field of a request in `dialect` (None: send no such field)."""
    if schema is None or dialect == "prompt":
        return None
    if dialect == "json_schema":
        return {"type": "json_schema", "json_schema": {"name": "answer", "schema": schema, "strict": True}}
    if dialect == "json_object":
        return {"type": "json_object", "schema": schema}
    raise ValueError(f"unknown dialect {dialect!r} (expected one of {DIALECTS})")


def wire_messages(dialect: str, messages: list[dict[str, str]], schema: dict | None) -> list[dict[str, str]]:
    """The messages as sent: for the prompt dialect the schema is appended to the last user turn."""
    if schema is None or dialect != "prompt":
        return messages
    out = copy.deepcopy(messages)
    for message in reversed(out):
        if message["role"] == "user":
            text = json.dumps(schema, ensure_ascii=False, sort_keys=True)
            message["content"] = f"{message['content']}\n\n{PROMPT_SCHEMA_INTRO}\n{text}"
            return out
    raise ValueError("the prompt dialect needs a user turn to carry the schema")


def wire_body(
    dialect: str,
    *,
    model: str,
    messages: list[dict[str, str]],
    schema: dict | None,
    temperature: float,
    top_p: float,
    max_tokens: int,
    seed: int,
) -> dict:
    """The JSON body of POST /v1/chat/completions.

    The seed goes out modulo 2**31: servers disagree on its width (llama.cpp keeps 32 bits,
    some validators want an int32), and the cache key keeps the full seed anyway.
    """
    body: dict = {
        "model": model,
        "messages": wire_messages(dialect, messages, schema),
        "temperature": temperature,
        "top_p": top_p,
        "max_tokens": max_tokens,
        "seed": seed % 2**31,
        "stream": False,
    }
    fmt = response_format(dialect, schema)
    if fmt is not None:
        body["response_format"] = fmt
    return body


def schema_errors(instance: object, schema: dict, limit: int = 5) -> list[str]:
    """Human-readable schema violations of `instance` (empty when it validates)."""
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(instance), key=lambda e: list(e.absolute_path))
    out = []
    for error in errors[:limit]:
        where = "/".join(str(p) for p in error.absolute_path) or "(root)"
        out.append(f"{where}: {error.message}")
    return out


# ------------------------------------------------------------------------------------ probing


@dataclass(frozen=True)
class ProbeAnswer:
    """What one probe request got back (filled in by the client's transport)."""

    status: int | None  # HTTP status; None when no HTTP answer arrived
    content: str = ""  # message content of a 200 answer
    detail: str = ""  # error text: transport error, or the server's error body (truncated)
    latency_s: float = 0.0


@dataclass(frozen=True)
class DialectOutcome:
    dialect: str
    outcome: str  # "ok" | "ignored" (200, answer does not follow the schema) | "rejected" (HTTP error) | "error"
    detail: str
    latency_s: float

    @property
    def ok(self) -> bool:
        return self.outcome == "ok"


@dataclass
class UrlProbe:
    url: str
    dialect: str | None = None  # the chosen dialect
    how: str = ""  # "probed", "configured", or "fallback"
    outcomes: list[DialectOutcome] = field(default_factory=list)


def judge_probe_answer(dialect: str, answer: ProbeAnswer) -> DialectOutcome:
    if answer.status is None:
        return DialectOutcome(dialect, "error", answer.detail, answer.latency_s)
    if answer.status != 200:
        return DialectOutcome(dialect, "rejected", f"HTTP {answer.status}: {answer.detail}", answer.latency_s)
    try:
        value = read_json(answer.content, PROBE_MAX_TOKENS)
    except AnswerError as exc:
        return DialectOutcome(dialect, "ignored", f"{exc}: {answer.content[:80]!r}", answer.latency_s)
    problems = schema_errors(value, PROBE_SCHEMA)
    if problems:
        return DialectOutcome(dialect, "ignored", f"answer does not follow the schema: {problems[0]}", answer.latency_s)
    return DialectOutcome(dialect, "ok", "answer follows the schema", answer.latency_s)


ProbeSender = Callable[[dict], Awaitable[ProbeAnswer]]


async def probe_dialect(
    url: str,
    model: str,
    send: ProbeSender,
    *,
    candidates: tuple[str, ...] = DIALECTS,
    exhaustive: bool = False,
) -> UrlProbe:
    """Try each candidate dialect on one base URL; choose the first whose answer validates.

    `send(body)` posts one chat-completion body to `url` and reports what came back (it may
    raise EndpointDown, for a wrong key or model). With `exhaustive` every candidate is tried
    (for `apor llm probe`), else the probe stops at the first success. When no dialect
    validates but the `prompt` dialect got an HTTP 200, `prompt` is chosen as a fallback
    (answers are validated locally anyway); when nothing got a 200, `dialect` stays None.
    Probe requests are never cached.
    """
    result = UrlProbe(url=url)
    for dialect in candidates:
        body = wire_body(
            dialect,
            model=model,
            messages=PROBE_MESSAGES,
            schema=PROBE_SCHEMA,
            temperature=0.0,
            top_p=1.0,
            max_tokens=PROBE_MAX_TOKENS,
            seed=0,
        )
        start = time.perf_counter()
        answer = await send(body)
        if not answer.latency_s:
            answer = ProbeAnswer(answer.status, answer.content, answer.detail, time.perf_counter() - start)
        outcome = judge_probe_answer(dialect, answer)
        result.outcomes.append(outcome)
        if outcome.ok and result.dialect is None:
            result.dialect, result.how = dialect, "probed"
            if not exhaustive:
                break
    if result.dialect is None and any(o.dialect == "prompt" and o.outcome == "ignored" for o in result.outcomes):
        result.dialect, result.how = "prompt", "fallback"
    return result


@dataclass
class ProbeReport:
    """What `apor llm probe` prints: the endpoint, its model, and each URL's dialects."""

    endpoint: str  # "embedded" | "remote"
    description: str
    model: str
    startup_s: float | None = None  # embedded server: spawn to first answer
    urls: list[UrlProbe] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def dialects(self) -> dict[str, str | None]:
        return {u.url: u.dialect for u in self.urls}

    def lines(self) -> list[str]:
        out = [f"endpoint: {self.description}", f"model:    {self.model}"]
        if self.startup_s is not None:
            out.append(f"started in {self.startup_s:.1f} s")
        for u in self.urls:
            out.append(f"url:      {u.url}")
            for o in u.outcomes:
                out.append(f"  {o.dialect:<12} {o.outcome:<9} {o.latency_s:6.2f} s  {o.detail}")
            label = {
                "probed": "first dialect whose answer validated",
                "configured": "set in the config (not probed)",
                "fallback": "no dialect validated; the schema goes in the prompt, answers are validated locally",
            }
            out.append(f"  chosen: {u.dialect} ({label.get(u.how, u.how)})")
        out.extend(f"note: {n}" for n in self.notes)
        return out

    def __str__(self) -> str:
        return "\n".join(self.lines())
