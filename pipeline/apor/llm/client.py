"""The one LLM client of a run: cache first, then OpenAI-compatible HTTP with retries.

    async with LLMClient.open(settings, cache_path) as client:
        result = await client.complete(ChatRequest.from_settings(settings, messages, schema, seed))
        if result.truncated: ...            # a failed answer: re-prompt
        value = result.parsed_json()        # AnswerError when not JSON; validate it yourself

`complete`:
1. normalises the messages (Gemma-safe, see messages.py) and computes the cache key from the
   model, the messages, the sampling parameters, the seed and the logical schema;
2. returns a cached answer without contacting any server (an embedded server is not even
   started; a remote endpoint without `settings.model` is asked GET /v1/models once, because
   its model name is part of the key);
3. otherwise, on the first miss, starts the endpoint and probes each URL's dialect, then sends
   the request to the least busy URL with room under its in-flight limit (llm/limiter.py:
   adaptive up to `llm.max_concurrency` unless `llm.concurrency` pins it; one for the embedded
   server), retrying connection errors, timeouts, 408/409/425/429 (Retry-After honoured) and
   5xx with capped exponential backoff and jitter, within `settings.max_attempts_per_request`
   attempts; every failed attempt is recorded in the cache, and 429, 503 and timeouts make the
   URL's limit back off; a connection refused or reset before the server took the request (a
   full accept queue) eases it off, recording no ceiling. A 429 with Retry-After is not a
   failed attempt but "later": the request waits as told (plus jitter) and asks again, within
   its own budget of `settings.rate_limit_wait_s` seconds;
4. stores every HTTP 200 answer (truncated or garbage included) and returns it.

Identical requests in flight at once are sent once (the others wait for that answer).
After `settings.early_stop_failures` requests in a row failed, or at once on HTTP 401/403 or a
"model not found" answer, every further miss raises `EndpointDown`.
The API key is sent as a Bearer header to remote endpoints only; it is never logged, stored,
or put in an exception message or repr.
"""

from __future__ import annotations

import asyncio
import email.utils
import json
import logging
import random
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import httpx2
from pydantic import BaseModel, Field, ValidationError

from apor.config import LLMSettings
from apor.errors import format_validation_error
from apor.llm.cache import ResponseCache, StoredAnswer
from apor.llm.dialects import (
    DIALECTS,
    ProbeAnswer,
    ProbeReport,
    UrlProbe,
    parse_json_answer,
    probe_dialect,
    wire_body,
)
from apor.llm.errors import AnswerError, EndpointDown, RequestRejected, TransportError
from apor.llm.limiter import ConcurrencyLimit, LimitPolicy, LoadSignal, Slots
from apor.llm.messages import canonical_json, normalize_messages, request_identity, request_key
from apor.llm.endpoint import Endpoint, display_url, endpoint_for
from apor.llm.untrusted import DeadlineExceeded, Reply, ResponseTooLarge, fetch, redact, safe_to_show

log = logging.getLogger("apor.llm")

RETRYABLE_STATUS = frozenset({408, 409, 425, 429})
OVERLOAD_STATUS = frozenset({429, 503})  # besides timeouts: the URL's limit backs off
_DETAIL_CHARS = 300
_NAME_CHARS = 200  # a model name or finish reason from a server, as stored


@dataclass(frozen=True)
class ChatRequest:
    messages: list[dict]  # [{"role": "system"|"user"|"assistant", "content": str}, ...]
    schema: dict | None  # JSON Schema the answer must follow (None = free text)
    seed: int  # per-request seed, sent to the server
    temperature: float
    top_p: float
    max_tokens: int
    purpose: str = "arrangement"  # for stats/progress only, NOT part of the cache key

    @classmethod
    def from_settings(
        cls,
        settings: LLMSettings,
        messages: list[dict],
        schema: dict | None,
        seed: int,
        *,
        purpose: str = "arrangement",
        temperature: float | None = None,
        top_p: float | None = None,
        max_tokens: int | None = None,
    ) -> ChatRequest:
        """A request with the run's sampling parameters unless overridden (CSLM summaries use 0)."""
        return cls(
            messages=messages,
            schema=schema,
            seed=seed,
            temperature=settings.temperature if temperature is None else temperature,
            top_p=settings.top_p if top_p is None else top_p,
            max_tokens=settings.max_tokens if max_tokens is None else max_tokens,
            purpose=purpose,
        )


