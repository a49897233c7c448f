"""The one LLM client of a run: cache first, then OpenAI-compatible HTTP with retries.

    async with LLMClient.open(settings, cache_path) as client:
        result = await client.complete(ChatRequest.from_settings(settings, messages, schema, seed))
        if result.truncated: ...            # a failed answer: re-prompt
        value = result.parsed_json()        # AnswerError when unreadable (llm/answers.py); validate it yourself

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
   URL's limit back off. A connection the server did not accept (refused, or reset before any
   answer: its accept queue was full) is not a failed attempt: the request goes again at once
   on another connection, holding its slot, the limit untouched, up to
   `retry.UNACCEPTED_RECONNECTS` times; past them the attempt fails and eases the limit off,
   recording no ceiling. A 429 with Retry-After is not a failed attempt but "later": the
   request waits as told (plus jitter) and asks again, within its own budget of
   `settings.rate_limit_wait_s` seconds;
4. stores every HTTP 200 answer (truncated or garbage included) and returns it. An answer the
   cache cannot store (a lone surrogate: no UTF-8 for it) is not stored: it is a failed attempt.

Identical requests in flight at once are sent once (the others wait for that answer).
After `settings.early_stop_failures` requests in a row failed, or at once on HTTP 401/403 or a
"model not found" answer, every further miss raises `EndpointDown`.
The API key is sent as a Bearer header to remote endpoints only; it is never logged, stored,
or put in an exception message or repr.

The client composes the rooms of llm/: the endpoint and its dialect probing (endpoint.py,
embedded.py), one HTTP attempt with its classification (transport.py), the back-off
(retry.py), the per-URL slots and limits (limiter.py) and the cache (cache.py); it keeps the
cache-first lookup, the de-duplication of requests in flight, the retry loop and the counters.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from apor.config import LLMSettings
from apor.llm.cache import ResponseCache, StoredAnswer
from apor.llm.answers import read_json
from apor.llm.dialects import DIALECTS, ProbeAnswer, ProbeReport, wire_body
from apor.llm.endpoint import Endpoint, display_url, endpoint_for, probe_endpoint
from apor.llm.errors import EndpointDown, RequestRejected, TransportError, UnstorableAnswer
from apor.llm.limiter import ConcurrencyLimit, LimitPolicy, Slots
from apor.llm.messages import canonical_json, normalize_messages, request_identity, request_key
from apor.llm.retry import RetryPolicy
from apor.llm.transport import Answer, Failure, Transport, refuses_dialect
from apor.llm.untrusted import safe_to_show

log = logging.getLogger("apor.llm")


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
    max_tokens: int  # the request's: what bounds reading the answer (llm/answers.py)
    served_model: str | None = None  # the model the server says answered (None: it did not say)

    @property
    def answered_by(self) -> str:
        """The model that answered, as the server named it in its answer; else the one asked for (`model`)."""
        return self.served_model or self.model

    @property
    def truncated(self) -> bool:
        """finish_reason "length": the answer was cut off. The caller must treat it as a failed answer."""
        return self.finish_reason == "length"

    @classmethod
    def from_stored(cls, key: str, stored: StoredAnswer, *, cached: bool, max_tokens: int) -> ChatResult:
        """The result of a stored answer (just received, or found in the cache) to a request of
        `max_tokens` tokens."""
        return cls(
            content=stored.content,
            finish_reason=stored.finish_reason,
            prompt_tokens=stored.prompt_tokens,
            completion_tokens=stored.completion_tokens,
            request_hash=key,
            model=stored.model,
            dialect=stored.dialect,
            cached=cached,
            latency_s=stored.latency_s,
            max_tokens=max_tokens,
            served_model=stored.served_model,
        )

    def parsed_json(self) -> object:
        """The answer as JSON (whitespace and one Markdown code fence tolerated); AnswerError when
        it cannot be read (llm/answers.py)."""
        return read_json(self.content, self.max_tokens)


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
    reconnects: int = 0  # exchanges sent again at once: the server had not accepted their connection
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


class _BusyTime:
    """Adds to `stats.busy_seconds` the wall time with at least one completion in flight, as
    each such span ends."""

    def __init__(self, stats: ClientStats):
        self._stats = stats
        self._in_flight = 0
        self._since = 0.0

    def enter(self) -> None:
        if self._in_flight == 0:
            self._since = time.perf_counter()
        self._in_flight += 1

    def leave(self) -> None:
        now = time.perf_counter()
        self._in_flight -= 1
        if self._in_flight == 0:
            self._stats.busy_seconds += now - self._since


class _Flight:
    """One request being fetched; twins wait for its outcome."""

    def __init__(self) -> None:
        self.done = asyncio.Event()
        self.result: ChatResult | None = None
        self.error: BaseException | None = None


class LLMClient:
    """Async client shared by every LLM task of a run. See the module docstring."""

    def __init__(self, settings: LLMSettings, cache: ResponseCache | None, endpoint: Endpoint | None = None):
        self.settings = settings
        self.cache = cache
        self.endpoint: Endpoint = endpoint if endpoint is not None else endpoint_for(settings)
        self.stats = ClientStats()
        self.probe_report: ProbeReport | None = None
        self._secret = settings.api_key
        self._transport = Transport(settings, self.endpoint)
        self._retry = RetryPolicy(settings)
        self._started = False
        self._ready = False
        self._lock = asyncio.Lock()
        self._down: EndpointDown | None = None
        self._dialects: dict[str, str] = {}
        self._slots: Slots | None = None
        self._flights: dict[str, _Flight] = {}
        self._consecutive_failures = 0
        self._busy = _BusyTime(self.stats)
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
            await self._transport.aclose()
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
        return self.endpoint.max_in_flight * self.endpoint.url_count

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
                hit = ChatResult.from_stored(key, stored, cached=True, max_tokens=request.max_tokens)
                return self._hit(hit, per_purpose)
            twin = self._flights.get(key)
            if twin is None:
                break
            await twin.done.wait()
            if twin.result is not None:
                return self._hit(dataclasses.replace(twin.result, cached=True), per_purpose)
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
                    self.probe_report, self._dialects = await probe_endpoint(
                        self.endpoint, self.settings.dialect, self._probe_send, exhaustive=exhaustive, secret=self._secret
                    )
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

    def _hit(self, result: ChatResult, per_purpose: PurposeStats) -> ChatResult:
        """A call answered without a request of its own (`result.cached`), counted."""
        self.stats.cache_hits += 1
        per_purpose.cache_hits += 1
        if result.truncated:
            self.stats.truncated += 1
        return result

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

    async def _probe_send(self, url: str, body: dict) -> ProbeAnswer:
        """One probe request. Transport failures and 5xx are retried a few times: llama-cpp-python
        answers 500 to a dialect it does not know, and only a repeated error is taken as that."""
        attempts = 3
        last: Failure | None = None
        latency = 0.0
        for attempt in range(attempts):
            if attempt:
                await self._sleep(self._retry.delay(attempt, last.retry_after if last else None))
            self.stats.probe_requests += 1
            start = time.perf_counter()
            outcome = await self._transport.post(url, body)
            latency = time.perf_counter() - start
            if isinstance(outcome, Answer):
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

    async def _fetch(self, key: str, identity: dict, request: ChatRequest) -> ChatResult:
        """The answer to a request not in the cache: attempts until one is answered, within
        `max_attempts_per_request` failed ones (a "later" is not one, see retry.py)."""
        if not self._ready:
            await self.ready()
        budget = self.settings.max_attempts_per_request
        failure: Failure | None = None
        attempt = 0  # failed attempts so far
        later_s = 0.0  # time spent on "later" answers and their waits, bounded by rate_limit_wait_s
        wait = 0.0
        while attempt < budget:
            if self._down is not None:
                raise self._down_error() from None
            if failure is not None:
                await self._sleep(wait)
                self.stats.retries += 1
            url, outcome, latency = await self._attempt(identity, request)
            if isinstance(outcome, Answer):
                try:
                    return self._store(key, identity, request, url, outcome, latency)
                except UnstorableAnswer as exc:
                    outcome = Failure(f"HTTP 200 with an answer the response cache cannot store: {exc}", "retry", 200)
            failure = refuses_dialect(outcome, self._dialects[url], url) or outcome
            later = self._retry.later(failure, later_s + latency)
            if later is not None:
                wait, later_s = later, later_s + latency + later
                self.stats.rate_limited += 1
                log.info("LLM request %s: %s at %s, again in %.2f s", key[:12], failure.detail, display_url(url), wait)
                continue
            attempt += 1
            wait = self._retry.delay(attempt, failure.retry_after)
            self._attempt_failed(key, url, failure, attempt)
        assert failure is not None
        self._request_failed(failure.detail)
        raise TransportError(
            f"request {key[:12]} failed after {budget} attempts; last: {failure.detail}",
            request_hash=key,
            attempts=budget,
        )

    async def _attempt(self, identity: dict, request: ChatRequest) -> tuple[str, Answer | Failure, float]:
        """One attempt at the least busy URL with room: the URL, what came back, its latency. The
        slot is held for the exchange alone and told its outcome; busy time counts it."""
        assert self._slots is not None
        url, ticket = await self._slots.acquire()
        body = wire_body(
            self._dialects[url],
            model=identity["model"],  # type: ignore[arg-type]
            messages=identity["messages"],  # type: ignore[arg-type]
            schema=request.schema,
            temperature=request.temperature,
            top_p=request.top_p,
            max_tokens=request.max_tokens,
            seed=request.seed,
        )
        self.stats.requests_sent += 1
        self._busy.enter()
        try:
            outcome, latency = await self._exchange(url, body)
        except BaseException:
            self._slots.ended(url, ticket)
            raise
        finally:
            self._busy.leave()
        if isinstance(outcome, Answer):
            self._slots.answered(url, ticket, latency, outcome.completion_tokens)
        else:
            self._slots.failed(url, ticket, outcome.signal)
        return url, outcome, latency

    async def _exchange(self, url: str, body: dict) -> tuple[Answer | Failure, float]:
        """An attempt's exchange, made again at once while the server does not accept its
        connection (retry.py `reconnect`; the pool drops the connection turned away, so the next
        is a new one, or an idle one the server accepted before); what came back, and the latency
        of the last exchange: the time lost on connections turned away is not the server's."""
        reconnects = 0
        while True:
            start = time.perf_counter()
            outcome = await self._transport.post(url, body)
            latency = time.perf_counter() - start
            if isinstance(outcome, Answer) or not self._retry.reconnect(outcome, reconnects):
                return outcome, latency
            reconnects += 1
            self.stats.reconnects += 1
            log.debug("LLM connection not accepted by %s (%s): again at once", display_url(url), outcome.detail)

    def _store(
        self, key: str, identity: dict, request: ChatRequest, url: str, answer: Answer, latency: float
    ) -> ChatResult:
        """Store an answer, counted, and return it (or the one another process stored first);
        UnstorableAnswer when the cache cannot hold it."""
        assert self.cache is not None
        stored = StoredAnswer(
            content=answer.content,
            finish_reason=answer.finish_reason,
            prompt_tokens=answer.prompt_tokens,
            completion_tokens=answer.completion_tokens,
            model=str(identity["model"]),
            dialect=self._dialects[url],
            latency_s=round(latency, 6),
            request=canonical_json(identity),
            served_model=answer.served_model,
        )
        self.cache.put(key, stored)
        # Another process sharing the cache may have stored this key first: its answer wins,
        # so this run and any rerun see the same one.
        stored = self.cache.get(key) or stored
        self._consecutive_failures = 0
        self.stats.answers += 1
        self.stats.prompt_tokens += answer.prompt_tokens
        self.stats.completion_tokens += answer.completion_tokens
        self.stats.latency_s += latency
        return ChatResult.from_stored(key, stored, cached=False, max_tokens=request.max_tokens)

    def _attempt_failed(self, key: str, url: str, failure: Failure, attempt: int) -> None:
        """Record and log failed attempt number `attempt`; raise when it ends the request
        (RequestRejected) or the run (EndpointDown)."""
        assert self.cache is not None
        budget = self.settings.max_attempts_per_request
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
