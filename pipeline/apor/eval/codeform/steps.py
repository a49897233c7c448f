"""The LLM side of the code-form baselines: plain-text requests as PARSEC sends them (no response
schema, no re-prompt; one answer per request, read whatever it holds), memoised by content, timed
per step, and the per-scenario run around them.

A step at temperature 0 (CSLM's rules, TidyBot's two calls) is determined by its content: its
seed is derived from (master seed, step) only, so a demonstration summarised for several
targets, or the same scene shown twice, is one request, and the response cache dedupes it
across runs. A sampled step (temperature above 0: CSLM's merge, its repair and its placement,
APRICOT-NI's preference and plan) is PARSEC's one sample per scenario: the scenario id joins its
memo key and its seed, so every scenario sends its own request, with its own cache key. With
`share_samples` (the eval config's `samples: shared`) a sampled step is keyed by content like
a temperature-0 one: one sample then serves every scenario whose prompt is the same (fewer
requests, but those scenarios' answers are one draw, not independent ones). A request the endpoint cannot answer
(TransportError after the client's retries, RequestRejected) gives no answer: the step fails and
the model says what that means; EndpointDown stops the run. An answer longer than its request's
max_tokens can make (llm/answers.py) is unreadable: the step fails the same way.

Time: every step keeps the latency of its request (the original one when the answer comes from
the cache, so a cached rerun reports the same runtime). A scenario's full time is the sum over
the steps it needs, as if it ran alone (the paper's "full CSLM reasoning time" per case); the
amortised time splits a shared step among the scenarios using it (eval.cslm.attribute).
"""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections import Counter
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

from apor.config import LLMSettings
from apor.eval.config import Sampling
from apor.eval.cslm import StepRecord, attribute, standalone
from apor.llm.answers import within_limit
from apor.llm.client import ChatRequest, LLMClient
from apor.llm.errors import AnswerError, TransportError
from apor.models import Scenario
from apor.seeding import derive_seed

T = TypeVar("T")


@dataclass(frozen=True)
class Answer:
    """One step's answer: its text (None when the request got no answer, or one too long to read:
    llm/answers.py) and its record."""

    text: str | None
    record: StepRecord


def content_key(*parts: object) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, ensure_ascii=False).encode()).hexdigest()


class TextSteps:
    """Plain-text steps over one client. `ask` sends (or finds in the memo) one request; `shared`
    memoises any composite piece of work by key (concurrent callers wait for the same task).
    `on_step(record)` is called after every request sent or found in the cache."""

    def __init__(self, client: LLMClient, settings: LLMSettings, seed: int,
                 on_step: Callable[[StepRecord], None] | None = None, share_samples: bool = False):
        self.client, self.settings, self.seed, self.on_step = client, settings, seed, on_step
        self.share_samples = share_samples
        self.records: dict[str, StepRecord] = {}
        self.counts: dict[str, Counter] = {}  # step -> steps, requests, cached, failed
        self._tasks: dict[str, asyncio.Future] = {}

    async def shared(self, key: str, start: Callable[[], Awaitable[T]]) -> T:
        task = self._tasks.get(key)
        if task is None:
            task = self._tasks[key] = asyncio.ensure_future(start())
        return await task

    def sample_of(self, sampling: Sampling, scenario_id: str) -> tuple[str, ...]:
        """What besides its content tells a step's answers apart: the scenario for a sampled step
        (its own sample), nothing for a step at temperature 0 or when samples are shared."""
        return () if self.share_samples or sampling.temperature == 0 else (scenario_id,)

    async def ask(self, step: str, messages: list[dict[str, str]], sampling: Sampling, scenario_id: str,
                  schema: dict | None = None) -> Answer:
        """One request of `step` for `scenario_id` (memoised by its content, and by the scenario
        when it is sampled: sample_of)."""
        sample = self.sample_of(sampling, scenario_id)
        key = content_key(step, messages, sampling.model_dump(), schema, *sample)
        seed = derive_seed(self.seed, step, *sample) % (2**31)
        return await self.shared(key, lambda: self._send(step, key, seed, messages, sampling, schema))

    async def _send(self, step: str, key: str, seed: int, messages: list[dict[str, str]], sampling: Sampling,
                    schema: dict | None) -> Answer:
        request = ChatRequest.from_settings(
            self.settings, messages, schema, seed, purpose=step,
            temperature=sampling.temperature, top_p=sampling.top_p, max_tokens=sampling.max_tokens,
        )
        counts = self.counts.setdefault(step, Counter())
        counts["steps"] += 1
        try:
            result = await self.client.complete(request)
        except TransportError as exc:
            record = StepRecord(step, key, 0, 0, 0.0, False, (), (f"request failed: {exc}",))
            text = None
        else:
            try:
                text, problems = within_limit(result.content, sampling.max_tokens), ()
            except AnswerError as exc:  # unreadable: no step reads it, none passes it on
                text, problems = None, (str(exc),)
            record = StepRecord(step, key, 1, int(result.cached), result.latency_s, text is not None,
                                (result.request_hash,), problems)
            counts["requests"] += 1
            counts["cached"] += int(result.cached)
        counts["failed"] += int(not record.ok)
        self.records[key] = record
        if self.on_step is not None:
            self.on_step(record)
        return Answer(text, record)

    def latency(self) -> dict[str, float]:
        return {k: r.latency_s for k, r in self.records.items()}

    def stats(self) -> dict[str, dict[str, int]]:
        return {step: dict(c) for step, c in sorted(self.counts.items())}


@dataclass(frozen=True)
class ScenarioAnswer:
    """A model's answer for one scenario: a surface per answered object and the step keys used."""

    scenario_id: str
    surfaces: dict[str, str]  # instance_id -> surface_id (objects without an answer left out)
    keys: tuple[str, ...]
    n_objects: int

    @property
    def unanswered(self) -> int:
        return self.n_objects - len(self.surfaces)


@dataclass
class CodeFormRun:
    """A code-form model on a set of scenarios."""

    answers: dict[str, ScenarioAnswer]
    t_full: dict[str, float]  # scenario_id -> every step it needs, in full
    t_amortised: dict[str, float]  # scenario_id -> shared steps split among their users
    wall_s: float
    stats: dict[str, dict[str, int]]
    info: dict[str, object] = field(default_factory=dict)

    @property
    def rows(self) -> list[tuple[str, str, str]]:
        return [(sid, iid, surface) for sid, a in self.answers.items() for iid, surface in a.surfaces.items()]

    @property
    def unanswered(self) -> int:
        return sum(a.unanswered for a in self.answers.values())


async def run_scenarios(steps: TextSteps, scenarios: Sequence[Scenario],
                        one: Callable[[Scenario], Awaitable[ScenarioAnswer]], concurrency: int) -> CodeFormRun:
    """`one(scenario)` for every scenario, at most `concurrency` at once, with the times of the
    steps each used."""
    loop = asyncio.get_running_loop()
    start = loop.time()
    gate = asyncio.Semaphore(max(1, concurrency))

    async def gated(s: Scenario) -> ScenarioAnswer:
        async with gate:
            return await one(s)

    answers = {a.scenario_id: a for a in await asyncio.gather(*(gated(s) for s in scenarios))}
    wall = loop.time() - start
    usage: Mapping[str, Sequence[str]] = {sid: a.keys for sid, a in answers.items()}
    latency = steps.latency()
    return CodeFormRun(answers, standalone(usage, latency), attribute(usage, latency), wall, steps.stats())


__all__ = ["Answer", "CodeFormRun", "ScenarioAnswer", "TextSteps", "content_key", "run_scenarios"]
