"""One HTTP attempt of a chat completion: post it, read the answer within bounds, classify it.

    transport = Transport(settings, endpoint)
    outcome = await transport.post(url, body)   # an Answer, or a Failure saying what went wrong
    await transport.aclose()

`post` never raises for anything the server or the network does: a timeout (the whole exchange
within `request_timeout_s`), a body over `max_response_bytes` (raw or decompressed), a connection
error, and every non-200 status come back as a `Failure` whose `kind` tells the caller what to do:
- "retry": connection errors, timeouts, 408/409/425/429 and 5xx (with the server's Retry-After
  in seconds), and a 200 whose body is not a chat completion;
- "down": 401/403 (the key), 404 or a "model not found" answer: no request can succeed;
- "reject": any other status: this request cannot succeed.
A failure's `signal` is what it says about the URL's load (limiter.LoadSignal): "overloaded" for
429, 503 and timeouts, "refused" for a connection refused or reset before the server took the
request, None otherwise. It is `unaccepted` when the server never took the request at all: the
connection opened for it was refused, or reset before any answer (the kernel's answer when the
server's accept queue is full), so the request may go again at once on another connection. A
connection the server closed without a reset (it had read the request), a timeout, and any failure
of a reused connection are not that.
An `Answer` has the API key removed from every text in it (a server may echo it; the cache must
never hold it), and its server-chosen names escaped and bounded. The key goes to the server only
in the endpoint's headers, never into a detail.
"""

from __future__ import annotations

import email.utils
import json
import os
from dataclasses import dataclass
from datetime import datetime, timezone

import httpx2
from pydantic import BaseModel, Field, ValidationError

from apor.config import LLMSettings
from apor.errors import format_validation_error
from apor.llm.endpoint import Endpoint, display_url
from apor.llm.limiter import LoadSignal
from apor.llm.untrusted import DeadlineExceeded, Reply, ResponseTooLarge, fetch, redact, safe_to_show

RETRYABLE_STATUS = frozenset({408, 409, 425, 429})
OVERLOAD_STATUS = frozenset({429, 503})  # besides timeouts: the URL's limit backs off
_DETAIL_CHARS = 300
_NAME_CHARS = 200  # a model name or finish reason from a server, as stored


# No answer has 2**31 tokens; the bound keeps a count, and the sum over an arrangement's attempts,
# within the 64-bit integers of the cache (SQLite) and of provenance (Parquet).
_MAX_TOKENS = 2**31 - 1


class _Usage(BaseModel):
    prompt_tokens: int | None = Field(default=None, ge=0, le=_MAX_TOKENS)
    completion_tokens: int | None = Field(default=None, ge=0, le=_MAX_TOKENS)


class _Message(BaseModel):
    content: str | None = None


class _Choice(BaseModel):
    message: _Message | None = None
    finish_reason: str | None = None


class _Completion(BaseModel):
    """What the client reads of an OpenAI chat-completion body (other fields are ignored)."""

    choices: list[_Choice] = Field(min_length=1)
    usage: _Usage | None = None
    model: str | None = None


@dataclass(frozen=True)
class Answer:
    """An HTTP 200 chat completion, the API key removed from its texts."""

    content: str
    finish_reason: str
    prompt_tokens: int
    completion_tokens: int
    served_model: str | None  # the model the server says answered (None: it did not say)


@dataclass(frozen=True)
class Failure:
    """A failed attempt: what went wrong (`detail`, safe to show) and what that means for the
    request (`kind`) and for the URL's load (`signal`); see the module docstring."""

    detail: str
    kind: str  # "retry" | "reject" | "down"
    status: int | None = None
    retry_after: float | None = None
    signal: LoadSignal | None = None
    unaccepted: bool = False  # the server never took the request (see the module docstring)


