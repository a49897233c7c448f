"""Stage 3: arrangements from the LLM, validated, re-prompted and restarted when they fail.

One task = one arrangement: build the prompt (profile, persona, furniture, up to three previous
arrangements of the same environment, the objects), ask for the keyed enum schema, check the
answer, and on failure re-prompt with the errors (the bad answer as the assistant turn, what was
wrong as the user turn) up to `max_repairs` times, then restart from scratch with a new seed up
to `max_restarts` times. Arrangements of one environment are generated in order (each one sees
the previous ones); environments run concurrently. Every request goes through the LLM client's
response cache, so an interrupted run resumes and a rerun makes no request at all.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

from apor.checks.arrangement import SoftCheck, answer_schema, check_answer, signature_misses
from apor.config import RunConfig
from apor.errors import AporError
from apor.inputs import Catalog
from apor.llm.client import ChatRequest, ChatResult, LLMClient
from apor.llm.conversation import Outcome, Verdict, converse, user_turn
from apor.llm.prompts import PromptLibrary
from apor.models import (
    UNPLACED,
    Arrangement,
    Environment,
    GenerationFailure,
    ObjectInstance,
    Placement,
    Profile,
    Provenance,
    Surface,
    User,
    display_model,
)
from apor.seeding import derive_seed
from apor.stages.environments import pool_for


@dataclass(frozen=True)
class Timing:
    """Per-arrangement wall-clock facts: logged apart from the data, which must be reproducible."""

    arrangement_id: str
    latency_s: float
    requests_cached: int
    requests_total: int


@dataclass
class GenerationResult:
    arrangements: list[Arrangement] = field(default_factory=list)
    failures: list[GenerationFailure] = field(default_factory=list)
    timings: list[Timing] = field(default_factory=list)
    requested_model: str | None = None  # the model every request named (None: nothing was asked)


@dataclass(frozen=True)
class EnvironmentTask:
    environment: Environment
    user: User
    profile: Profile


class ArrangementGenerator:
    """Everything one run's generation needs, shared by all environments."""

    def __init__(self, config: RunConfig, catalog: Catalog, client: LLMClient):
        self.config = config
        self.catalog = catalog
        self.client = client
        self.prompts = PromptLibrary(config.path("prompts"))
        self.objects = {o.object_id: o for o in catalog.objects}
        self.surfaces: dict[str, Surface] = {
            f"{p.furniture_id}.{s.name}": s for p in catalog.furniture for s in p.surfaces
        }

    def pool(self, arrangement_id: str, room: str) -> list[ObjectInstance]:
        g = self.config.generation
        return pool_for(
            arrangement_id,
            room,
            self.catalog.objects,
            self.config.seed,
            max_objects=g.max_objects,
            room_relevant_fraction=g.room_relevant_fraction,
            max_instances=g.max_instances_per_object,
            duplicate_probability=g.duplicate_probability,
        )

    def prompt(self, task: EnvironmentTask, pool: Sequence[ObjectInstance], history: Sequence[Arrangement]) -> str:
        env = task.environment
        pieces = self.catalog.piece_by_id
        return self.prompts.render(
            "arrangement.md.j2",
            profile=task.profile,
            user=task.user,
            room=env.room,
            furniture=[pieces[f] for f in env.furniture_ids],
            history=[_by_surface(a) for a in history[-self.config.generation.history_in_prompt :]]
            if self.config.generation.history_in_prompt
            else [],
            objects=[
                {"instance_id": x.instance_id, **self.objects[x.object_id].model_dump(include={"name", "category", "color"})}
                for x in pool
            ],
            rationale=self.config.llm.rationale,
        )

    def soft_check(self, task: EnvironmentTask, room_surfaces: dict[str, Surface]) -> SoftCheck | None:
        """The profile's signatures as answer checks under `profile_checks: reprompt`; None under
        `report` (the paper: structure only, signatures measured afterwards)."""
        if self.config.generation.profile_checks != "reprompt":
            return None
        return partial(
            signature_misses,
            room=task.environment.room,
            surfaces=room_surfaces,
            objects=self.objects,
            signatures=task.profile.signatures,
        )

    async def arrangement(
        self, task: EnvironmentTask, index: int, history: Sequence[Arrangement]
    ) -> tuple[Arrangement | GenerationFailure, Timing]:
        env = task.environment
        arrangement_id = f"{env.env_id}-a{index}"
        pool = self.pool(arrangement_id, env.room)
        asked = _ArrangementTask(self, task, arrangement_id, pool, self.prompt(task, pool, history))
        outcome = await converse(self.client, asked)
        timing = Timing(arrangement_id, latency_s=outcome.latency_s, requests_cached=outcome.cached,
                        requests_total=len(outcome.results))
        if outcome.ok:
            return self._arrangement(task, arrangement_id, index, pool, outcome), timing
        failure = GenerationFailure(
            arrangement_id=arrangement_id,
            env_id=env.env_id,
            user_id=env.user_id,
            profile_id=env.profile_id,
            room=env.room,
            index=index,
            attempts=outcome.attempts,
            reasons=outcome.reasons,
        )
        return failure, timing

    def _arrangement(
        self,
        task: EnvironmentTask,
        arrangement_id: str,
        index: int,
        pool: Sequence[ObjectInstance],
        outcome: Outcome[tuple[dict[str, str], list[str]]],
    ) -> Arrangement:
        """The arrangement of the kept answer; token usage counts every answer it took."""
        env, kept, results = task.environment, outcome.kept, outcome.results
        placements, flags = outcome.value
        return Arrangement(
            arrangement_id=arrangement_id,
            env_id=env.env_id,
            user_id=env.user_id,
            profile_id=env.profile_id,
            room=env.room,
            index=index,
            placements=[
                Placement(instance_id=x.instance_id, object_id=x.object_id, surface_id=placements[x.instance_id])
                for x in pool
            ],
            provenance=Provenance(
                model=display_model(kept.answered_by),
                dialect=kept.dialect,
                request_hash=kept.request_hash,
                attempts=outcome.attempts,
                flags=flags,
                prompt_tokens=sum(r.prompt_tokens for r in results),
                completion_tokens=sum(r.completion_tokens for r in results),
            ),
        )

    async def environment(self, task: EnvironmentTask, on_done: Callable[[Arrangement | GenerationFailure, Timing], None]):
        """The environment's arrangements in order; a failed one is skipped in later histories.
        `on_done(outcome, timing)` after each (the progress bar: timing says whether the cache answered)."""
        history: list[Arrangement] = []
        outcomes = []
        for index in range(self.config.generation.arrangements_per_env):
            outcome, timing = await self.arrangement(task, index, history)
            if isinstance(outcome, Arrangement):
                history.append(outcome)
            outcomes.append((outcome, timing))
            on_done(outcome, timing)
        return outcomes


