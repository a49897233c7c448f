"""Problem building: scenarios -> PEM's training problems.

Contract: `build_problems` groups scenario records (or a DataFrame of scenario rows) by
(variant, target arrangement), one PEMProblem per group in order of first appearance. A
problem holds S+ (UNPLACED included, in the scenario's order), a sorted vocabulary of canonical
object_ids (the history's and the scenarios' objects), the history as (vocab index, surface
index) pairs, and one PEMQuery per scenario: its partial scene as shown (corrupted placements
included) plus every actionable instance on UNPLACED. Scenarios of one target that disagree on
their history or surfaces, a surface outside S+, S+ without UNPLACED and a scenario without an
actionable object raise PEMError. Pure: no randomness, no training.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import pandas as pd

from apor.dataset import frame_records
from apor.eval.pem.config import PEMError
from apor.models import UNPLACED, Scenario

@dataclass(frozen=True)
class PEMQuery:
    """One scenario to predict: its scene as (vocab index, surface index) per instance (the
    actionable ones on UNPLACED) and the actionable instances."""

    scenario_id: str
    context: tuple[tuple[int, int], ...]
    instance_ids: tuple[str, ...]
    objects: tuple[int, ...]  # vocab index of each actionable instance


@dataclass(frozen=True)
class PEMProblem:
    """One (user, environment, target arrangement): its history and the scenarios to predict."""

    problem_id: str  # "<variant>/<target_arrangement_id>"
    surfaces: tuple[str, ...]  # S+, UNPLACED included, in the scenario's order
    vocab: tuple[str, ...]  # canonical object_ids, sorted
    in_history: tuple[bool, ...]  # per vocab entry: seen in the history (else its row only decays)
    history: tuple[tuple[tuple[int, int], ...], ...]  # per demonstration: (vocab index, surface index)
    queries: tuple[PEMQuery, ...]

    @property
    def unplaced(self) -> int:
        return self.surfaces.index(UNPLACED)


def as_scenarios(rows: Iterable[Scenario] | pd.DataFrame) -> list[Scenario]:
    """Scenario records from records or a DataFrame of scenario rows (pd.read_parquet of the files),
    the latter through the dataset's one row -> record conversion (dataset.frame_records)."""
    if isinstance(rows, pd.DataFrame):
        return frame_records(rows, Scenario)
    return list(rows)


def build_problems(scenarios: Iterable[Scenario] | pd.DataFrame) -> list[PEMProblem]:
    """One problem per (variant, target arrangement), in order of first appearance."""
    groups: dict[str, list[Scenario]] = defaultdict(list)
    for s in as_scenarios(scenarios):
        groups[f"{s.variant}/{s.target_arrangement_id}"].append(s)
    return [_problem(pid, group) for pid, group in groups.items()]


def _problem(problem_id: str, group: Sequence[Scenario]) -> PEMProblem:
    first = group[0]
    for s in group[1:]:
        if s.history_ids != first.history_ids or s.surfaces != first.surfaces or s.history != first.history:
            raise PEMError(f"{problem_id}: scenarios {first.scenario_id} and {s.scenario_id} share a target "
                           "but not their history or surfaces")
    surfaces = tuple(first.surfaces)
    if UNPLACED not in surfaces:
        raise PEMError(f"{problem_id}: surfaces (S+) lack {UNPLACED}")
    s_index = {s: i for i, s in enumerate(surfaces)}
    history_objects = {p.object_id for demo in first.history for p in demo}
    scenario_objects = {p.object_id for s in group for p in (*s.goal, *s.partial)}
    scenario_objects |= {a.object_id for s in group for a in s.actionable}
    vocab = tuple(sorted(history_objects | scenario_objects))
    v_index = {o: i for i, o in enumerate(vocab)}

    def surface(sid: str, where: str) -> int:
        if sid not in s_index:
            raise PEMError(f"{problem_id}: {where} uses surface {sid!r}, not in the scenario's surfaces")
        return s_index[sid]

    history = tuple(
        tuple((v_index[p.object_id], surface(p.surface_id, f"history {first.history_ids[i]}")) for p in demo)
        for i, demo in enumerate(first.history)
    )
    queries = []
    for s in group:
        if not s.actionable:
            raise PEMError(f"scenario {s.scenario_id}: no actionable object")
        context = [(v_index[p.object_id], surface(p.surface_id, f"scenario {s.scenario_id}")) for p in s.partial]
        context += [(v_index[a.object_id], s_index[UNPLACED]) for a in s.actionable]
        queries.append(PEMQuery(
            scenario_id=s.scenario_id,
            context=tuple(context),
            instance_ids=tuple(a.instance_id for a in s.actionable),
            objects=tuple(v_index[a.object_id] for a in s.actionable),
        ))
    return PEMProblem(
        problem_id=problem_id,
        surfaces=surfaces,
        vocab=vocab,
        in_history=tuple(o in history_objects for o in vocab),
        history=history,
        queries=tuple(queries),
    )

