"""LLMClient against a real fault-injecting OpenAI-compatible server (tests/support/fault_server.py)."""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from pathlib import Path

import httpx2
import pytest
from support.batching_server import batching_server
from support.fault_server import keyed_enum_schema

from apor.config import LLMSettings
from apor.llm import (
    AnswerError,
    ChatRequest,
    ChatResult,
    EmbeddedServer,
    EmbeddedServerError,
    EndpointDown,
    LLMClient,
    RequestRejected,
    ResponseCache,
    StoredAnswer,
    TransportError,
    endpoint_for,
    schema_errors,
)
from apor.llm.limiter import LimitPolicy
from apor.llm.retry import UNACCEPTED_RECONNECTS
from apor.llm.messages import normalize_messages, request_identity, request_key
from apor.llm.embedded import EmbeddedModel

pytestmark = [pytest.mark.usefixtures("no_llm_env"), pytest.mark.timeout(120)]

SURFACES = ["shelf_a.top", "table_b.top", "table_b.drawer_1", "UNPLACED"]
SCHEMA = keyed_enum_schema(["mug", "book", "plate"], SURFACES)
SECRET = "sk-test-7b1f0c9e-do-not-leak"
BACKLOG = 2  # the listen backlog of the server whose accept queue overflows


def settings_for(*urls: str, **overrides: object) -> LLMSettings:
    base: dict[str, object] = dict(
        base_urls=list(urls),
        model="fault-model",
        backoff_base_s=0.001,
        backoff_max_s=0.01,
        request_timeout_s=5.0,
        max_attempts_per_request=4,
        early_stop_failures=3,
    )
    return LLMSettings(**(base | overrides))


def req(i: int, *, schema: dict | None = SCHEMA, seed: int | None = None, text: str = "", max_tokens: int = 200) -> ChatRequest:
    return ChatRequest(
        messages=[
            {"role": "system", "content": "You organise rooms for a tidy user."},
            {"role": "user", "content": f"Arrangement {i}: place mug, book and plate.{text}"},
        ],
        schema=schema,
        seed=i if seed is None else seed,
        temperature=0.7,
        top_p=0.95,
        max_tokens=max_tokens,
    )


class Run:
    """One client session: `Run(settings, cache_path)(lambda client: ...)`."""

    def __init__(self, settings: LLMSettings, cache_path: Path, endpoint=None, record_sleeps: bool = False):
        self.settings, self.cache_path, self.endpoint = settings, cache_path, endpoint
        self.record_sleeps = record_sleeps
        self.sleeps: list[float] = []
        self.client: LLMClient | None = None

    def __call__(self, body):
        async def main():
            with ResponseCache(self.cache_path) as cache:
                endpoint = self.endpoint if self.endpoint is not None else endpoint_for(self.settings)
                async with LLMClient(self.settings, cache, endpoint) as client:
                    self.client = client
                    if self.record_sleeps:

                        async def fake_sleep(delay: float) -> None:
                            self.sleeps.append(delay)
                            await asyncio.sleep(0)

                        client._sleep = fake_sleep
                    return await body(client)

        return asyncio.run(main())

    @property
    def stats(self):
        assert self.client is not None
        return self.client.stats


def complete_all(requests, *, concurrent: bool = True, exceptions: bool = False):
    async def body(client: LLMClient):
        if concurrent:
            return await asyncio.gather(*(client.complete(r) for r in requests), return_exceptions=exceptions)
        out = []
        for r in requests:
            try:
                out.append(await client.complete(r))
            except Exception as exc:  # noqa: BLE001 - collected for the assertions
                if not exceptions:
                    raise
                out.append(exc)
        return out

    return body


def cache_bytes(path: Path) -> bytes:
    return b"".join(p.read_bytes() for p in path.parent.glob(path.name + "*"))


# ------------------------------------------------------------------ answers and the cache