@dataclass(frozen=True)
class ChatResult:
    content: str
    finish_reason: str
    prompt_tokens: int
    completion_tokens: int
    request_hash: str
    model: str
    dialect: str
    cached: bool  # True when no request was sent for this call (cache hit or a twin request in flight)
    latency_s: float  # of the HTTP request that produced the answer (the original one when cached)
    served_model: str | None = None  # the model the server says answered (None: it did not say)

    @property
    def answered_by(self) -> str:
        """The model that answered, as the server named it in its answer; else the one asked for (`model`)."""
        return self.served_model or self.model

    @property
    def truncated(self) -> bool:
        """finish_reason "length": the answer was cut off. The caller must treat it as a failed answer."""
        return self.finish_reason == "length"

    def parsed_json(self) -> object:
        """The answer as JSON (whitespace and one Markdown code fence tolerated); AnswerError if not JSON."""
        try:
            return parse_json_answer(self.content)
        except json.JSONDecodeError as exc:
            snippet = self.content[:120]
            raise AnswerError(f"the answer is not valid JSON ({exc.msg} at char {exc.pos}): {snippet!r}") from exc


def _result(key: str, stored: StoredAnswer, *, cached: bool) -> ChatResult:
    """The ChatResult of a stored answer (just received, or found in the cache)."""
    return ChatResult(
        content=stored.content,
        finish_reason=stored.finish_reason,
        prompt_tokens=stored.prompt_tokens,
        completion_tokens=stored.completion_tokens,
        request_hash=key,
        model=stored.model,
        dialect=stored.dialect,
        cached=cached,
        latency_s=stored.latency_s,
        served_model=stored.served_model,
    )


@dataclass
class PurposeStats:
    requests: int = 0
    cache_hits: int = 0
    answers: int = 0
    failed_requests: int = 0


@dataclass
class ClientStats:
    """Counters of one client. Tokens, latency and busy time count sent requests only."""

    requests: int = 0  # complete() calls
    cache_hits: int = 0  # calls answered without a request of their own
    requests_sent: int = 0  # HTTP attempts of completions, retries included (probes excluded)
    answers: int = 0  # HTTP 200 answers received and stored
    truncated: int = 0  # results (sent or cached) with finish_reason "length"
    retries: int = 0  # attempts after the first one of a request
    transport_failures: int = 0  # failed attempts (connection errors, timeouts, 429, 5xx, ...)
    rate_limited: int = 0  # 429 answers with Retry-After waited out: "later", not failed attempts
    failed_requests: int = 0  # calls that ended in TransportError
    probe_requests: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0  # summed latency of the answers received
    busy_seconds: float = 0.0  # wall time with at least one completion in flight (finished spans)
    in_flight_limit: int = 0  # requests allowed in flight now, all URLs together (adaptive, or fixed)
    by_purpose: dict[str, PurposeStats] = field(default_factory=dict)

    @property
    def tokens_per_s(self) -> float:
        """Completion tokens per busy second (all URLs together)."""
        return self.completion_tokens / self.busy_seconds if self.busy_seconds > 0 else 0.0

    def purpose(self, name: str) -> PurposeStats:
        return self.by_purpose.setdefault(name, PurposeStats())

    def as_dict(self) -> dict:
        return asdict(self) | {"tokens_per_s": self.tokens_per_s}


class _Flight:
    """One request being fetched; twins wait for its outcome."""

    def __init__(self) -> None:
        self.done = asyncio.Event()
        self.result: ChatResult | None = None
        self.error: BaseException | None = None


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
class _Answer:
    """An HTTP 200 chat completion, the API key removed from its texts."""

    content: str
    finish_reason: str
    prompt_tokens: int
    completion_tokens: int
    served_model: str | None  # the model the server says answered (None: it did not say)


