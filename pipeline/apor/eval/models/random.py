"""`random`: the floor of Table III. Every actionable object gets a surface drawn uniformly from
the scenario's S+ (UNPLACED included), from a generator derived from (seed, scenario), so a
scenario's answer depends on nothing else."""

from __future__ import annotations

from typing import ClassVar

from apor.eval.models.base import ScenarioModel
from apor.models import Scenario
from apor.seeding import derive_rng


class RandomModel(ScenarioModel):
    name: ClassVar[str] = "random"
    label: ClassVar[str] = "Random"
    description: ClassVar[str] = "uniform over S+ (UNPLACED included), per object; a floor for Table III"

    def answer(self, scenario: Scenario, seed: int) -> list[tuple[str, str]]:
        rng = derive_rng(seed, scenario.scenario_id, "random-baseline")
        return [(a.instance_id, rng.choice(scenario.surfaces)) for a in scenario.actionable]