def test_answers_follow_the_schema_and_a_cached_rerun_sends_nothing(fault_server, tmp_path):
    server = fault_server()
    settings = settings_for(server.url)
    cache = tmp_path / "c.sqlite"
    requests = [req(i) for i in range(12)]
    first = Run(settings, cache)(complete_all(requests))
    assert all(isinstance(r, ChatResult) and not r.cached for r in first)
    assert all(schema_errors(r.parsed_json(), SCHEMA) == [] for r in first)
    assert {r.dialect for r in first} == {"json_schema"} and {r.model for r in first} == {"fault-model"}
    seen = server.stats.requests

    run = Run(settings, cache)
    second = run(complete_all(requests))
    assert server.stats.requests == seen  # not even GET /v1/models: the model is configured
    assert [r.content for r in second] == [r.content for r in first]
    assert [r.request_hash for r in second] == [r.request_hash for r in first]
    assert all(r.cached for r in second)
    assert (run.stats.cache_hits, run.stats.requests_sent, run.stats.probe_requests) == (12, 0, 0)


def test_same_request_same_answer_and_the_seed_changes_the_key(fault_server, tmp_path):
    server = fault_server()
    settings = settings_for(server.url)
    variants = [req(1), req(1, seed=2), req(1, text=" Quickly."), req(1, schema=keyed_enum_schema(["mug"], SURFACES))]
    results = Run(settings, tmp_path / "a.sqlite")(complete_all(variants))
    assert len({r.request_hash for r in results}) == 4
    again = Run(settings, tmp_path / "b.sqlite")(complete_all([req(1)]))  # a fresh cache: asks the server again
    assert again[0].content == results[0].content and not again[0].cached


def test_cache_key_ignores_url_api_key_and_dialect(fault_server, tmp_path, monkeypatch):
    plain = fault_server(dialect="json_schema")
    keyed = fault_server(dialect="llama_cpp_python", api_key=SECRET)
    cache = tmp_path / "c.sqlite"
    requests = [req(i) for i in range(5)]
    first = Run(settings_for(plain.url), cache)(complete_all(requests))

    monkeypatch.setenv("APOR_LLM_API_KEY", SECRET)
    second = Run(settings_for(keyed.url), cache)(complete_all(requests))
    assert keyed.stats.completions == 0
    assert [r.request_hash for r in second] == [r.request_hash for r in first]
    assert {r.dialect for r in second} == {"json_schema"}  # recorded with the answer that was replayed


def test_an_interrupted_run_resumes_without_duplicates(fault_server, tmp_path):
    server = fault_server()
    settings = settings_for(server.url, dialect="json_schema")
    cache = tmp_path / "c.sqlite"
    requests = [req(i) for i in range(20)]
    Run(settings, cache)(complete_all(requests[:7]))
    run = Run(settings, cache)
    run(complete_all(requests))
    stats = server.stats
    assert run.stats.cache_hits == 7 and run.stats.answers == 13
    assert sum(stats.answered_per_body.values()) == 20
    assert max(stats.per_body.values()) == 1


def test_identical_requests_in_flight_are_sent_once(fault_server, tmp_path):
    server = fault_server(latency_s=0.05)
    run = Run(settings_for(server.url, dialect="json_schema"), tmp_path / "c.sqlite")
    results = run(complete_all([req(3)] * 5))
    assert server.stats.completions == 1
    assert len({r.content for r in results}) == 1
    assert sorted(r.cached for r in results) == [False] + [True] * 4
    assert run.stats.cache_hits == 4


def test_truncated_answers_are_returned_flagged_stored_and_replayed(fault_server, tmp_path):
    server = fault_server(truncated=1.0)
    settings = settings_for(server.url, dialect="json_schema")
    cache = tmp_path / "c.sqlite"
    [result] = Run(settings, cache)(complete_all([req(1)]))
    assert result.truncated and result.finish_reason == "length"
    with pytest.raises(AnswerError, match="not valid JSON"):
        result.parsed_json()
    run = Run(settings, cache)
    [again] = run(complete_all([req(1)]))
    assert again.cached and again.truncated and again.content == result.content
    assert server.stats.completions == 1 and run.stats.truncated == 1
    with ResponseCache(cache) as c:
        assert c.counts().truncated_answers == 1


def test_max_tokens_cut_is_a_truncated_answer(fault_server, tmp_path):
    server = fault_server()
    [result] = Run(settings_for(server.url, dialect="json_schema"), tmp_path / "c.sqlite")(
        complete_all([req(1, max_tokens=3)])
    )
    assert result.truncated and len(result.content) <= 12


