"""CSLM (ContextSortLM, PARSEC's LLM baseline) as three LLM tasks on the one client and cache.

    1. rules    one call per demonstration (a history arrangement): "what rules explain this
                arrangement?"  -> {"rules": [str, ...]}             (rule extraction)
    2. merge    one call per history: the demonstrations' rules -> one JSON summary of the
                user's preferences  -> {"summary": {"placement_rules": [...],
                "abstention_rules": [...]}}                         (the summary)
    3. place    one call per scenario: the summary, the room's surfaces, the partial scene and
                the objects to decide -> the keyed enum schema of arrangement generation
                (every object a required key, its value one of S+, UNPLACED included)

Each step samples as CSLMSettings says (`rules`, `summary`, `placement`): by default the paper's
temperature 0 / top-p 1 for rule extraction, 1 / 1 for the summary and placement, 2048 tokens.

Each task is a prompt template (prompts/cslm_summary.md.j2, cslm_merge.md.j2,
cslm_placement.md.j2), a response schema and a small parse/check; batching, retries and the
response cache live in the LLM client. A request is determined by its content only (the
seeds do not name a scenario or a target), so a demonstration that appears in the history of
several targets is one request whatever the order, and the cache dedupes it across runs; within
a run each rules/merge task is also memoised (concurrent users wait for the same task).

A failed answer (truncated, unreadable as JSON (llm/answers.py), not the schema, an object missing or unknown, a surface
outside S+) is re-prompted with what was wrong (the bad answer as the assistant turn) up to
`CSLMSettings.max_reprompts` times. Rules and summaries are read leniently where the schema
only bounds sizes (servers may ignore maxItems/maxLength): extra rules are dropped, long ones
clipped. When a step still fails:
- rules: the demonstration contributes no rule;
- merge: the summary is the demonstrations' rules, concatenated and de-duplicated (bounded);
- place: every object of the call has no prediction (None), which the scorer counts as wrong.
Every failure is counted in `CSLMStats`. A request the endpoint refuses or cannot answer
(RequestRejected, TransportError after its retries) fails its step the same way; EndpointDown
stops the run.

Time. Every step records the latencies of its requests (`ChatResult.latency_s`, the original
request's latency even when the answer comes from the cache, so runtime figures survive a
cached rerun). `attribute` charges a shared step equally to the scenarios that use it: a
demonstration's rules to every scenario whose history holds it, a history's merge to every
scenario of that target, a placement to its scenario. The shares of all scenarios add up to the
total LLM time, so t_CSLM (mean over scenarios) is the amortised cost of a scenario in this
evaluation. `standalone` is the other reading: the full cost of the steps a scenario needs, as
if it were evaluated alone (its five rules calls, its merge and its placement).
"""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from apor.checks.arrangement import answer_schema
from apor.config import LLMSettings
from apor.errors import AporError
from apor.eval.config import CSLMSettings, Sampling
from apor.llm.client import ChatRequest, ChatResult, LLMClient
from apor.llm.conversation import Verdict, converse, user_turn
from apor.llm.answers import read_json
from apor.llm.errors import AnswerError
from apor.llm.prompts import PromptLibrary
from apor.models import UNPLACED, ObjectInstance, Placement, Scenario
from apor.seeding import derive_seed

RULES, MERGE, PLACE = "cslm_rules", "cslm_merge", "cslm_place"  # client purposes (stats only)
STEPS: tuple[str, ...] = (RULES, MERGE, PLACE)
PROMPTS_DIR = Path(__file__).resolve().parents[3] / "prompts"


class CSLMError(AporError):
    """A scenario CSLM cannot be asked about (for example an object outside the scenario)."""


@dataclass(frozen=True)
class Summary:
    """The merged JSON summary of one user's preferences in one environment."""

    placement_rules: tuple[str, ...] = ()
    abstention_rules: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, list[str]]:
        return {"placement_rules": list(self.placement_rules), "abstention_rules": list(self.abstention_rules)}


@dataclass(frozen=True)
class StepRecord:
    """One logical LLM step (its first request and its re-prompts)."""

    step: str  # RULES | MERGE | PLACE
    key: str  # content key: what `attribute` charges
    requests: int
    cached: int  # requests answered without contacting the server
    latency_s: float  # summed over its requests
    ok: bool
    request_hashes: tuple[str, ...]
    problems: tuple[str, ...] = ()  # why each failed answer was refused


