"""llm/conversation.py: the one ask -> check -> re-prompt -> restart loop, over real HTTP against
the fault-injecting server on 127.0.0.1."""

from __future__ import annotations

import asyncio
import sqlite3
from pathlib import Path

import pytest

from apor.config import LLMSettings
from apor.llm.client import ChatRequest, ChatResult, LLMClient
from apor.llm.conversation import Outcome, Verdict, converse, user_turn
from support.fault_server import FaultConfig

SCHEMA = {"type": "object", "properties": {"n": {"type": "integer"}}, "required": ["n"], "additionalProperties": False}


class Counting:
    """Rejects the first `reject` answers (as usable when `soft`), then accepts; records every request."""

    def __init__(self, reject: int, *, max_repairs: int, max_restarts: int, soft: bool = False):
        self.reject, self.soft = reject, soft
        self.max_repairs, self.max_restarts = max_repairs, max_restarts
        self.requests: list[tuple[int, int, list[dict]]] = []
        self.checked = 0

    def opening(self, restart: int) -> list[dict]:
        return user_turn(f"give a number (restart {restart})")

    def request(self, messages: list[dict], restart: int, repair: int) -> ChatRequest:
        self.requests.append((restart, repair, messages))
        return ChatRequest(messages, SCHEMA, seed=100 * restart + repair, temperature=0.0, top_p=1.0, max_tokens=64)

    def check(self, result: ChatResult) -> Verdict[int]:
        self.checked += 1
        value = result.parsed_json()["n"]
        if self.checked <= self.reject:
            return Verdict.reject(f"wrong number {self.checked}", value if self.soft else None)
        return Verdict.accept(value)

    def repair_turn(self, verdict: Verdict[int]) -> str:
        return f"fix it: {verdict.problems}"


def run(server_url: str, cache: Path, task: Counting, **llm: object) -> Outcome[int]:
    settings = LLMSettings(base_urls=[server_url], model="fault-model", dialect="json_schema", **llm)

    async def go() -> Outcome[int]:
        async with LLMClient.open(settings, cache) as client:
            return await converse(client, task)

    return asyncio.run(go())


def test_rejected_answers_are_re_prompted_with_their_problems(fault_server, tmp_path: Path):
    server = fault_server(FaultConfig())
    task = Counting(2, max_repairs=2, max_restarts=1)
    outcome = run(server.url, tmp_path / "c.sqlite", task)
    assert outcome.ok and isinstance(outcome.value, int)
    assert outcome.attempts == 3 and len(outcome.results) == 3
    assert outcome.reasons == ["attempt 1: wrong number 1", "attempt 2: wrong number 2"]
    assert [(r, p) for r, p, _ in task.requests] == [(0, 0), (0, 1), (0, 2)]
    last = task.requests[-1][2]
    assert [m["role"] for m in last] == ["user", "assistant", "user", "assistant", "user"]
    assert last[1]["content"] == outcome.results[0].content
    assert last[4]["content"] == "fix it: wrong number 2"
    assert outcome.kept is outcome.results[-1]


def test_hard_failures_restart_afresh_then_record_every_reason(fault_server, tmp_path: Path):
    server = fault_server(FaultConfig())
    task = Counting(99, max_repairs=1, max_restarts=1)
    outcome = run(server.url, tmp_path / "c.sqlite", task)
    assert not outcome.ok and outcome.value is None and outcome.kept is None
    assert outcome.attempts == 4
    assert [(r, p) for r, p, _ in task.requests] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert task.requests[2][2] == user_turn("give a number (restart 1)"), "a restart opens a new conversation"
    assert [r.split(":")[0] for r in outcome.reasons] == [f"attempt {i}" for i in range(1, 5)]


def test_a_usable_answer_is_kept_when_the_re_prompts_do_not_fix_it(fault_server, tmp_path: Path):
    server = fault_server(FaultConfig())
    task = Counting(99, max_repairs=2, max_restarts=2, soft=True)
    outcome = run(server.url, tmp_path / "c.sqlite", task)
    assert outcome.ok and outcome.attempts == 3, "soft problems never restart"
    assert outcome.kept is outcome.results[-1]
    assert outcome.value == outcome.results[-1].parsed_json()["n"]
    assert len(outcome.reasons) == 3


def test_a_request_without_answer_ends_its_restart_with_the_reason(fault_server, tmp_path: Path):
    server = fault_server(FaultConfig(http_500=1.0))
    task = Counting(0, max_repairs=2, max_restarts=1)
    outcome = run(server.url, tmp_path / "c.sqlite", task, max_attempts_per_request=1, backoff_base_s=0.0,
                  backoff_max_s=0.0, early_stop_failures=10)
    assert not outcome.ok and outcome.results == []
    assert outcome.attempts == 2, "one request per restart: re-prompting needs an answer"
    assert all(r.startswith(f"attempt {i}: request failed: ") for i, r in enumerate(outcome.reasons, 1))


def test_a_client_opened_with_its_cache_closes_it(fault_server, tmp_path: Path):
    server = fault_server(FaultConfig())
    settings = LLMSettings(base_urls=[server.url], model="fault-model", dialect="json_schema")

    async def go() -> LLMClient:
        async with LLMClient.open(settings, tmp_path / "c.sqlite") as client:
            await converse(client, Counting(0, max_repairs=0, max_restarts=0))
        return client

    client = asyncio.run(go())
    assert client.cache is not None and client.cache.path == tmp_path / "c.sqlite"
    with pytest.raises(sqlite3.ProgrammingError, match="closed"):
        client.cache.get("0" * 64)