@pytest.mark.parametrize("fault", ["malformed_json", "schema_violation", "unknown_surface", "missing_object"])
def test_bad_answers_are_returned_as_they_came(fault_server, tmp_path, fault):
    server = fault_server(**{fault: 1.0})
    [result] = Run(settings_for(server.url, dialect="json_schema"), tmp_path / "c.sqlite")(complete_all([req(1)]))
    assert not result.truncated and server.stats.faults[fault] == 1
    if fault == "malformed_json":
        with pytest.raises(AnswerError):
            result.parsed_json()
        return
    value = result.parsed_json()
    errors = schema_errors(value, SCHEMA)
    assert errors
    if fault == "unknown_surface":
        assert any(str(v).endswith(".made_up_surface_9") for v in value.values())
    if fault == "missing_object":
        assert len(value) == 2 and "is a required property" in errors[0]


def test_answer_faults_do_not_depend_on_transport_faults(fault_server, tmp_path):
    answer_faults = dict(malformed_json=0.2, schema_violation=0.2, truncated=0.2, unknown_surface=0.2, missing_object=0.2)
    clean = fault_server(**answer_faults)
    flaky = fault_server(**answer_faults, http_500=0.2, http_429=0.1, drop=0.1, transport_seed=7)
    requests = [req(i) for i in range(30)]
    settings = dict(dialect="json_schema", max_attempts_per_request=16, early_stop_failures=50)
    first = Run(settings_for(clean.url, **settings), tmp_path / "a.sqlite")(complete_all(requests))
    run = Run(settings_for(flaky.url, **settings), tmp_path / "b.sqlite")
    second = run(complete_all(requests, concurrent=False))  # sequential: the seeded fault draws repeat
    assert [r.content for r in second] == [r.content for r in first]
    assert [r.finish_reason for r in second] == [r.finish_reason for r in first]
    assert run.stats.retries > 0 and sum(clean.stats.faults.values()) > 0


# ------------------------------------------------------------------ retries


@pytest.mark.parametrize(
    "fault, recorded",
    [("500", "HTTP 500"), ("429", "HTTP 429"), ("drop", "RemoteProtocolError"), ("hang", "timed out")],
)
def test_each_transport_fault_is_retried_and_recorded(fault_server, tmp_path, fault, recorded):
    server = fault_server(transport_script=(fault,), hang_s=3.0, retry_after=None)  # a 429 without Retry-After
    settings = settings_for(server.url, dialect="json_schema", request_timeout_s=0.5)
    cache = tmp_path / "c.sqlite"
    run = Run(settings, cache)
    [result] = run(complete_all([req(1)]))
    assert not result.cached and schema_errors(result.parsed_json(), SCHEMA) == []
    assert server.stats.completions == 2
    assert (run.stats.retries, run.stats.transport_failures, run.stats.requests_sent) == (1, 1, 2)
    assert run.stats.reconnects == 0  # the server had read the request: no reconnect at once
    with ResponseCache(cache) as c:
        [failure] = c.failures(result.request_hash)
        assert recorded in failure.error and "attempt 1/4" in failure.error


def test_a_429_with_retry_after_is_later_not_a_failed_attempt(fault_server, tmp_path):
    server = fault_server(transport_script=("429",) * 6, retry_after="1")
    settings = settings_for(server.url, dialect="json_schema", backoff_base_s=0.2, max_attempts_per_request=2)
    run = Run(settings, tmp_path / "c.sqlite", record_sleeps=True)
    [result] = run(complete_all([req(1)]))  # six 429s, two attempts allowed: none of them counted
    assert isinstance(result, ChatResult) and server.stats.completions == 7
    assert len(run.sleeps) == 6 and all(1.0 <= s <= 1.2 for s in run.sleeps), run.sleeps  # as told, plus jitter
    assert (run.stats.rate_limited, run.stats.transport_failures) == (6, 0)
    with ResponseCache(tmp_path / "c.sqlite") as c:
        assert c.failures(result.request_hash) == []