@dataclass(frozen=True)
class PlacementResult:
    """The answer of one placement call: a surface (or None when the call failed) per object."""

    scenario_id: str
    instance_ids: tuple[str, ...]
    predictions: dict[str, str | None]
    record: StepRecord | None  # None when no object was asked about (no call)

    @property
    def ok(self) -> bool:
        return self.record is None or self.record.ok


@dataclass(frozen=True)
class ScenarioPrediction:
    """CSLM on one scenario: every actionable object, and the steps the scenario used."""

    scenario_id: str
    summary: Summary
    placement: PlacementResult
    rules_keys: tuple[str, ...]
    merge_key: str

    @property
    def predictions(self) -> dict[str, str | None]:
        return self.placement.predictions

    def step_keys(self) -> tuple[str, ...]:
        place = (self.placement.record.key,) if self.placement.record else ()
        return (*self.rules_keys, self.merge_key, *place)


@dataclass
class CSLMStats:
    """Counters of the logical steps (memoised repeats are not steps)."""

    steps: Counter = field(default_factory=Counter)  # step -> steps run
    requests: Counter = field(default_factory=Counter)  # step -> requests (re-prompts included)
    cached: Counter = field(default_factory=Counter)  # step -> requests answered from the cache
    reprompts: Counter = field(default_factory=Counter)  # step -> re-prompts
    failed: Counter = field(default_factory=Counter)  # step -> steps that failed after their re-prompts
    failed_objects: int = 0  # objects without a prediction (failed placement calls)
    latency_s: float = 0.0  # summed over every request

    def add(self, record: StepRecord, n_objects: int = 0) -> None:
        self.steps[record.step] += 1
        self.requests[record.step] += record.requests
        self.cached[record.step] += record.cached
        self.reprompts[record.step] += max(0, record.requests - 1)
        self.latency_s += record.latency_s
        if not record.ok:
            self.failed[record.step] += 1
            self.failed_objects += n_objects

    def as_dict(self) -> dict[str, object]:
        return {
            "steps": {s: self.steps[s] for s in STEPS},
            "requests": {s: self.requests[s] for s in STEPS},
            "cached": {s: self.cached[s] for s in STEPS},
            "reprompts": {s: self.reprompts[s] for s in STEPS},
            "failed": {s: self.failed[s] for s in STEPS},
            "failed_objects": self.failed_objects,
            "latency_s": round(self.latency_s, 6),
        }


# ---------------------------------------------------------------- schemas and checks


def rules_schema(max_rules: int, rule_chars: int) -> dict:
    return {
        "type": "object",
        "properties": {
            "rules": {
                "type": "array",
                "items": {"type": "string", "minLength": 1, "maxLength": rule_chars},
                "minItems": 1,
                "maxItems": max_rules,
            }
        },
        "required": ["rules"],
        "additionalProperties": False,
    }


def summary_schema(max_items: int, rule_chars: int) -> dict:
    rules = {"type": "array", "items": {"type": "string", "minLength": 1, "maxLength": rule_chars}, "maxItems": max_items}
    return {
        "type": "object",
        "properties": {
            "summary": {
                "type": "object",
                "properties": {"placement_rules": rules, "abstention_rules": rules},
                "required": ["placement_rules", "abstention_rules"],
                "additionalProperties": False,
            }
        },
        "required": ["summary"],
        "additionalProperties": False,
    }


