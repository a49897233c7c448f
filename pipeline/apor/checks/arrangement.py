"""Validation of one generated arrangement: hard checks, then the profile's soft constraints.

Hard problems (unparseable, not the schema, an instance missing or twice, an unknown surface, a
truncated answer) make an answer unusable. Soft misses (the profile's machine-checkable
constraints) are re-prompted a bounded number of times and then kept, flagged.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import jsonschema

from apor.llm.dialects import parse_json_answer

from apor.models import UNPLACED, ObjectInstance, ProfileConstraints, Surface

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
    constraints: ProfileConstraints,
    schema: dict,
) -> Verdict:
    if truncated:
        return Verdict(hard=["the answer was cut off (token limit); answer with the JSON object only"])
    try:
        data = parse_json_answer(content)  # the same leniency as the dialect probe (one code fence)
    except json.JSONDecodeError as exc:
        return Verdict(hard=[f"the answer is not valid JSON ({exc.msg} at position {exc.pos})"])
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
    return Verdict(placements=placements, soft=soft_misses(placements, surfaces, constraints))


def soft_misses(placements: Mapping[str, str], surfaces: Mapping[str, Surface], constraints: ProfileConstraints) -> list[str]:
    misses = []
    placed = {i: s for i, s in placements.items() if s != UNPLACED}
    if constraints.forbidden_levels:
        wrong = sorted(i for i, s in placed.items() if surfaces[s].level in constraints.forbidden_levels)
        if wrong:
            levels = "/".join(constraints.forbidden_levels)
            misses.append(f"this user never uses {levels} surfaces, but placed there: {', '.join(wrong)}")
    if constraints.forbidden_enclosed:
        wrong = sorted(i for i, s in placed.items() if surfaces[s].enclosed)
        if wrong:
            misses.append(f"this user never puts things behind doors or in drawers: {', '.join(wrong)}")
    if constraints.unplaced_ratio is not None and placements:
        ratio = 1 - len(placed) / len(placements)
        lo, hi = constraints.unplaced_ratio.min, constraints.unplaced_ratio.max
        if not lo <= ratio <= hi:
            misses.append(
                f"this user leaves between {lo:.0%} and {hi:.0%} of the objects UNPLACED, the answer left {ratio:.0%}"
            )
    return misses