class _Progress:
    """How far one attempt got, from httpcore's trace events (httpx2's "trace" extension)."""

    def __init__(self) -> None:
        self.connecting = False  # it opened a connection of its own (no idle one in the pool)
        self.connected = False
        self.answered = False  # the head of an answer arrived

    async def trace(self, event: str, info: dict) -> None:
        if event == "connection.connect_tcp.started":
            self.connecting = True
        elif event == "connection.connect_tcp.complete":
            self.connected = True
        elif event.endswith(".receive_response_headers.complete"):
            self.answered = True

    def signal(self, *, timed_out: bool) -> LoadSignal:
        """"refused" when the server never took the request: the connection opened for it was
        not established in time, or was refused or reset before any answer (a full accept
        queue does that to a burst of new connections: Linux drops the SYN, or accepts with a
        SYN cookie and resets when the request comes). A timeout on an established connection,
        and any failure of a reused one (that server took requests on it), is "overloaded"."""
        if self.connecting and not (self.connected if timed_out else self.answered):
            return "refused"
        return "overloaded"

    def unaccepted(self, socket_error: ConnectionError | None) -> bool:
        """Whether the server never took the request: the connection opened for this attempt was
        refused or reset (`socket_error`) before any answer. Linux, its accept queue full, leaves
        the request unread and resets the connection about a second later; other kernels refuse
        the connection. A server that read the request answers, or closes without a reset."""
        return socket_error is not None and self.connecting and not self.answered


class Transport:
    """Posts chat completions to an endpoint's URLs over one pooled HTTP client (made on first use,
    sized for the endpoint's requests in flight plus a probe's). See the module docstring."""

    def __init__(self, settings: LLMSettings, endpoint: Endpoint):
        self.settings = settings
        self.endpoint = endpoint
        self._secret = settings.api_key
        self._http: httpx2.AsyncClient | None = None

    async def aclose(self) -> None:
        """Close the HTTP client. Idempotent."""
        if self._http is not None:
            await self._http.aclose()
            self._http = None

    def _untrusted(self, text: str) -> str:
        return safe_to_show(text, self._secret)

    def _client(self) -> httpx2.AsyncClient:
        if self._http is None:
            total = self.settings.request_timeout_s
            timeout = httpx2.Timeout(total, connect=min(10.0, total), pool=None)
            connections = self.endpoint.max_in_flight * self.endpoint.url_count + 2  # + the probe's
            limits = httpx2.Limits(max_connections=connections, max_keepalive_connections=None)
            # Proxy variables must not capture requests to the embedded server on 127.0.0.1.
            trust_env = self.endpoint.kind != "embedded"
            self._http = httpx2.AsyncClient(timeout=timeout, limits=limits, trust_env=trust_env)
        return self._http

    async def post(self, url: str, body: dict) -> Answer | Failure:
        """One HTTP attempt, bounded as a whole (`request_timeout_s` for the entire exchange,
        `max_response_bytes` raw and decompressed): the answer, or what went wrong."""
        settings = self.settings
        progress = _Progress()
        try:
            response = await fetch(
                self._client(),
                "POST",
                f"{url}/chat/completions",
                json=body,
                headers=self.endpoint.auth_headers(),
                deadline_s=settings.request_timeout_s,
                max_bytes=settings.max_response_bytes,
                extensions={"trace": progress.trace},
            )
        except (httpx2.TimeoutException, DeadlineExceeded) as exc:
            detail = f"timed out after {settings.request_timeout_s:g} s ({type(exc).__name__})"
            return Failure(detail, "retry", signal=progress.signal(timed_out=True))
        except ResponseTooLarge as exc:
            return Failure(f"{self._untrusted(str(exc))} (llm.max_response_bytes)", "retry")
        except httpx2.TransportError as exc:
            socket_error = _connection_error(exc)
            text = str(exc)
            if socket_error is not None:  # httpx2's text does not say which ("" for a reset)
                reason = os.strerror(socket_error.errno) if socket_error.errno else str(socket_error)
                text = f"{text} ({reason})" if text else reason
            detail = self._untrusted(f"{type(exc).__name__}: {text}" if text else type(exc).__name__)
            unaccepted = progress.unaccepted(socket_error)
            return Failure(detail, "retry", signal=progress.signal(timed_out=False), unaccepted=unaccepted)
        status = response.status_code
        if status == 200:
            return self._read_answer(response)
        detail = self._untrusted(_error_detail(response))
        where = display_url(url)
        if status in (401, 403):
            key_state = "was refused" if self._secret else "is not set"
            return Failure(
                f"{where} answered HTTP {status} (unauthorized: {detail}); APOR_LLM_API_KEY {key_state}. "
                f"{self.endpoint.hint()}",
                "down",
                status,
            )
        if status == 404 or (status in (400, 422) and _says_model_missing(detail)):
            return Failure(
                f"{where} answered HTTP {status} to a chat completion for model {body.get('model')!r}: {detail}. "
                f"{self.endpoint.hint()}",
                "down",
                status,
            )
        if status in RETRYABLE_STATUS or status >= 500:
            signal: LoadSignal | None = "overloaded" if status in OVERLOAD_STATUS else None
            return Failure(f"HTTP {status}: {detail}", "retry", status, _retry_after(response), signal)
        return Failure(f"HTTP {status}: {detail}", "reject", status)

    def _read_answer(self, response: Reply) -> Answer | Failure:
        """A 200 body read as a chat completion, with the API key removed from every text in it
        (a server may echo it; the cache must never hold it); a failed attempt when the body is
        not JSON or not shaped like a chat completion."""
        try:
            data = _Completion.model_validate(response.json())
        except ValueError as exc:  # not JSON, not UTF-8, or (ValidationError) the wrong shape
            if isinstance(exc, ValidationError):
                where, what = format_validation_error(exc)
                return Failure(f"HTTP 200 with an answer of the wrong shape ({where}: {what})", "retry", 200)
            return Failure(f"HTTP 200 with an unreadable body: {redact(response.text[:120], self._secret)!r}", "retry", 200)
        choice = data.choices[0]
        content = choice.message.content if choice.message is not None else None
        usage = data.usage or _Usage()
        return Answer(
            content=redact(content or "", self._secret),
            finish_reason=self._untrusted(choice.finish_reason or "unknown")[:_NAME_CHARS],
            prompt_tokens=usage.prompt_tokens or 0,
            completion_tokens=usage.completion_tokens or 0,
            served_model=self._untrusted(data.model)[:_NAME_CHARS] if data.model else None,
        )