def _string_list(value: object, what: str, max_items: int, max_chars: int) -> list[str]:
    """Strings of a list, stripped, empty ones dropped, clipped to the bounds; ValueError if not a list of strings."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f'"{what}" must be a list of strings')
    out = [v.strip()[:max_chars].strip() for v in value]
    return [v for v in out if v][:max_items]


def parse_rules(data: object, max_rules: int, rule_chars: int) -> tuple[str, ...]:
    """{"rules": [...]} -> the rules (at least one). ValueError says what is wrong.

    >>> parse_rules({"rules": [" Mugs go on the shelf. ", ""]}, 6, 120)
    ('Mugs go on the shelf.',)
    """
    if not isinstance(data, dict) or "rules" not in data:
        raise ValueError('the answer must be a JSON object with a "rules" list')
    rules = _string_list(data["rules"], "rules", max_rules, rule_chars)
    if not rules:
        raise ValueError('"rules" holds no rule')
    return tuple(rules)


def parse_summary(data: object, max_items: int, rule_chars: int) -> Summary:
    """{"summary": {"placement_rules": [...], "abstention_rules": [...]}} -> Summary.

    >>> parse_summary({"summary": {"placement_rules": ["Books on shelves."], "abstention_rules": []}}, 10, 120)
    Summary(placement_rules=('Books on shelves.',), abstention_rules=())
    """
    inner = data.get("summary") if isinstance(data, dict) else None
    if not isinstance(inner, dict):
        raise ValueError('the answer must be a JSON object with a "summary" object')
    missing = [k for k in ("placement_rules", "abstention_rules") if k not in inner]
    if missing:
        raise ValueError(f'"summary" lacks {", ".join(missing)}')
    place = _string_list(inner["placement_rules"], "placement_rules", max_items, rule_chars)
    abstain = _string_list(inner["abstention_rules"], "abstention_rules", max_items, rule_chars)
    if not place and not abstain:
        raise ValueError('"summary" holds no rule')
    return Summary(tuple(place), tuple(abstain))


def parse_placement(data: object, instance_ids: Sequence[str], surfaces: Sequence[str]) -> dict[str, str]:
    """The keyed answer {instance_id: surface_id in S+} for exactly `instance_ids`; ValueError names the problems.

    >>> parse_placement({"mug": "shelf.top", "pen": "UNPLACED"}, ["mug", "pen"], ["shelf.top", "UNPLACED"])
    {'mug': 'shelf.top', 'pen': 'UNPLACED'}
    """
    if not isinstance(data, dict):
        raise ValueError("the answer must be a JSON object mapping each object id to a surface id")
    problems = []
    if missing := [i for i in instance_ids if i not in data]:
        problems.append(f"objects missing from the answer: {', '.join(missing)}")
    if extra := sorted(set(data) - set(instance_ids)):
        problems.append(f"unknown objects in the answer: {', '.join(extra)}")
    allowed = set(surfaces)
    bad = {i: v for i, v in data.items() if i in instance_ids and (not isinstance(v, str) or v not in allowed)}
    if bad:
        problems.append("not a surface id of this room or UNPLACED: " + ", ".join(f"{i} -> {v!r}" for i, v in sorted(bad.items())))
    if problems:
        raise ValueError("; ".join(problems))
    return {i: data[i] for i in instance_ids}


def concatenated_summary(rules: Iterable[Sequence[str]], max_items: int) -> Summary:
    """The fallback summary when the merge step fails: the demonstrations' rules, de-duplicated, in order."""
    seen: dict[str, None] = {}
    for group in rules:
        for r in group:
            seen.setdefault(r, None)
    return Summary(tuple(list(seen)[: 2 * max_items]), ())


# ---------------------------------------------------------------- time attribution


def attribute(usage: Mapping[str, Sequence[str]], latency: Mapping[str, float]) -> dict[str, float]:
    """Each step's latency split equally among the scenarios that use it.

    `usage[scenario_id]` lists the step keys a scenario used (a key at most once per scenario);
    `latency[key]` is the step's time. The shares add up to the time of the steps used.

    >>> attribute({"a": ["r1", "m", "pa"], "b": ["r1", "m", "pb"]}, {"r1": 4.0, "m": 2.0, "pa": 1.0, "pb": 3.0})
    {'a': 4.0, 'b': 6.0}
    """
    users = Counter(k for keys in usage.values() for k in set(keys))
    return {sid: sum(latency[k] / users[k] for k in set(keys)) for sid, keys in usage.items()}


def standalone(usage: Mapping[str, Sequence[str]], latency: Mapping[str, float]) -> dict[str, float]:
    """The full time of the steps each scenario uses, as if it were evaluated alone."""
    return {sid: sum(latency[k] for k in set(keys)) for sid, keys in usage.items()}


# ---------------------------------------------------------------- the task


def _content_key(*parts: object) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, ensure_ascii=False).encode()).hexdigest()


def _by_surface(placements: Iterable[Placement], label: Callable[[Placement], str]) -> list[tuple[str, list[str]]]:
    """Placements on real surfaces as (surface_id, [labels]), sorted by surface id (UNPLACED left out)."""
    groups: dict[str, list[str]] = {}
    for p in placements:
        if p.surface_id != UNPLACED:
            groups.setdefault(p.surface_id, []).append(label(p))
    return sorted(groups.items())