def test_waiting_on_429s_is_bounded_by_its_own_time_budget(fault_server, tmp_path):
    server = fault_server(transport_script=("429",) * 10, retry_after="1")
    settings = settings_for(
        server.url, dialect="json_schema", backoff_base_s=0.001, max_attempts_per_request=3, rate_limit_wait_s=2.5
    )
    run = Run(settings, tmp_path / "c.sqlite", record_sleeps=True)
    [error] = run(complete_all([req(1)], exceptions=True))
    # Two waits of about 1 s fit in 2.5 s; from then on each 429 is a failed attempt (Retry-After still honoured).
    assert isinstance(error, TransportError) and "after 3 attempts" in str(error) and "HTTP 429" in str(error)
    assert server.stats.completions == 5 and (run.stats.rate_limited, run.stats.transport_failures) == (2, 3)
    assert len(run.sleeps) == 4 and all(1.0 <= s <= 1.001 for s in run.sleeps), run.sleeps


def test_backoff_is_capped_exponential_with_jitter(fault_server, tmp_path):
    server = fault_server(transport_script=("500",) * 5, retry_after=None)
    settings = settings_for(
        server.url, dialect="json_schema", backoff_base_s=0.1, backoff_max_s=0.3, max_attempts_per_request=6
    )
    run = Run(settings, tmp_path / "c.sqlite", record_sleeps=True)
    [result] = run(complete_all([req(1)]))
    assert not result.cached
    ceilings = [0.1, 0.2, 0.3, 0.3, 0.3]
    assert len(run.sleeps) == 5
    assert all(c / 2 <= s <= c for s, c in zip(run.sleeps, ceilings)), run.sleeps


def test_attempts_are_bounded_then_transport_error(fault_server, tmp_path):
    server = fault_server(http_500=1.0)
    cache = tmp_path / "c.sqlite"
    run = Run(settings_for(server.url, dialect="json_schema", early_stop_failures=10), cache)
    [error] = run(complete_all([req(1)], exceptions=True))
    assert isinstance(error, TransportError) and not isinstance(error, EndpointDown)
    assert "after 4 attempts" in str(error) and "HTTP 500" in str(error)
    assert server.stats.completions == 4
    with ResponseCache(cache) as c:
        assert len(c.failures(error.request_hash)) == 4 and c.counts().answers == 0


def test_a_rejected_request_is_not_retried_and_successes_reset_the_streak(fault_server, tmp_path):
    server = fault_server(reject_marker="TOO-LONG")
    requests = [req(1, text=" TOO-LONG"), req(2, text=" TOO-LONG"), req(3), req(4, text=" TOO-LONG"), req(5, text=" TOO-LONG")]
    run = Run(settings_for(server.url, dialect="json_schema", early_stop_failures=3), tmp_path / "c.sqlite")
    results = run(complete_all(requests, concurrent=False, exceptions=True))
    kinds = [type(r).__name__ for r in results]
    assert kinds == ["RequestRejected", "RequestRejected", "ChatResult", "RequestRejected", "RequestRejected"]
    assert isinstance(results[0], RequestRejected) and results[0].status == 400
    assert "maximum context length" in str(results[0])
    assert server.stats.completions == 5 and run.stats.retries == 0


# ------------------------------------------------------------------ early stop


def test_consecutive_failures_stop_the_run(fault_server, tmp_path):
    server = fault_server(http_500=1.0)
    settings = settings_for(server.url, dialect="json_schema", max_attempts_per_request=2, early_stop_failures=3)
    results = Run(settings, tmp_path / "c.sqlite")(complete_all([req(i) for i in range(5)], concurrent=False, exceptions=True))
    kinds = [type(r).__name__ for r in results]
    assert kinds == ["TransportError", "TransportError", "EndpointDown", "EndpointDown", "EndpointDown"]
    assert server.stats.completions == 6  # nothing sent after the stop
    message = str(results[2])
    assert "3 requests in a row failed" in message and server.url in message and "APOR_LLM_URL" in message