class _ArrangementTask:
    """One arrangement as a conversation: hard problems re-prompt and restart; an answer with
    soft misses only is usable (kept, flagged, when the re-prompts do not fix it)."""

    def __init__(
        self, generator: ArrangementGenerator, task: EnvironmentTask, arrangement_id: str,
        pool: Sequence[ObjectInstance], prompt: str,
    ):
        env, llm, g = task.environment, generator.config.llm, generator.config.generation
        self.generator, self.arrangement_id, self.pool, self.prompt = generator, arrangement_id, pool, prompt
        self.max_repairs, self.max_restarts = g.max_repairs, g.max_restarts
        self.schema = answer_schema(pool, env.surface_ids, llm.rationale_max_chars if llm.rationale else None)
        self.room_surfaces = {s: generator.surfaces[s] for s in env.surface_ids}
        self.soft_check = generator.soft_check(task, self.room_surfaces)

    def opening(self, restart: int) -> list[dict]:
        return user_turn(self.prompt)

    def request(self, messages: list[dict], restart: int, repair: int) -> ChatRequest:
        config = self.generator.config
        seed = derive_seed(config.seed, self.arrangement_id, "llm", restart, repair) % (2**31)
        return ChatRequest.from_settings(config.llm, messages, self.schema, seed, purpose="arrangement")

    def check(self, result: ChatResult) -> Verdict[tuple[dict[str, str], list[str]]]:
        verdict = check_answer(
            result.content, result.truncated, self.pool, self.room_surfaces, self.schema, self.soft_check,
            max_tokens=result.max_tokens,
        )
        if verdict.ok:
            return Verdict.accept((verdict.placements, []))
        return Verdict.reject(verdict.feedback(), None if verdict.hard else (verdict.placements, verdict.soft))

    def repair_turn(self, verdict: Verdict) -> str:
        return self.generator.prompts.render("repair.md.j2", problems=verdict.problems)


def _first_leaf(group: BaseExceptionGroup) -> BaseException:
    error: BaseException = group
    while isinstance(error, BaseExceptionGroup):
        error = error.exceptions[0]
    return error


def _by_surface(arrangement: Arrangement) -> list[tuple[str, list[str]]]:
    """A past arrangement as (surface, objects) lines, UNPLACED last, for the prompt."""
    groups: dict[str, list[str]] = {}
    for p in arrangement.placements:
        groups.setdefault(p.surface_id, []).append(p.instance_id)
    return sorted(groups.items(), key=lambda kv: (kv[0] == UNPLACED, kv[0]))


async def generate_arrangements(
    generator: ArrangementGenerator,
    tasks: Sequence[EnvironmentTask],
    on_done: Callable[[Arrangement | GenerationFailure, Timing], None] = lambda outcome, timing: None,
) -> GenerationResult:
    """All environments, as many at once as the endpoint may serve requests in flight (the
    embedded server one per instance; a remote URL `llm.concurrency`, or `llm.max_concurrency`
    when its limit adapts); outputs sorted by id, so order never matters."""
    gate = asyncio.Semaphore(generator.client.capacity)

    async def one(task: EnvironmentTask):
        async with gate:
            return await generator.environment(task, on_done)

    result = GenerationResult()
    try:
        async with asyncio.TaskGroup() as group:
            running = [group.create_task(one(t)) for t in tasks]
    except BaseExceptionGroup as group:
        # The TaskGroup wraps the error that stopped it; surface an expected one (EndpointDown)
        # as itself, so the CLI prints its message instead of a traceback.
        expected = group.subgroup(lambda e: isinstance(e, AporError))
        if expected is not None:
            raise _first_leaf(expected) from None
        raise
    # Read only now: a remote endpoint without settings.model learns its model on start (GET
    # /v1/models, asked even when every answer is cached, the model being part of the cache key).
    result.requested_model = generator.client.endpoint.model
    for job in running:
        for outcome, timing in job.result():
            (result.arrangements if isinstance(outcome, Arrangement) else result.failures).append(outcome)
            result.timings.append(timing)
    result.arrangements.sort(key=lambda a: a.arrangement_id)
    result.failures.sort(key=lambda f: f.arrangement_id)
    return result
