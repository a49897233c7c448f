"""`majority`: the history's habit. An object goes where it went most often in the scenario's
history (its object id over every demonstration); an object the history never shows goes to
the user's most frequent outcome in that environment (any object's surface, UNPLACED included).
Ties go to the first surface of S+; an empty history abstains (UNPLACED). No seed, no training."""

from __future__ import annotations

from collections import Counter
from typing import ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from apor.eval.models.base import ScenarioModel
from apor.models import UNPLACED, Scenario


class MajorityModel(ScenarioModel):
    name: ClassVar[str] = "majority"
    label: ClassVar[str] = "Majority"
    seeded: ClassVar[bool] = False
    description: ClassVar[str] = "an object's most frequent surface in the history, else the user's most frequent outcome there"

    def answer(self, scenario: Scenario, seed: int) -> list[tuple[str, str]]:
        return majority_answers(scenario)

    def answer_table(self, table: pa.Table, seed: int) -> tuple[pa.Array, pa.Array, pa.Array]:
        return majority_table(table)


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


def majority_table(table: pa.Table) -> tuple[pa.Array, pa.Array, pa.Array]:
    """`majority_answers` of every scenario of `table` (rows of dataset.read_scenario_tables,
    checked by dataset.check_scenario_table), column by column: (scenario_id, instance_id,
    surface_id) arrays, scenario by scenario in actionable order. Ids are numbered (a history
    holds about a hundred placements, so no Python object is made per placement); an object's
    choice is the first of its (row, object) group sorted by (-count, rank in S+, surface id)."""
    history = table["history"].combine_chunks()
    demonstrations = history.flatten()
    placements = demonstrations.flatten()
    plus = table["surfaces"].combine_chunks()
    actionable = table["actionable"].combine_chunks()
    act = actionable.flatten()
    act_rows = _rows_of(actionable)
    place_rows = _rows_of(history)[_rows_of(demonstrations)]
    plus_rows = _rows_of(plus)

    surfaces = pa.concat_arrays([pa.array([UNPLACED], pa.string()), plus.flatten(),
                                 pc.struct_field(placements, "surface_id")]).dictionary_encode()
    surface_codes = surfaces.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    plus_codes, place_surfaces = surface_codes[1:1 + len(plus_rows)], surface_codes[1 + len(plus_rows):]
    objects = pa.concat_arrays([pc.struct_field(act, "object_id"), pc.struct_field(placements, "object_id")]).dictionary_encode()
    object_codes = objects.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    act_objects, place_objects = object_codes[:len(act_rows)], object_codes[len(act_rows):]
    n_surfaces, n_objects = len(surfaces.dictionary), len(objects.dictionary)
    by_id = pc.rank(surfaces.dictionary, "ascending").to_numpy() - 1  # the surface id's place in sort order

    # rank in S+ as `{s: i for i, s in enumerate(surfaces)}` gives it (a repeated surface: its
    # last place); a surface outside S+ ranks after every one of it (the number of distinct ones).
    plus_keys = plus_rows * n_surfaces + plus_codes
    order = np.lexsort((np.arange(len(plus_keys)), plus_keys))
    sorted_keys = plus_keys[order]
    last = np.r_[sorted_keys[1:] != sorted_keys[:-1], True] if len(sorted_keys) else np.zeros(0, bool)
    rank_keys = sorted_keys[last]
    rank_values = (np.arange(len(plus_keys)) - np.repeat(_starts(plus), np.diff(plus.offsets.to_numpy())))[order][last]
    distinct = np.bincount(rank_keys // n_surfaces, minlength=table.num_rows)

    def rank(rows: np.ndarray, codes: np.ndarray) -> np.ndarray:
        return _looked_up(rank_keys, rank_values, rows * n_surfaces + codes, distinct[rows])

    def chosen(groups: np.ndarray, codes: np.ndarray, counts: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(each group, its surface code): the most frequent, then the first of S+, then the smallest id."""
        order = np.lexsort((by_id[codes], rank(rows, codes), -counts, groups))
        first = np.r_[True, groups[order][1:] != groups[order][:-1]] if len(order) else np.zeros(0, bool)
        return groups[order][first], codes[order][first]

    triples, counts = np.unique((place_rows * n_objects + place_objects) * n_surfaces + place_surfaces, return_counts=True)
    pairs, codes = triples // n_surfaces, triples % n_surfaces
    object_groups, object_choice = chosen(pairs, codes, counts, pairs // n_objects)
    row_surface, per_row = np.unique((pairs // n_objects) * n_surfaces + codes, return_inverse=True)
    row_groups, row_choice = chosen(row_surface // n_surfaces, row_surface % n_surfaces,
                                    np.bincount(per_row, weights=counts).astype(np.int64), row_surface // n_surfaces)
    fallback = np.zeros(table.num_rows, dtype=np.int64)  # code 0: UNPLACED, for an empty history
    fallback[row_groups] = row_choice
    answer = _looked_up(object_groups, object_choice, act_rows * n_objects + act_objects, fallback[act_rows])
    return (table["scenario_id"].combine_chunks().take(pa.array(act_rows)), pc.struct_field(act, "instance_id"),
            surfaces.dictionary.take(pa.array(answer)))


def _rows_of(lists: pa.ListArray) -> np.ndarray:
    """The row of `lists` each flattened value belongs to."""
    return np.repeat(np.arange(len(lists)), np.diff(lists.offsets.to_numpy()))


def _starts(lists: pa.ListArray) -> np.ndarray:
    """Each row's first flattened value's place (the offsets, from 0)."""
    offsets = lists.offsets.to_numpy()
    return (offsets - offsets[0])[:-1]


def _looked_up(keys: np.ndarray, values: np.ndarray, wanted: np.ndarray, otherwise: np.ndarray) -> np.ndarray:
    """For each of `wanted`: the value of its key in the sorted, distinct `keys`, else `otherwise`'s."""
    if not len(keys):
        return otherwise
    at = np.minimum(np.searchsorted(keys, wanted), len(keys) - 1)
    return np.where(keys[at] == wanted, values[at], otherwise)