@dataclass(frozen=True)
class _Failure:
    detail: str
    kind: str  # "retry" | "reject" | "down"
    status: int | None = None
    retry_after: float | None = None
    signal: LoadSignal | None = None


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


class LLMClient:
    """Async client shared by every LLM task of a run. See the module docstring."""

    def __init__(self, settings: LLMSettings, cache: ResponseCache | None, endpoint: Endpoint | None = None):
        self.settings = settings
        self.cache = cache
        self.endpoint: Endpoint = endpoint if endpoint is not None else endpoint_for(settings)
        self.stats = ClientStats()
        self.probe_report: ProbeReport | None = None
        self._secret = settings.api_key
        self._http: httpx2.AsyncClient | None = None
        self._started = False
        self._ready = False
        self._lock = asyncio.Lock()
        self._down: EndpointDown | None = None
        self._dialects: dict[str, str] = {}
        self._slots: Slots | None = None
        self._flights: dict[str, _Flight] = {}
        self._consecutive_failures = 0
        self._busy_count = 0
        self._busy_since = 0.0
        self._jitter = random.Random()
        self._sleep = asyncio.sleep  # the one place the client waits between attempts (tests record it)
        self._owns_cache = False

    @classmethod
    def open(cls, settings: LLMSettings, cache_path: Path) -> LLMClient:
        """The client of a run: the response cache at `cache_path` and the endpoint `settings`
        name (the embedded server when no URL is set); closing the client closes both."""
        client = cls(settings, ResponseCache(cache_path), endpoint_for(settings))
        client._owns_cache = True
        return client

    def __repr__(self) -> str:
        return f"LLMClient(endpoint={self.endpoint!r}, model={self.endpoint.model!r}, ready={self._ready})"

    async def __aenter__(self) -> LLMClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close the HTTP client and the endpoint (stops an embedded server). Idempotent."""
        try:
            if self._http is not None:
                await self._http.aclose()
                self._http = None
        finally:
            await self.endpoint.close()
            self._started = self._ready = False
            if self._owns_cache and self.cache is not None:
                self.cache.close()

    # ------------------------------------------------------------------ public

    @property
    def capacity(self) -> int:
        """Requests the endpoint may serve at once (all URLs; an adaptive limit's maximum): size
        the caller's task pool with it."""
        urls = self.endpoint.base_urls or [""]
        return self.endpoint.max_in_flight * len(urls)

    def dialect_for(self, url: str) -> str | None:
        return self._dialects.get(url)

    async def complete(self, request: ChatRequest) -> ChatResult:
        """The answer to `request`, from the cache or the endpoint. See the module docstring."""
        if self.cache is None:
            raise RuntimeError("this LLMClient has no response cache (it was made for probing only)")
        self.stats.requests += 1
        per_purpose = self.stats.purpose(request.purpose)
        per_purpose.requests += 1
        system_role = self.settings.system_role
        messages = normalize_messages(request.messages, system_role)
        model = await self._model()
        identity = request_identity(
            model=model,
            messages=messages,
            temperature=request.temperature,
            top_p=request.top_p,
            max_tokens=request.max_tokens,
            seed=request.seed,
            schema=request.schema,
            system_role=system_role,
        )
        key = request_key(identity)
        while True:
            stored = self.cache.get(key)
            if stored is not None:
                return self._hit(key, stored, per_purpose)
            twin = self._flights.get(key)
            if twin is None:
                break
            await twin.done.wait()
            if twin.result is not None:
                return self._hit(key, self._stored_from(twin.result), per_purpose)
            if isinstance(twin.error, asyncio.CancelledError) or twin.error is None:
                continue  # the twin was cancelled: fetch it ourselves
            raise twin.error
        flight = _Flight()
        self._flights[key] = flight
        try:
            result = await self._fetch(key, identity, request)
            flight.result = result
            per_purpose.answers += 1
            if result.truncated:
                self.stats.truncated += 1
            return result
        except TransportError as exc:
            per_purpose.failed_requests += 1
            flight.error = exc  # twins waiting for this request fail the same way
            raise
        except BaseException as exc:
            flight.error = exc
            raise
        finally:
            if flight.result is None and flight.error is None:
                flight.error = asyncio.CancelledError()
            del self._flights[key]
            flight.done.set()

    async def ready(self, *, exhaustive: bool = False) -> ProbeReport:
        """Start the endpoint and choose each URL's dialect (done by the first cache miss anyway)."""
        async with self._lock:
            if self._down is not None:
                raise self._down_error() from None
            if not self._ready:
                try:
                    await self._start_endpoint()
                    self.probe_report = await self._probe_all(exhaustive=exhaustive)
                except EndpointDown as exc:
                    self._down = exc
                    raise
                for line in self.probe_report.lines():
                    log.info("LLM %s", line)
                limits = {url: ConcurrencyLimit(self._limit_policy()) for url in self.endpoint.base_urls}
                self._slots = Slots(limits, self._limit_changed)
                self._ready = True
        assert self.probe_report is not None
        return self.probe_report

    # ------------------------------------------------------------------ internals

    def _limit_changed(self, total: int) -> None:
        self.stats.in_flight_limit = total

    def _limit_policy(self) -> LimitPolicy:
        """A URL's in-flight limit: adaptive up to the endpoint's maximum, or fixed at it."""
        most = self.endpoint.max_in_flight
        return LimitPolicy.adaptive(maximum=most) if self.endpoint.adaptive else LimitPolicy.fixed(most)

    def _down_error(self) -> EndpointDown:
        """A fresh copy of the error that stopped the endpoint (one object raised in many tasks
        would grow its traceback each time)."""
        assert self._down is not None
        return type(self._down)(str(self._down))

    def _untrusted(self, text: str) -> str:
        return safe_to_show(text, self._secret)

    def _hit(self, key: str, stored: StoredAnswer, per_purpose: PurposeStats) -> ChatResult:
        self.stats.cache_hits += 1
        per_purpose.cache_hits += 1
        if stored.finish_reason == "length":
            self.stats.truncated += 1
        return _result(key, stored, cached=True)

    @staticmethod
    def _stored_from(result: ChatResult) -> StoredAnswer:
        return StoredAnswer(
            content=result.content,
            finish_reason=result.finish_reason,
            prompt_tokens=result.prompt_tokens,
            completion_tokens=result.completion_tokens,
            model=result.model,
            dialect=result.dialect,
            latency_s=result.latency_s,
            served_model=result.served_model,
        )

    def _client(self) -> httpx2.AsyncClient:
        if self._http is None:
            total = self.settings.request_timeout_s
            timeout = httpx2.Timeout(total, connect=min(10.0, total), pool=None)
            urls = max(1, len(self.endpoint.base_urls) or len(self.settings.base_urls))
            connections = self.endpoint.max_in_flight * urls + 2  # + the probe's
            limits = httpx2.Limits(max_connections=connections, max_keepalive_connections=None)
            # Proxy variables must not capture requests to the embedded server on 127.0.0.1.
            trust_env = self.endpoint.kind != "embedded"
            self._http = httpx2.AsyncClient(timeout=timeout, limits=limits, trust_env=trust_env)
        return self._http

    async def _start_endpoint(self) -> None:
        if self._started:
            return
        try:
            await self.endpoint.start()
        except EndpointDown as exc:
            raise type(exc)(self._untrusted(str(exc))) from None
        if not self.endpoint.base_urls or not self.endpoint.model:
            raise EndpointDown(f"{self.endpoint.describe()} started without a URL or a model. {self.endpoint.hint()}")
        self._started = True

    async def _model(self) -> str:
        model = self.endpoint.model
        if model:
            return model
        async with self._lock:  # a remote endpoint without settings.model: GET /v1/models once
            if self._down is not None:
                raise self._down_error() from None
            try:
                await self._start_endpoint()
            except EndpointDown as exc:
                self._down = exc
                raise
        assert self.endpoint.model
        return self.endpoint.model

    async def _probe_all(self, *, exhaustive: bool) -> ProbeReport:
        urls = self.endpoint.base_urls
        report = ProbeReport(
            endpoint=self.endpoint.kind,
            description=self.endpoint.describe(),
            model=self.endpoint.model or "",
            startup_s=getattr(self.endpoint, "startup_s", None),
            notes=list(getattr(self.endpoint, "notes", [])),
        )
        for url in urls:
            if self.settings.dialect != "auto":
                probed = UrlProbe(url=display_url(url), dialect=self.settings.dialect, how="configured")
            else:
                probed = await probe_dialect(
                    display_url(url), report.model, lambda body, u=url: self._probe_send(u, body), exhaustive=exhaustive
                )
                if probed.dialect is None:
                    tried = "; ".join(f"{o.dialect}: {o.outcome} ({o.detail})" for o in probed.outcomes)
                    raise EndpointDown(
                        self._untrusted(
                            f"{self.endpoint.describe()}: no structured-output dialect works at {display_url(url)} "
                            f"({tried}). {self.endpoint.hint()}"
                        )
                    )
            self._dialects[url] = probed.dialect  # type: ignore[assignment]
            report.urls.append(probed)
        return report

    async def _probe_send(self, url: str, body: dict) -> ProbeAnswer:
        """One probe request. Transport failures and 5xx are retried a few times: llama-cpp-python
        answers 500 to a dialect it does not know, and only a repeated error is taken as that."""
        attempts = 3
        last: _Failure | None = None
        latency = 0.0
        for attempt in range(attempts):
            if attempt:
                await self._sleep(self._backoff(attempt, last.retry_after if last else None))
            self.stats.probe_requests += 1
            start = time.perf_counter()
            outcome = await self._post(url, body)
            latency = time.perf_counter() - start
            if isinstance(outcome, _Answer):
                return ProbeAnswer(200, content=outcome.content, latency_s=latency)
            if outcome.kind == "down":
                raise EndpointDown(f"{self.endpoint.describe()} cannot serve this run: {outcome.detail}")
            last = outcome
            if outcome.kind == "reject":
                break
        assert last is not None
        detail = last.detail.removeprefix(f"HTTP {last.status}: ") if last.status else last.detail
        # A 200 that is not a chat completion answered nothing: no dialect may be chosen on it.
        return ProbeAnswer(None if last.status == 200 else last.status, detail=detail, latency_s=latency)

    def _backoff(self, attempt: int, retry_after: float | None) -> float:
        """Delay before attempt `attempt + 1` (attempt >= 1): Retry-After if given (at most the request
        timeout), else capped exponential backoff with jitter: a uniform draw in [ceiling / 2, ceiling]."""
        if retry_after is not None:
            return max(0.0, min(retry_after, self.settings.request_timeout_s))
        ceiling = min(self.settings.backoff_max_s, self.settings.backoff_base_s * 2 ** (attempt - 1))
        return ceiling / 2 + self._jitter.uniform(0, ceiling / 2)

    def _later(self, failure: _Failure, spent_s: float) -> float | None:
        """The wait before asking again when `failure` means "later" (HTTP 429 with Retry-After: the
        server is busy, not broken) and the request's time on such answers (`spent_s` so far)
        stays within `rate_limit_wait_s`; None when it is a failed attempt. Jitter spreads the
        requests that were turned away together."""
        if failure.status != 429 or failure.retry_after is None:
            return None
        wait = failure.retry_after + self._jitter.uniform(0, self.settings.backoff_base_s)
        return wait if spent_s + wait <= self.settings.rate_limit_wait_s else None

    def _busy(self, delta: int) -> None:
        now = time.perf_counter()
        if delta > 0 and self._busy_count == 0:
            self._busy_since = now
        self._busy_count += delta
        if delta < 0 and self._busy_count == 0:
            self.stats.busy_seconds += now - self._busy_since

    async def _post(self, url: str, body: dict) -> _Answer | _Failure:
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
            return _Failure(detail, "retry", signal=progress.signal(timed_out=True))
        except ResponseTooLarge as exc:
            return _Failure(f"{self._untrusted(str(exc))} (llm.max_response_bytes)", "retry")
        except httpx2.TransportError as exc:
            text = str(exc)
            detail = self._untrusted(f"{type(exc).__name__}: {text}" if text else type(exc).__name__)
            return _Failure(detail, "retry", signal=progress.signal(timed_out=False))
        status = response.status_code
        if status == 200:
            return self._read_answer(response)
        detail = self._untrusted(_error_detail(response))
        where = display_url(url)
        if status in (401, 403):
            key_state = "was refused" if self._secret else "is not set"
            return _Failure(
                f"{where} answered HTTP {status} (unauthorized: {detail}); APOR_LLM_API_KEY {key_state}. "
                f"{self.endpoint.hint()}",
                "down",
                status,
            )
        if status == 404 or (status in (400, 422) and _says_model_missing(detail)):
            return _Failure(
                f"{where} answered HTTP {status} to a chat completion for model {body.get('model')!r}: {detail}. "
                f"{self.endpoint.hint()}",
                "down",
                status,
            )
        if status in RETRYABLE_STATUS or status >= 500:
            signal: LoadSignal | None = "overloaded" if status in OVERLOAD_STATUS else None
            return _Failure(f"HTTP {status}: {detail}", "retry", status, _retry_after(response), signal)
        return _Failure(f"HTTP {status}: {detail}", "reject", status)

    def _read_answer(self, response: Reply) -> _Answer | _Failure:
        """A 200 body read as a chat completion, with the API key removed from every text in it
        (a server may echo it; the cache must never hold it); a failed attempt when the body is
        not JSON or not shaped like a chat completion."""
        try:
            data = _Completion.model_validate(response.json())
        except ValueError as exc:  # not JSON, not UTF-8, or (ValidationError) the wrong shape
            if isinstance(exc, ValidationError):
                where, what = format_validation_error(exc)
                return _Failure(f"HTTP 200 with an answer of the wrong shape ({where}: {what})", "retry", 200)
            return _Failure(f"HTTP 200 with an unreadable body: {redact(response.text[:120], self._secret)!r}", "retry", 200)
        choice = data.choices[0]
        content = choice.message.content if choice.message is not None else None
        usage = data.usage or _Usage()
        return _Answer(
            content=redact(content or "", self._secret),
            finish_reason=self._untrusted(choice.finish_reason or "unknown")[:_NAME_CHARS],
            prompt_tokens=usage.prompt_tokens or 0,
            completion_tokens=usage.completion_tokens or 0,
            served_model=self._untrusted(data.model)[:_NAME_CHARS] if data.model else None,
        )

    async def _fetch(self, key: str, identity: dict, request: ChatRequest) -> ChatResult:
        if not self._ready:
            await self.ready()
        assert self.cache is not None and self._slots is not None
        settings = self.settings
        budget = settings.max_attempts_per_request
        failure: _Failure | None = None
        attempt = 0  # failed attempts so far; a 429 with Retry-After is "later", not failed (see _later)
        later_s = 0.0  # time spent on "later" answers and their waits, bounded by rate_limit_wait_s
        wait = 0.0
        while attempt < budget:
            if self._down is not None:
                raise self._down_error() from None
            if failure is not None:
                await self._sleep(wait)
                self.stats.retries += 1
            url, ticket = await self._slots.acquire()
            dialect = self._dialects[url]
            body = wire_body(
                dialect,
                model=identity["model"],  # type: ignore[arg-type]
                messages=identity["messages"],  # type: ignore[arg-type]
                schema=request.schema,
                temperature=request.temperature,
                top_p=request.top_p,
                max_tokens=request.max_tokens,
                seed=request.seed,
            )
            self.stats.requests_sent += 1
            self._busy(+1)
            start = time.perf_counter()
            try:
                outcome = await self._post(url, body)
            except BaseException:
                self._slots.ended(url, ticket)
                raise
            finally:
                latency = time.perf_counter() - start
                self._busy(-1)
            if isinstance(outcome, _Answer):
                self._slots.answered(url, ticket, latency, outcome.completion_tokens)
                stored = StoredAnswer(
                    content=outcome.content,
                    finish_reason=outcome.finish_reason,
                    prompt_tokens=outcome.prompt_tokens,
                    completion_tokens=outcome.completion_tokens,
                    model=str(identity["model"]),
                    dialect=dialect,
                    latency_s=round(latency, 6),
                    request=canonical_json(identity),
                    served_model=outcome.served_model,
                )
                self.cache.put(key, stored)
                # Another process sharing the cache may have stored this key first: its answer wins,
                # so this run and any rerun see the same one.
                stored = self.cache.get(key) or stored
                self._consecutive_failures = 0
                self.stats.answers += 1
                self.stats.prompt_tokens += outcome.prompt_tokens
                self.stats.completion_tokens += outcome.completion_tokens
                self.stats.latency_s += latency
                return _result(key, stored, cached=False)
            self._slots.failed(url, ticket, outcome.signal)
            failure = _refuses_dialect(outcome, dialect, url) or outcome
            later = self._later(failure, later_s + latency)
            if later is not None:
                wait, later_s = later, later_s + latency + later
                self.stats.rate_limited += 1
                log.info("LLM request %s: %s at %s, again in %.2f s", key[:12], failure.detail, display_url(url), wait)
                continue
            attempt += 1
            wait = self._backoff(attempt, failure.retry_after)
            self.stats.transport_failures += 1
            where = f"attempt {attempt}/{budget} at {display_url(url)}"
            self.cache.record_failure(key, f"{where}: {failure.detail}")
            log.warning("LLM request %s, %s failed: %s", key[:12], where, failure.detail)
            if failure.kind == "down":
                self._down = EndpointDown(f"{self.endpoint.describe()} cannot serve this run: {failure.detail}")
                raise self._down
            if failure.kind == "reject":
                self._request_failed()
                raise RequestRejected(
                    f"request {key[:12]} was rejected by {display_url(url)}: {failure.detail}",
                    status=failure.status or 0,
                    request_hash=key,
                    attempts=attempt,
                )
        assert failure is not None
        self._request_failed(failure.detail)
        raise TransportError(
            f"request {key[:12]} failed after {budget} attempts; last: {failure.detail}",
            request_hash=key,
            attempts=budget,
        )

    def _request_failed(self, last_detail: str = "") -> None:
        self.stats.failed_requests += 1
        self._consecutive_failures += 1
        if self._consecutive_failures >= self.settings.early_stop_failures and self._down is None:
            self._down = EndpointDown(
                f"{self._consecutive_failures} requests in a row failed at {self.endpoint.describe()}"
                + (f" (last: {last_detail})" if last_detail else "")
                + f"; stopping. Answers obtained so far are cached; rerun to resume. {self.endpoint.hint()}"
            )
            raise self._down


def _refuses_dialect(failure: _Failure, dialect: str, url: str) -> _Failure | None:
    """llama-cpp-python's answer to a configured json_schema dialect: no retry can help."""
    if failure.status == 500 and dialect == "json_schema" and "'json_object'" in failure.detail:
        return _Failure(
            f"{display_url(url)} refuses response_format json_schema ({failure.detail}). This is how "
            "llama-cpp-python's server answers: set llm.dialect to auto (probe) or json_object.",
            "down",
            500,
        )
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


async def probe(settings: LLMSettings, *, exhaustive: bool = True, endpoint: Endpoint | None = None) -> ProbeReport:
    """`apor llm probe`: start the endpoint, try the dialects on every URL, report, stop.

    With `exhaustive` every dialect is tried (the pipeline itself stops at the first that works).
    Raises EndpointDown when the endpoint is unusable.
    """
    async with LLMClient(settings, None, endpoint) as client:
        return await client.ready(exhaustive=exhaustive)


__all__ = [
    "DIALECTS",
    "ChatRequest",
    "ChatResult",
    "ClientStats",
    "LLMClient",
    "PurposeStats",
    "probe",
]