def refuses_dialect(failure: Failure, dialect: str, url: str) -> Failure | None:
    """llama-cpp-python's answer to a configured json_schema dialect: no retry can help."""
    if failure.status == 500 and dialect == "json_schema" and "'json_object'" in failure.detail:
        return Failure(
            f"{display_url(url)} refuses response_format json_schema ({failure.detail}). This is how "
            "llama-cpp-python's server answers: set llm.dialect to auto (probe) or json_object.",
            "down",
            500,
        )
    return None


def _connection_error(error: BaseException) -> ConnectionError | None:
    """The socket error under an httpx2 error (in its chain of causes) when it is a connection
    refused, reset, aborted or broken; None for a timeout, an unreachable host, a protocol error."""
    seen: set[int] = set()
    cause: BaseException | None = error
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, ConnectionError):
            return cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return None


def _error_detail(response: httpx2.Response) -> str:
    """The server's error message: OpenAI-style {"error": {"message"}}, FastAPI {"detail"}, or text."""
    text = response.text
    try:
        data = response.json()
    except ValueError:
        data = None
    if isinstance(data, dict):
        error = data.get("error")
        if isinstance(error, dict) and error.get("message"):
            text = str(error["message"])
        elif isinstance(error, str):
            text = error
        elif data.get("detail"):
            text = data["detail"] if isinstance(data["detail"], str) else json.dumps(data["detail"])
        elif data.get("message"):
            text = str(data["message"])
    text = " ".join(text.split())
    return text[:_DETAIL_CHARS] + ("..." if len(text) > _DETAIL_CHARS else "")


def _says_model_missing(detail: str) -> bool:
    d = detail.lower()
    return "model" in d and ("not found" in d or "does not exist" in d or "not exist" in d or "unknown model" in d)


def _retry_after(response: httpx2.Response) -> float | None:
    value = response.headers.get("retry-after")
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=timezone.utc)
    return max(0.0, (when - datetime.now(timezone.utc)).total_seconds())