class CSLM:
    """CSLM over one LLM client. `predict(scenario)` runs all three steps (memoised across
    scenarios); `place_objects(scenario, summary, instance_ids)` is step 3 alone, for APOLLO.

    surface_info: optional surface_id -> short description ("top, mid, open"), from the
    dataset's catalog; object_info: optional object_id -> short description (its category).
    `on_step(record)` is called after every logical step (progress bars).
    """

    def __init__(
        self,
        client: LLMClient,
        settings: LLMSettings,
        cslm: CSLMSettings = CSLMSettings(),
        prompts: PromptLibrary | None = None,
        surface_info: Mapping[str, str] | None = None,
        object_info: Mapping[str, str] | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
    ):
        self.client = client
        self.settings = settings
        self.cslm = cslm
        self.prompts = prompts or PromptLibrary(PROMPTS_DIR)
        self.surface_info = dict(surface_info or {})
        self.object_info = dict(object_info or {})
        self.on_step = on_step
        self.stats = CSLMStats()
        self.records: dict[str, StepRecord] = {}  # key -> record of every step run
        self._rules: dict[str, asyncio.Task[tuple[str, ...]]] = {}
        self._summaries: dict[str, asyncio.Task[Summary]] = {}
        self._rules_schema = rules_schema(cslm.max_rules, cslm.rule_chars)
        self._summary_schema = summary_schema(cslm.summary_items, cslm.rule_chars)

    # ------------------------------------------------------------ prompts

    def _surfaces(self, scenario: Scenario) -> list[dict[str, str]]:
        return [{"id": s, "desc": self.surface_info.get(s, "")} for s in scenario.surfaces if s != UNPLACED]

    def rules_prompt(self, scenario: Scenario, index: int) -> str:
        demo = scenario.history[index]
        return self.prompts.render(
            "cslm_summary.md.j2",
            room=scenario.room,
            surfaces=self._surfaces(scenario),
            placed=_by_surface(demo, lambda p: p.object_id),
            unplaced=[p.object_id for p in demo if p.surface_id == UNPLACED],
            max_rules=self.cslm.max_rules,
            rule_chars=self.cslm.rule_chars,
        )

    def merge_prompt(self, scenario: Scenario, rules: Sequence[Sequence[str]]) -> str:
        return self.prompts.render(
            "cslm_merge.md.j2",
            room=scenario.room,
            surface_ids=[s for s in scenario.surfaces if s != UNPLACED],
            demonstrations=[list(r) for r in rules],
            max_items=self.cslm.summary_items,
            rule_chars=self.cslm.rule_chars,
        )

    def placement_prompt(self, scenario: Scenario, summary: Summary, instance_ids: Sequence[str]) -> str:
        objects = {a.instance_id: a.object_id for a in scenario.actionable}
        return self.prompts.render(
            "cslm_placement.md.j2",
            room=scenario.room,
            summary=summary.to_dict(),
            surfaces=self._surfaces(scenario),
            scene=_by_surface(scenario.partial, lambda p: p.instance_id),
            objects=[{"id": i, "desc": self.object_info.get(objects[i], "")} for i in instance_ids],
        )

    def rules_keys(self, scenario: Scenario) -> tuple[str, ...]:
        """The content key of each demonstration of the scenario's history (its rules prompt)."""
        return tuple(_content_key(RULES, self.rules_prompt(scenario, i)) for i in range(len(scenario.history)))

    def merge_key(self, rules_keys: Sequence[str]) -> str:
        return _content_key(MERGE, list(rules_keys))

    def plan(self, scenarios: Iterable[Scenario]) -> dict[str, int]:
        """How many logical steps `predict` will run on these scenarios (progress totals)."""
        rules: set[str] = set()
        merges: set[str] = set()
        n = 0
        for s in scenarios:
            keys = self.rules_keys(s)
            rules.update(keys)
            merges.add(self.merge_key(keys))
            n += 1
        return {RULES: len(rules), MERGE: len(merges), PLACE: n}

    # ------------------------------------------------------------ the steps

    async def _ask(
        self,
        step: str,
        key: str,
        prompt: str,
        schema: dict,
        read: Callable[[object], object],
        expected: str,
        sampling: Sampling,
    ) -> tuple[object | None, StepRecord]:
        """One step: ask, read, re-prompt with the problems up to max_reprompts times."""
        outcome = await converse(self.client, _Step(self, step, prompt, schema, read, expected, sampling))
        record = StepRecord(
            step, key, len(outcome.results), outcome.cached, outcome.latency_s, outcome.ok,
            outcome.request_hashes, tuple(outcome.reasons),
        )
        self.records[key] = record
        if self.on_step is not None:
            self.on_step(record)
        return outcome.value, record

    async def _rules_of(self, key: str, prompt: str) -> tuple[str, ...]:
        c = self.cslm
        value, record = await self._ask(
            RULES, key, prompt, self._rules_schema, lambda d: parse_rules(d, c.max_rules, c.rule_chars),
            'the JSON object {"rules": [...]} holding short strings', c.rules,
        )
        self.stats.add(record)
        return value if value is not None else ()  # type: ignore[return-value]

    async def _summary_of(self, key: str, scenario: Scenario, rules_keys: Sequence[str]) -> Summary:
        rules = await asyncio.gather(*(
            self._memo(self._rules, k, lambda k=k, i=i: self._rules_of(k, self.rules_prompt(scenario, i)))
            for i, k in enumerate(rules_keys)
        ))
        c = self.cslm
        if not any(rules):  # nothing to merge: no request
            record = StepRecord(MERGE, key, 0, 0, 0.0, False, (), ("no demonstration gave a rule",))
            self.records[key] = record
            self.stats.add(record)
            if self.on_step is not None:
                self.on_step(record)
            return Summary()
        value, record = await self._ask(
            MERGE, key, self.merge_prompt(scenario, rules), self._summary_schema,
            lambda d: parse_summary(d, c.summary_items, c.rule_chars),
            'the JSON object {"summary": {"placement_rules": [...], "abstention_rules": [...]}}', c.summary,
        )
        self.stats.add(record)
        return value if value is not None else concatenated_summary(rules, c.summary_items)  # type: ignore[return-value]

    @staticmethod
    async def _memo(table: dict, key: str, start: Callable) -> object:
        task = table.get(key)
        if task is None:
            task = table[key] = asyncio.ensure_future(start())
        return await task

    async def summary(self, scenario: Scenario) -> Summary:
        """Steps 1 and 2 for the scenario's history (memoised: once per demonstration and per history)."""
        rules_keys = self.rules_keys(scenario)
        key = self.merge_key(rules_keys)
        return await self._memo(self._summaries, key, lambda: self._summary_of(key, scenario, rules_keys))  # type: ignore[return-value]

    async def place_objects(self, scenario: Scenario, summary: Summary, instance_ids: Sequence[str]) -> PlacementResult:
        """Step 3 for `instance_ids` (actionable objects of the scenario) in one call; a failed call
        predicts None for each of them."""
        ids = tuple(instance_ids)
        if not ids:
            return PlacementResult(scenario.scenario_id, ids, {}, None)
        objects = {a.instance_id: a.object_id for a in scenario.actionable}
        unknown = [i for i in ids if i not in objects]
        if unknown or len(set(ids)) != len(ids):
            raise CSLMError(f"scenario {scenario.scenario_id}: not actionable objects (or repeated): {unknown or ids}")
        real = [s for s in scenario.surfaces if s != UNPLACED]
        schema = answer_schema([ObjectInstance(instance_id=i, object_id=objects[i]) for i in ids], real)
        prompt = self.placement_prompt(scenario, summary, ids)
        value, record = await self._ask(
            PLACE, _content_key(PLACE, prompt, ids), prompt, schema,
            lambda d: parse_placement(d, ids, [*real, UNPLACED]),
            "the complete JSON object: every object id above as a key, each value a surface id from the list or UNPLACED",
            self.cslm.placement,
        )
        self.stats.add(record, len(ids))
        predictions: dict[str, str | None] = dict(value) if value is not None else dict.fromkeys(ids)  # type: ignore[arg-type]
        return PlacementResult(scenario.scenario_id, ids, predictions, record)

    async def predict(self, scenario: Scenario) -> ScenarioPrediction:
        """CSLM on one scenario: summary of its history, then every actionable object in one call."""
        rules_keys = self.rules_keys(scenario)
        summary = await self.summary(scenario)
        placement = await self.place_objects(scenario, summary, [a.instance_id for a in scenario.actionable])
        return ScenarioPrediction(scenario.scenario_id, summary, placement, rules_keys, self.merge_key(rules_keys))

    def scenarios_at_once(self) -> int:
        """Scenarios in progress together by default: the run's llm.concurrency, at least the
        endpoint's capacity (CSLM and APOLLO alike)."""
        return max(self.settings.concurrency or 1, self.client.capacity)

    def latency(self) -> dict[str, float]:
        """key -> latency of every step run so far."""
        return {k: r.latency_s for k, r in self.records.items()}