def test_a_server_dying_mid_run_stops_the_run(fault_server, tmp_path):
    server = fault_server()
    settings = settings_for(server.url, dialect="json_schema", max_attempts_per_request=2, early_stop_failures=2)

    async def body(client: LLMClient):
        first = await client.complete(req(0))
        server.stop()
        out = []
        for i in (1, 2, 3):
            try:
                out.append(await client.complete(req(i)))
            except Exception as exc:  # noqa: BLE001
                out.append(exc)
        return first, out

    first, later = Run(settings, tmp_path / "c.sqlite")(body)
    assert isinstance(first, ChatResult)
    assert [type(e).__name__ for e in later] == ["TransportError", "EndpointDown", "EndpointDown"]
    assert "ConnectError" in str(later[0])


def test_a_closed_port_is_endpoint_down_at_once(closed_port_url, tmp_path):
    settings = settings_for(closed_port_url)
    with pytest.raises(EndpointDown) as info:
        Run(settings, tmp_path / "c.sqlite")(complete_all([req(1)]))
    message = str(info.value)
    assert closed_port_url in message and "cannot be reached" in message and "APOR_LLM_URL" in message


@pytest.mark.parametrize("dialect", ["auto", "json_schema"])
def test_a_wrong_model_name_is_endpoint_down_at_once(fault_server, tmp_path, dialect):
    server = fault_server()
    settings = settings_for(server.url, model="no-such-model", dialect=dialect)
    run = Run(settings, tmp_path / "c.sqlite")
    results = run(complete_all([req(1), req(2)], concurrent=False, exceptions=True))
    assert all(isinstance(r, EndpointDown) for r in results)
    message = str(results[0])
    assert "no-such-model" in message and "HTTP 404" in message and "APOR_LLM_MODEL" in message
    assert server.stats.completions == 1


def test_without_a_model_the_servers_first_model_is_used_and_reruns_only_list_models(fault_server, tmp_path):
    server = fault_server(models=("served-a", "served-b"))
    settings = settings_for(server.url, model=None)
    cache = tmp_path / "c.sqlite"
    [first] = Run(settings, cache)(complete_all([req(1)]))
    assert first.model == "served-a"
    before = server.stats
    [again] = Run(settings, cache)(complete_all([req(1)]))
    after = server.stats
    assert again.cached and after.completions == before.completions
    assert after.models_requests == before.models_requests + 1


# ------------------------------------------------------------------ API key


def test_the_api_key_is_sent_but_never_stored_logged_or_shown(fault_server, tmp_path, monkeypatch):
    monkeypatch.setenv("APOR_LLM_API_KEY", SECRET)
    server = fault_server(api_key=SECRET, transport_script=("500",), echo_auth_in_errors=True)
    cache = tmp_path / "c.sqlite"
    one_attempt = settings_for(server.url, dialect="json_schema", max_attempts_per_request=1, early_stop_failures=5)
    run = Run(one_attempt, cache)
    [error] = run(complete_all([req(1)], exceptions=True))
    assert isinstance(error, TransportError)
    assert "request had Authorization: Bearer ***" in str(error)  # the server echoed the key; we redacted it
    [result] = Run(settings_for(server.url), cache)(complete_all([req(1)]))  # probe, then attempt 2: 200
    assert isinstance(result, ChatResult) and not result.cached
    assert set(server.stats.auth_headers) == {f"Bearer {SECRET}"}
    with ResponseCache(cache) as c:
        [failure] = c.failures(result.request_hash)
        assert "Bearer ***" in failure.error
    assert SECRET.encode() not in cache_bytes(cache)
    for text in (str(error), repr(error), repr(run.client), repr(run.client.endpoint), repr(one_attempt)):
        assert SECRET not in text


def test_a_refused_api_key_is_endpoint_down_without_the_key(fault_server, tmp_path, monkeypatch):
    monkeypatch.setenv("APOR_LLM_API_KEY", SECRET)
    server = fault_server(api_key="the-right-key", echo_auth_in_errors=True)
    with pytest.raises(EndpointDown) as info:
        Run(settings_for(server.url), tmp_path / "c.sqlite")(complete_all([req(1)]))
    message = str(info.value)
    assert "401" in message and "APOR_LLM_API_KEY" in message and SECRET not in message


# ------------------------------------------------------------------ Gemma roles, concurrency


