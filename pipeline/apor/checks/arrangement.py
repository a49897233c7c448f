"""Validation of one generated arrangement: hard checks, then (optionally) the profile's signatures.

Hard problems (unparseable, not the schema, an instance missing or twice, an unknown surface, a
truncated answer) make an answer unusable. Soft misses (with `generation.profile_checks: reprompt`,
the profile's signatures that one arrangement can show) are re-prompted a bounded number of times
and then kept, flagged. The paper checks structure only (`report`, the default): signatures are
then measured in the fidelity report, not enforced.

`arrangement_problems` is the one rule for an arrangement that does not fit its environment
(the validator lists every problem, the scenario stage refuses its inputs at the first).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import jsonschema

from apor.fidelity import ACROSS_ARRANGEMENTS, arrangement_figures, bound_text, judge
from apor.figures import ObjectLike
from apor.llm.answers import read_json
from apor.llm.errors import AnswerError
from apor.models import UNPLACED, Arrangement, Environment, ObjectInstance, ProfileSignatures, Surface

#: instance_id -> surface_id of a structurally valid answer -> what it misses (empty: nothing)
SoftCheck = Callable[[Mapping[str, str]], list[str]]

RATIONALE = "rationale"


def answer_schema(instances: Sequence[ObjectInstance], surface_ids: Sequence[str], rationale_chars: int | None = None) -> dict:
    """The keyed response schema: every instance a required property whose value is one of the
    environment's surfaces or UNPLACED. Under grammar decoding every answer is complete and
    structurally valid by construction; the model only decides."""
    choices = [*surface_ids, UNPLACED]
    properties: dict[str, dict] = {}
    if rationale_chars:
        properties[RATIONALE] = {"type": "string", "maxLength": rationale_chars}
    properties.update({x.instance_id: {"type": "string", "enum": choices} for x in instances})
    return {"type": "object", "properties": properties, "required": list(properties), "additionalProperties": False}


@dataclass(frozen=True)
class Verdict:
    placements: dict[str, str] = field(default_factory=dict)  # instance_id -> surface_id
    hard: list[str] = field(default_factory=list)
    soft: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.hard and not self.soft

    def feedback(self) -> str:
        """What the re-prompt tells the model was wrong."""
        return "; ".join(self.hard + self.soft)


def check_answer(
    content: str,
    truncated: bool,
    instances: Sequence[ObjectInstance],
    surfaces: Mapping[str, Surface],
    schema: dict,
    soft_check: SoftCheck | None = None,
    *,
    max_tokens: int,
) -> Verdict:
    """The verdict on one answer to a request of `max_tokens` tokens (which bound reading it)."""
    if truncated:
        return Verdict(hard=["the answer was cut off (token limit); answer with the JSON object only"])
    try:
        data = read_json(content, max_tokens)  # the same reader as the dialect probe (one code fence)
    except AnswerError as exc:
        return Verdict(hard=[str(exc)])
    if not isinstance(data, dict):
        return Verdict(hard=["the answer must be a JSON object mapping each object to a surface"])

    hard: list[str] = []
    expected = [x.instance_id for x in instances]
    if missing := [i for i in expected if i not in data]:
        hard.append(f"objects missing from the answer: {', '.join(missing)}")
    if extra := sorted(set(data) - set(expected) - {RATIONALE}):
        hard.append(f"unknown objects in the answer: {', '.join(extra)}")
    bad_surface = {i: v for i, v in data.items() if i in expected and (not isinstance(v, str) or (v != UNPLACED and v not in surfaces))}
    if bad_surface:
        hard.append("unknown surfaces: " + ", ".join(f"{i} -> {v!r}" for i, v in sorted(bad_surface.items())))
    if not hard:
        # The schema check catches whatever the explicit checks above do not name (e.g. rationale too long).
        # The schema is ours and known to be valid: skip jsonschema's meta-schema check, which
        # cost 25 ms per answer (bench/bench_generation.py overhead).
        error = next(jsonschema.Draft202012Validator(schema).iter_errors(data), None)
        if error is not None:
            hard.append(f"the answer does not follow the schema: {error.message}")
    if hard:
        return Verdict(hard=hard)

    placements = {i: data[i] for i in expected}
    return Verdict(placements=placements, soft=soft_check(placements) if soft_check else [])


def signature_misses(
    placements: Mapping[str, str],
    room: str,
    surfaces: Mapping[str, Surface],
    objects: Mapping[str, ObjectLike],
    signatures: ProfileSignatures,
) -> list[str]:
    """The profile's signatures this one answer misses: those with absolute bounds on a figure a
    single arrangement has (not consistency, not comparisons with other profiles)."""
    figures = arrangement_figures(placements.items(), room, surfaces, objects)
    misses = []
    for name, bound in signatures.declared():
        if name in ACROSS_ARRANGEMENTS or not bound.absolute:
            continue
        value = figures[name]
        if judge(value, bound) is False:
            what = ProfileSignatures.model_fields[name].description.rstrip(".").lower()
            misses.append(f"for this user the {what} is {bound_text(bound)}; this answer gives {value:.2f}")
    return misses


# ------------------------------------------------------------------ an arrangement in its environment


def arrangement_problems(arrangements: Iterable[Arrangement], envs: Mapping[str, Environment]) -> Iterator[tuple[str, str]]:
    """(arrangement_id, what is wrong) for each arrangement that does not fit its environment: an
    unknown one, another user/profile/room, a surface it lacks, an id or (env_id, index) twice. One
    rule: the validator lists every problem, the scenario stage refuses inputs at the first."""
    seen: set[object] = set()
    for a in arrangements:
        env = envs.get(a.env_id)
        if env is None:
            yield a.arrangement_id, f"unknown environment {a.env_id}"
            continue
        if (a.user_id, a.profile_id, a.room) != (env.user_id, env.profile_id, env.room):
            yield a.arrangement_id, f"user/profile/room differ from its environment {env.env_id}"
        real = set(env.surface_ids)
        for p in a.placements:
            if p.surface_id != UNPLACED and p.surface_id not in real:
                yield a.arrangement_id, f"{p.instance_id} is on {p.surface_id}, which is not in {env.env_id}"
        for key, what in (((a.env_id, a.index), f"index {a.index} of {a.env_id}"), (a.arrangement_id, "arrangement_id")):
            if key in seen:
                yield a.arrangement_id, f"{what} appears twice"
            seen.add(key)