class _Step:
    """One CSLM step as a conversation: re-prompted, never restarted (its seeds name the step
    and the attempt only, so a request is determined by its content)."""

    max_restarts = 0

    def __init__(
        self, cslm: CSLM, step: str, prompt: str, schema: dict, read: Callable[[object], object], expected: str,
        sampling: Sampling,
    ):
        self.cslm, self.step, self.prompt, self.schema, self.read, self.expected = cslm, step, prompt, schema, read, expected
        self.sampling = sampling
        self.max_repairs = cslm.cslm.max_reprompts

    def opening(self, restart: int) -> list[dict]:
        return user_turn(self.prompt)

    def request(self, messages: list[dict], restart: int, repair: int) -> ChatRequest:
        return ChatRequest.from_settings(
            self.cslm.settings,
            messages,
            self.schema,
            derive_seed(self.cslm.cslm.seed, self.step, repair) % (2**31),
            purpose=self.step,
            temperature=self.sampling.temperature,
            top_p=self.sampling.top_p,
            max_tokens=self.sampling.max_tokens,
        )

    def check(self, result: ChatResult) -> Verdict[object]:
        try:
            if result.truncated:
                raise ValueError("the answer was cut off (token limit); answer with a shorter JSON object")
            # raw_controls: llama.cpp's JSON grammar lets a model write a bare newline in a string.
            return Verdict.accept(self.read(read_json(result.content, result.max_tokens, raw_controls=True)))
        except (AnswerError, ValueError) as exc:
            return Verdict.reject(str(exc))

    def repair_turn(self, verdict: Verdict) -> str:
        return self.cslm.prompts.render("cslm_repair.md.j2", problems=verdict.problems, expected=self.expected)