def test_gemma_role_rules_hold_on_the_wire(fault_server, tmp_path):
    server = fault_server(gemma_roles=True)
    raw = {"model": "fault-model", "messages": [{"role": "system", "content": "s"}, {"role": "user", "content": "u"}]}
    assert httpx2.post(f"{server.url}/chat/completions", json=raw).status_code == 400  # the server does check
    request = ChatRequest(
        messages=[
            {"role": "system", "content": "Rules."},
            {"role": "user", "content": "Place the mug."},
            {"role": "assistant", "content": "{}"},
            {"role": "user", "content": "The mug is missing."},
            {"role": "user", "content": "Answer again."},
        ],
        schema=SCHEMA,
        seed=1,
        temperature=0.0,
        top_p=1.0,
        max_tokens=100,
    )
    [result] = Run(settings_for(server.url, dialect="json_schema"), tmp_path / "c.sqlite")(complete_all([request]))
    assert schema_errors(result.parsed_json(), SCHEMA) == []


def test_system_role_keep_sends_the_system_turn(fault_server, tmp_path):
    plain = fault_server(gemma_roles=False)
    [kept] = Run(settings_for(plain.url, dialect="json_schema", system_role="keep"), tmp_path / "k.sqlite")(complete_all([req(1)]))
    [merged] = Run(settings_for(plain.url, dialect="json_schema"), tmp_path / "k.sqlite")(complete_all([req(1)]))
    assert not kept.cached and not merged.cached and kept.request_hash != merged.request_hash  # one cache, two keys
    gemma = fault_server(gemma_roles=True)  # refuses a system turn: proof that it is on the wire
    [refused] = Run(settings_for(gemma.url, dialect="json_schema", system_role="keep"), tmp_path / "g.sqlite")(
        complete_all([req(1)], exceptions=True)
    )
    assert isinstance(refused, RequestRejected) and refused.status == 400


def test_several_base_urls_share_the_load_within_their_limits(fault_server, tmp_path):
    a, b = fault_server(latency_s=0.02), fault_server(latency_s=0.02)
    run = Run(settings_for(a.url, b.url, concurrency=2), tmp_path / "c.sqlite")

    async def body(client: LLMClient):
        results = await asyncio.gather(*(client.complete(req(i)) for i in range(24)))
        return results, client.capacity

    results, capacity = run(body)
    assert capacity == 4 and len({r.request_hash for r in results}) == 24
    sa, sb = a.stats, b.stats
    assert sa.answered > 1 and sb.answered > 1  # the probe of each URL + a share of the requests
    assert sa.answered + sb.answered == 24 + 2
    assert sa.max_concurrent <= 2 and sb.max_concurrent <= 2


def test_one_request_in_flight_when_the_endpoint_allows_one(fault_server, tmp_path):
    server = fault_server(latency_s=0.01)
    Run(settings_for(server.url, concurrency=1), tmp_path / "c.sqlite")(complete_all([req(i) for i in range(8)]))
    assert server.stats.max_concurrent == 1 and server.stats.answered == 8 + 1


def test_by_default_the_in_flight_limit_grows_on_a_batching_server_within_its_maximum(tmp_path):
    with batching_server(capacity_tps=1e6, per_request_tps=200) as server:  # no knee within reach
        run = Run(settings_for(server.url, dialect="json_schema", max_concurrency=24), tmp_path / "c.sqlite")
        run(complete_all([req(i) for i in range(400)]))
        peak, url = server.pacer.peak_in_flight, server.url
    limit = run.client._slots.limits[url]
    # The first window (16 in flight, every request waiting for a slot) grows the limit (x4, to
    # the maximum); what follows depends on this machine's load (a busy client shows as
    # latency), never above 24.
    assert limit.policy.initial < peak <= 24 and limit.decisions["slow start"] >= 1
    assert run.stats.in_flight_limit == limit.limit and run.stats.failed_requests == 0


def test_overload_answers_back_the_limit_off_and_every_request_is_answered(tmp_path):
    # 0.2 s an answer: the first 16 requests (the initial limit) overlap at the server, which
    # refuses those above 4.
    server = batching_server(capacity_tps=1e6, per_request_tps=100, overload_above=4, retry_after="0")
    with server:
        run = Run(settings_for(server.url, dialect="json_schema", max_attempts_per_request=6), tmp_path / "c.sqlite")
        results = run(complete_all([req(i) for i in range(60)]))
        refused, url = server.pacer.rejected, server.url
    limit = run.client._slots.limits[url]
    assert len({r.request_hash for r in results}) == 60 and run.stats.failed_requests == 0
    assert refused >= 1 and limit.decisions["back off"] >= 1
    assert limit.limit < limit.policy.initial  # it came down (a probe goes at most 1.25 x above the ceiling)


