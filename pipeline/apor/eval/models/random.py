"""`random`: the floor of Table III. Every actionable object gets a surface drawn uniformly from
the scenario's S+ (UNPLACED included), from a generator derived from (seed, scenario), so a
scenario's answer depends on nothing else."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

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

    def answer_table(self, table: pa.Table, seed: int) -> tuple[pa.Array, pa.Array, pa.Array]:
        """`answer` for every scenario of `table`, from its ids, S+ and actionable count alone."""
        actionable = table["actionable"].combine_chunks()
        counts = np.diff(actionable.offsets.to_numpy())
        ids = table["scenario_id"].combine_chunks()
        drawn = [rng.choice(surfaces)
                 for sid, surfaces, k in zip(ids.to_pylist(), table["surfaces"].to_pylist(), counts.tolist())
                 for rng in (derive_rng(seed, sid, "random-baseline"),) for _ in range(k)]
        return (ids.take(pa.array(np.repeat(np.arange(len(ids)), counts))), pc.struct_field(actionable.flatten(), "instance_id"),
                pa.array(drawn, pa.string()))