@dataclass
class CSLMRun:
    """CSLM on a set of scenarios: predictions, per-scenario times, counters."""

    predictions: dict[str, ScenarioPrediction]  # scenario_id ->
    t_amortised: dict[str, float]  # scenario_id -> seconds (shared steps split among users)
    t_standalone: dict[str, float]  # scenario_id -> seconds (every step it needs, in full)
    wall_s: float
    stats: dict[str, object]

    @property
    def failed_scenarios(self) -> list[str]:
        return sorted(sid for sid, p in self.predictions.items() if not p.placement.ok)


async def run_cslm(cslm: CSLM, scenarios: Sequence[Scenario], concurrency: int | None = None) -> CSLMRun:
    """`cslm.predict` on every scenario, at most `concurrency` scenarios at once (default:
    `cslm.scenarios_at_once()`)."""
    loop = asyncio.get_running_loop()
    start = loop.time()
    gate = asyncio.Semaphore(concurrency or cslm.scenarios_at_once())

    async def one(s: Scenario) -> ScenarioPrediction:
        async with gate:
            return await cslm.predict(s)

    results = await asyncio.gather(*(one(s) for s in scenarios))
    wall = loop.time() - start
    predictions = {p.scenario_id: p for p in results}
    usage = {sid: p.step_keys() for sid, p in predictions.items()}
    latency = cslm.latency()
    return CSLMRun(predictions, attribute(usage, latency), standalone(usage, latency), wall, cslm.stats.as_dict())


__all__ = [
    "CSLM",
    "MERGE",
    "PLACE",
    "RULES",
    "CSLMError",
    "CSLMRun",
    "CSLMSettings",
    "CSLMStats",
    "PlacementResult",
    "ScenarioPrediction",
    "StepRecord",
    "Summary",
    "attribute",
    "concatenated_summary",
    "parse_placement",
    "parse_rules",
    "parse_summary",
    "rules_schema",
    "run_cslm",
    "standalone",
    "summary_schema",
]