def test_connections_turned_away_by_a_full_accept_queue_go_again_at_once_and_keep_the_limit(tmp_path, caplog):
    # The server's listen backlog holds BACKLOG connections: slow start's bursts of new ones (16,
    # then 48 more) overflow it, and the kernel resets some before the server reads their request.
    # Each goes again at once: it had no room, it is not overloaded. Only a request turned away
    # more than UNACCEPTED_RECONNECTS times in a row is a failed attempt, which eases the limit
    # off; it comes back, no ceiling.
    caplog.set_level(logging.DEBUG, logger="apor.llm")
    with batching_server(capacity_tps=1e6, per_request_tps=40, backlog=BACKLOG) as server:  # ~0.5 s an answer, no knee
        settings = settings_for(server.url, dialect="json_schema", max_concurrency=64, backoff_base_s=0.2,
                                max_attempts_per_request=8, request_timeout_s=30)
        run = Run(settings, tmp_path / "c.sqlite")
        results = run(complete_all([req(i) for i in range(300)]))
    path = [(r.args[1], r.args[2]) for r in caplog.records if r.msg.startswith("LLM in-flight limit")]
    assert len({r.request_hash for r in results}) == 300 and run.stats.failed_requests == 0
    assert run.stats.reconnects >= 1, f"the accept queue never overflowed: {path}"
    assert run.stats.reconnects >= UNACCEPTED_RECONNECTS * run.stats.transport_failures, run.stats
    signals = [i for i, (action, _) in enumerate(path) if action in ("back off", "ease off")]
    assert all(path[i][0] == "ease off" for i in signals), path  # no refusal was taken for an overload
    if signals:
        level = path[signals[0] - 1][1] if signals[0] else LimitPolicy.adaptive(64).initial  # before the burst
        assert max(limit for _, limit in path[signals[0]:]) >= level, path  # back to the level that was working


def complete_after_resets(server, resets: int):
    """A session body: the client made ready (its start lists the models), then, the server's
    counters cleared, one request while the server resets its next `resets` connections."""

    async def body(client: LLMClient):
        await client.ready()
        server.reset_stats()
        server.reset_next_connections(resets)
        return await client.complete(req(1))

    return body


def test_connections_reset_before_the_request_was_read_go_again_at_once_and_the_limit_stays(fault_server, tmp_path):
    # The server resets its first connections as it accepts them, their request unread: it had no
    # room to take them, it is not overloaded. The request goes again at once, each time on a new
    # connection: no failed attempt, no wait, no failure recorded, the limit where it was.
    server = fault_server()
    cache = tmp_path / "c.sqlite"
    run = Run(settings_for(server.url, dialect="json_schema"), cache, record_sleeps=True)
    result = run(complete_after_resets(server, UNACCEPTED_RECONNECTS))
    stats, limit = server.stats, run.client._slots.limits[server.url]
    assert not result.cached and schema_errors(result.parsed_json(), SCHEMA) == []
    assert (stats.connections, stats.completions) == (UNACCEPTED_RECONNECTS + 1, 1)  # the last one served it
    assert (run.stats.transport_failures, run.stats.retries, run.sleeps) == (0, 0, [])
    assert limit.limit == limit.policy.initial and sum(limit.decisions.values()) == 0
    with ResponseCache(cache) as c:
        assert c.failures(result.request_hash) == []
    assert run.stats.reconnects == UNACCEPTED_RECONNECTS


