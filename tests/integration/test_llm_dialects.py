"""Structured-output dialects on the wire, and probing which one a server speaks."""

from __future__ import annotations

import asyncio
import json

import pytest
from support.fault_server import keyed_enum_schema

from apor.config import LLMSettings
from apor.llm import EndpointDown, probe
from apor.llm.dialects import (
    PROBE_SCHEMA,
    PROBE_VALUE,
    ProbeAnswer,
    judge_probe_answer,
    probe_dialect,
    wire_body,
)

pytestmark = [pytest.mark.usefixtures("no_llm_env"), pytest.mark.timeout(60)]

SCHEMA = keyed_enum_schema(["mug"], ["shelf_a.top", "UNPLACED"])
MESSAGES = [{"role": "user", "content": "Place it."}, {"role": "assistant", "content": "{}"}, {"role": "user", "content": "Again."}]


def body(dialect: str, schema: dict | None = SCHEMA, seed: int = 5) -> dict:
    return wire_body(dialect, model="m", messages=MESSAGES, schema=schema, temperature=0.7, top_p=0.9, max_tokens=64, seed=seed)


def test_wire_formats():
    assert body("json_schema")["response_format"] == {
        "type": "json_schema",
        "json_schema": {"name": "answer", "schema": SCHEMA, "strict": True},
    }
    assert body("json_object")["response_format"] == {"type": "json_object", "schema": SCHEMA}
    prompt = body("prompt")
    assert "response_format" not in prompt
    assert prompt["messages"][:2] == MESSAGES[:2]
    last = prompt["messages"][-1]["content"]
    assert last.startswith("Again.") and json.loads(last[last.index("{") :]) == SCHEMA
    assert MESSAGES[-1]["content"] == "Again."  # the caller's messages are not modified
    for dialect in ("json_schema", "json_object", "prompt"):
        free = body(dialect, schema=None)
        assert "response_format" not in free and free["messages"] == MESSAGES


def test_the_seed_is_sent_within_31_bits():
    assert body("json_schema", seed=5)["seed"] == 5
    assert 0 <= body("json_schema", seed=2**62 + 5)["seed"] < 2**31


@pytest.mark.parametrize(
    "answer, outcome",
    [
        (ProbeAnswer(200, content=json.dumps({"probe": PROBE_VALUE})), "ok"),
        (ProbeAnswer(200, content='{"probe": "something else"}'), "ignored"),
        (ProbeAnswer(200, content="I am a helpful assistant."), "ignored"),
        (ProbeAnswer(500, detail="Input should be 'text' or 'json_object'"), "rejected"),
        (ProbeAnswer(None, detail="ConnectError"), "error"),
    ],
)
def test_judging_probe_answers(answer, outcome):
    assert judge_probe_answer("json_schema", answer).outcome == outcome


def test_the_probe_schema_admits_exactly_one_value_absent_from_the_prompt():
    assert PROBE_SCHEMA["properties"]["probe"]["enum"] == [PROBE_VALUE]
    no_schema = wire_body("json_schema", model="m", messages=[{"role": "user", "content": "x"}], schema=None,
                          temperature=0, top_p=1, max_tokens=8, seed=0)  # fmt: skip
    assert PROBE_VALUE not in json.dumps(no_schema)


def test_probe_stops_at_the_first_dialect_that_validates():
    sent: list[dict] = []

    async def send(b: dict) -> ProbeAnswer:
        sent.append(b)
        fmt = b.get("response_format", {}).get("type")
        return ProbeAnswer(200, content=json.dumps({"probe": PROBE_VALUE}) if fmt == "json_object" else "{}")

    result = asyncio.run(probe_dialect("http://x/v1", "m", send))
    assert (result.dialect, result.how) == ("json_object", "probed")
    assert [o.outcome for o in result.outcomes] == ["ignored", "ok"] and len(sent) == 2


def settings_for(url: str, **overrides: object) -> LLMSettings:
    return LLMSettings(**({"base_urls": [url], "model": "fault-model", "backoff_base_s": 0.001} | overrides))


@pytest.mark.parametrize(
    "mode, chosen, outcomes",
    [
        ("json_schema", "json_schema", ["ok", "ignored", "ok"]),
        ("llama_cpp_python", "json_object", ["rejected", "ok", "ok"]),
        ("ignore_format", "prompt", ["ignored", "ignored", "ok"]),
    ],
)
def test_probe_picks_the_dialect_each_server_honours(fault_server, mode, chosen, outcomes):
    server = fault_server(dialect=mode)
    report = asyncio.run(probe(settings_for(server.url)))
    [url] = report.urls
    assert url.dialect == chosen and url.how == "probed"
    assert [o.outcome for o in url.outcomes] == outcomes
    if mode == "llama_cpp_python":
        assert "json_object" in url.outcomes[0].detail  # the server's own explanation is kept
    text = str(report)
    assert server.url in text and f"chosen: {chosen}" in text and "fault-model" in text


def test_probe_falls_back_to_the_prompt_dialect_when_nothing_validates(fault_server):
    server = fault_server(dialect="ignore_format", follows_prompt_schema=False)
    report = asyncio.run(probe(settings_for(server.url)))
    assert (report.urls[0].dialect, report.urls[0].how) == ("prompt", "fallback")


def test_a_configured_dialect_skips_the_probe(fault_server):
    server = fault_server(dialect="llama_cpp_python")
    report = asyncio.run(probe(settings_for(server.url, dialect="json_object")))
    assert (report.urls[0].dialect, report.urls[0].how) == ("json_object", "configured")
    assert server.stats.completions == 0


def test_a_server_failing_every_probe_is_endpoint_down(fault_server):
    server = fault_server(http_500=1.0)
    with pytest.raises(EndpointDown) as info:
        asyncio.run(probe(settings_for(server.url)))
    message = str(info.value)
    assert "no structured-output dialect works" in message and server.url in message
    assert server.stats.completions == 9  # 3 dialects x 3 attempts


def test_probe_reports_every_url(fault_server):
    a, b = fault_server(dialect="json_schema"), fault_server(dialect="llama_cpp_python")
    report = asyncio.run(probe(LLMSettings(base_urls=[a.url, b.url], model="fault-model", backoff_base_s=0.001)))
    assert report.dialects == {a.url: "json_schema", b.url: "json_object"}
