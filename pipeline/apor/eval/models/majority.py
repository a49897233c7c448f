"""`majority`: the history's habit. An object goes where it went most often in the scenario's
history (its object id over every demonstration); an object the history never shows goes to
the user's most frequent outcome in that environment (any object's surface, UNPLACED included).
Ties go to the first surface of S+; an empty history abstains (UNPLACED). No seed, no training."""

from __future__ import annotations

from collections import Counter
from typing import ClassVar

from apor.eval.models.base import ScenarioModel
from apor.models import UNPLACED, Scenario


class MajorityModel(ScenarioModel):
    name: ClassVar[str] = "majority"
    label: ClassVar[str] = "Majority"
    seeded: ClassVar[bool] = False
    description: ClassVar[str] = "an object's most frequent surface in the history, else the user's most frequent outcome there"

    def answer(self, scenario: Scenario, seed: int) -> list[tuple[str, str]]:
        return majority_answers(scenario)


def majority_answers(scenario: Scenario) -> list[tuple[str, str]]:
    """(instance_id, surface_id) for every actionable object of `scenario`."""
    rank = {s: i for i, s in enumerate(scenario.surfaces)}
    per_object: dict[str, Counter[str]] = {}
    overall: Counter[str] = Counter()
    for demonstration in scenario.history:
        for p in demonstration:
            per_object.setdefault(p.object_id, Counter())[p.surface_id] += 1
            overall[p.surface_id] += 1

    def most_frequent(counts: Counter[str]) -> str:
        return min(counts, key=lambda s: (-counts[s], rank.get(s, len(rank)), s))

    fallback = most_frequent(overall) if overall else UNPLACED
    return [
        (a.instance_id, most_frequent(per_object[a.object_id]) if a.object_id in per_object else fallback)
        for a in scenario.actionable
    ]