def test_connections_reset_past_the_reconnect_budget_are_a_failed_attempt_that_eases_the_limit_off(
    fault_server, tmp_path
):
    server = fault_server()
    cache = tmp_path / "c.sqlite"
    run = Run(settings_for(server.url, dialect="json_schema"), cache, record_sleeps=True)
    result = run(complete_after_resets(server, UNACCEPTED_RECONNECTS + 1))
    stats, limit = server.stats, run.client._slots.limits[server.url]
    assert not result.cached and (stats.connections, stats.completions) == (UNACCEPTED_RECONNECTS + 2, 1)
    # The first attempt's connections were all reset: it failed, as any refused connection does
    # (recorded, a back-off wait, the limit eased off without a ceiling); the second was answered.
    assert (run.stats.reconnects, run.stats.transport_failures, run.stats.retries) == (UNACCEPTED_RECONNECTS, 1, 1)
    assert len(run.sleeps) == 1 and limit.decisions == Counter({"ease off": 1})
    with ResponseCache(cache) as c:
        [failure] = c.failures(result.request_hash)
        assert "attempt 1/4" in failure.error and "Connection reset by peer" in failure.error, failure.error


def test_a_pinned_concurrency_is_never_exceeded_nor_adapted(tmp_path):
    with batching_server(capacity_tps=1e6, per_request_tps=200) as server:
        run = Run(settings_for(server.url, dialect="json_schema", concurrency=3), tmp_path / "c.sqlite")
        run(complete_all([req(i) for i in range(60)]))
        peak, url = server.pacer.peak_in_flight, server.url
    limit = run.client._slots.limits[url]
    assert peak == 3 and limit.limit == 3 and sum(limit.decisions.values()) == 0


# ------------------------------------------------------------------ the embedded endpoint, lazily


def test_a_fully_cached_run_never_starts_the_embedded_server(tmp_path):
    calls: list[str] = []

    def locate():
        calls.append("locate")
        raise EmbeddedServerError("no model file in this test")

    spec = EmbeddedModel("test", "test-model-q4", "gemma", 2048, "none", locate)
    settings = LLMSettings()
    cache_path = tmp_path / "c.sqlite"
    request = req(1)
    identity = request_identity(
        model=spec.alias,
        messages=normalize_messages(request.messages),
        temperature=request.temperature,
        top_p=request.top_p,
        max_tokens=request.max_tokens,
        seed=request.seed,
        schema=request.schema,
    )
    with ResponseCache(cache_path) as cache:
        cache.put(request_key(identity), StoredAnswer('{"mug": "UNPLACED"}', "stop", 5, 5, spec.alias, "json_object", 2.0))

    server = EmbeddedServer(spec)
    [hit] = Run(settings, cache_path, endpoint=server)(complete_all([request]))
    assert hit.cached and hit.model == "test-model-q4" and calls == [] and server.processes == []

    with pytest.raises(EndpointDown, match="no model file in this test"):
        Run(settings, cache_path, endpoint=EmbeddedServer(spec))(complete_all([req(2)]))
    assert calls == ["locate"]


def test_a_configured_dialect_the_server_refuses_is_endpoint_down_at_once(fault_server, tmp_path):
    server = fault_server(dialect="llama_cpp_python")
    with pytest.raises(EndpointDown, match="set llm.dialect to auto"):
        Run(settings_for(server.url, dialect="json_schema"), tmp_path / "c.sqlite")(complete_all([req(1)]))
    assert server.stats.completions == 1


def test_an_answer_stored_meanwhile_by_another_process_wins(fault_server, tmp_path):
    """Two processes sharing a cache fetch one key: both return what the cache keeps."""
    server = fault_server()
    settings = settings_for(server.url, dialect="json_schema")
    path = tmp_path / "c.sqlite"

    class LateCache(ResponseCache):
        """Misses the first lookup, as if the other process stored its answer just after it."""

        misses = 1

        def get(self, key):
            if self.misses:
                self.misses -= 1
                super().put(key, StoredAnswer('{"mug": "UNPLACED"}', "stop", 1, 1, "fault-model", "prompt", 9.0))
                return None
            return super().get(key)

    async def main():
        with LateCache(path) as cache:
            async with LLMClient(settings, cache, endpoint_for(settings)) as client:
                return await client.complete(req(1))

    result = asyncio.run(main())
    assert server.stats.answered == 1  # this process did fetch its own answer ...
    assert (result.content, result.dialect, result.cached) == ('{"mug": "UNPLACED"}', "prompt", False)  # ... but kept the stored one
