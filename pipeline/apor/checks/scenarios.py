"""The scenario files' invariants (`apor validate`), checked a batch of rows at a time (issue 21).

A scenario file is the bulk of a dataset (37k rows at 10x paper scale, each holding the placements
of its whole history), so it is never held whole, nor as a Python object per row: its Arrow
schema is checked against the contract, then it is read in batches of `BATCH_ROWS` rows
(dataset.read_batches) and each batch is checked and dropped. Per batch, the `history` column
(most of the bytes) stays in Arrow and is compared with the history arrangements' placements in
one comparison (a batch that differs is then compared row by row, to name the rows); the other
columns become light tuples (dataset.light_scenario) checked row by row. What the checks across
scenarios need (pairing, completeness, the removal series, the other variant) is kept as a small
`_Seen` per scenario, so memory is a batch plus about 0.4 kB per scenario.

An independent oracle on purpose: the history, partial scene, actionable list, injected errors and
the feasible modes are derived again here from the arrangements (schema.feasible_modes gives the
vocabulary of modes, not the scenarios), never by calling stages/scenarios.py, so a fault in the
stage shows as a violation instead of being repeated by the check.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from sys import intern  # a mode or target id held by many scenarios: one string
from typing import NamedTuple

import pyarrow as pa

from apor.dataset import DatasetLayout, PlacementRow, ScenarioRow, light_scenario, read_batches, read_schema, schema_diff
from apor.errors import InputError
from apor.io import arrow_schema
from apor.models import UNPLACED, Environment, Scenario
from apor.schema import MODE_SHAPE, PAIRED_MODE, SPLITS, feasible_modes, removed_count, removed_mode, split_of

#: Scenario rows checked at a time: 2,048 rows of a 10x dataset are 16 MB in Arrow, 11 of them history.
BATCH_ROWS = 2_048

#: Where a light row's history would be: it stays in Arrow (`_history_mismatches` compares it).
_IN_ARROW = ()

#: (file, row, message) -> None: how a check reports a violation (the validator's `bad`).
Report = Callable[[Path, str | None, str], None]


class Target(NamedTuple):
    """One valid arrangement of a variant, as the scenario and reduction checks need it."""

    arrangement_id: str
    env_id: str
    index: int
    placements: tuple[PlacementRow, ...]  # (instance_id, object_id, surface_id), in goal order
    other_fields: dict  # every field but the placements and their counts (the reduction compares them)


class VariantArrangements:
    """The valid arrangements of one variant's file: light `Target`s by id (the last row of an id
    twice, as a dict keeps it), grouped by environment in index order, and the file's placements
    column in Arrow (what the scenarios' history is compared with; None when the file's schema is
    not the contract's, and the history is then compared as Python values)."""

    def __init__(self, placements: pa.ChunkedArray | None = None) -> None:
        self.placements = placements.combine_chunks() if placements is not None else None
        self.targets: dict[str, Target] = {}
        self._rows: dict[str, int] = {}  # arrangement_id -> row of the file
        self.by_env: dict[str, list[Target]] = defaultdict(list)

    def add(self, row: int, target: Target) -> None:
        """The valid record of row `row` of the file, as a Target."""
        self.targets[target.arrangement_id] = target
        self._rows[target.arrangement_id] = row

    def finish(self) -> VariantArrangements:
        """Once every row is in: the environments' groups, by index."""
        for target in self.targets.values():
            self.by_env[target.env_id].append(target)
        for group in self.by_env.values():
            group.sort(key=lambda t: t.index)
        return self

    def history_of(self, target: Target) -> list[Target]:
        """The other arrangements of the target's environment, by index: its history."""
        return [t for t in self.by_env.get(target.env_id, []) if t.arrangement_id != target.arrangement_id]

    def expected_history(self, histories: list[list[Target]], history_type: pa.DataType) -> pa.Array | None:
        """The placements of each history in `histories` as a `history_type` array (None when the
        arrangements file's placements are not of that item type, so cannot be compared in Arrow)."""
        if self.placements is None or self.placements.type != history_type.value_type:
            return None
        rows = [self._rows[t.arrangement_id] for history in histories for t in history]
        offsets = [0]
        for history in histories:
            offsets.append(offsets[-1] + len(history))
        inner = self.placements.take(pa.array(rows, pa.int64()))
        return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), inner, type=history_type)


class _Seen(NamedTuple):
    """What the checks across scenarios need of one checked scenario. Lists are kept as their
    hashes, compared within this one process: equal lists have equal hashes, and two different
    ones share a 64-bit hash with odds of about 2^-64, so a difference is missed with those odds."""

    path: Path
    mode: str
    target_arrangement_id: str
    has_actionable: bool
    in_scene: int  # hash of the partial scene's instance ids, as a set
    actionable: int  # hash of the actionable (instance_id, object_id) pairs, in order
    partial: int  # hash of the partial scene, in order (the other variant's must be the same)
    actionable_ids: frozenset[str]  # PARSEC's removal series only (empty under APOR's rule)


class ScenarioChecks:
    """Every scenario check of a dataset: `check_variant` for each variant, then `check_cross_variant`."""

    def __init__(self, layout: DatasetLayout, rule: str, envs: dict[str, Environment], report: Report):
        self.layout, self.rule, self.envs, self.bad = layout, rule, envs, report
        self.partials: dict[str, dict[str, tuple[Path, int]]] = {}  # variant -> scenario -> (file, hash)

    def batches(self, path: Path) -> Iterator[pa.Table] | None:
        """The file's rows a batch at a time, its schema checked first (None, with the violation,
        when it is missing, unreadable or not the contract's schema: it is then not checked further)."""
        if not path.exists():
            self.bad(path, None, "file is missing")
            return None
        try:
            schema = read_schema(path)
            diff = schema_diff(schema, arrow_schema(Scenario))
            if diff is not None:
                self.bad(path, None, diff)
                return None
            return read_batches(path, schema.names, BATCH_ROWS)
        except InputError as exc:
            self.bad(path, None, exc.message)
            return None

    def check_variant(self, variant: str, arrangements: VariantArrangements) -> None:
        lay = self.layout
        scenarios: dict[str, _Seen] = {}
        usable: set[str] = set()
        for split in SPLITS:
            path = lay.scenarios(variant, split)
            batches = self.batches(path)
            if batches is None:
                continue
            usable.add(split)
            try:
                for batch in batches:
                    self.check_batch(path, split, variant, batch, arrangements, scenarios)
            except InputError as exc:  # a page that cannot be decoded: the rest of the file is unread
                self.bad(path, None, exc.message)
                usable.discard(split)
        self.partials[variant] = {sid: (s.path, s.partial) for sid, s in scenarios.items()}
        self.check_pairs(scenarios)
        if self.rule == "parsec":
            self.check_removal_series(scenarios)
        self.check_completeness(variant, arrangements, scenarios, usable)

    def check_batch(self, path: Path, split: str, variant: str, batch: pa.Table,
                    arrangements: VariantArrangements, scenarios: dict[str, _Seen]) -> None:
        history = batch.column("history")
        rows = batch.drop_columns(["history"]).to_pylist()
        lights: list[ScenarioRow | ValueError] = []
        for row, null_history in zip(rows, history.is_null().to_pylist()):
            row["history"] = None if null_history else _IN_ARROW
            try:
                lights.append(light_scenario(row))
            except ValueError as exc:
                lights.append(exc)
        mismatched = self._history_mismatches(history, lights, arrangements)
        for i, (row, s) in enumerate(zip(rows, lights)):
            if isinstance(s, ValueError):
                self.bad(path, str(row.get("scenario_id") or f"row {i}"), f"invalid row: {s}")
                continue
            if s.scenario_id in scenarios:
                self.bad(path, s.scenario_id, "duplicate scenario_id in this variant")
                continue
            expected_split = split_of(s.mode, self.rule)
            if expected_split is None:
                self.bad(path, s.scenario_id, f"unknown mode {s.mode!r}")
            else:
                if expected_split != split:
                    self.bad(path, s.scenario_id, f"mode {s.mode} belongs to the {expected_split} split")
                self.check_scenario(path, s, variant, arrangements, history_matches=i not in mismatched)
            scenarios[s.scenario_id] = self._seen(path, s)

    def _seen(self, path: Path, s: ScenarioRow) -> _Seen:
        actionable_ids = frozenset(a.instance_id for a in s.actionable) if self.rule == "parsec" else frozenset()
        return _Seen(path, intern(s.mode), intern(s.target_arrangement_id), bool(s.actionable),
                     hash(frozenset(p.instance_id for p in s.partial)), hash(tuple(s.actionable)),
                     hash(tuple(s.partial)), actionable_ids)

    def _history_mismatches(self, history: pa.ChunkedArray, lights: list, arrangements: VariantArrangements) -> set[int]:
        """Rows of the batch whose history placements differ from their history arrangements',
        among those whose history_ids are right (check_scenario names the others)."""
        rows, histories = [], []
        for i, s in enumerate(lights):
            target = None if isinstance(s, ValueError) else arrangements.targets.get(s.target_arrangement_id)
            if target is None or target.env_id not in self.envs:
                continue
            others = arrangements.history_of(target)
            if s.history_ids == [t.arrangement_id for t in others]:
                rows.append(i)
                histories.append(others)
        if not rows:
            return set()
        have = history.take(pa.array(rows, pa.int64()))
        want = arrangements.expected_history(histories, history.type)
        if want is not None and have.equals(pa.chunked_array([want])):
            return set()  # the whole batch at once: the usual case
        # some row differs (or the types do): which, one row at a time as Python values, compared
        # with the records' placements as the check always did
        have = have.combine_chunks()
        return {i for j, (i, others) in enumerate(zip(rows, histories))
                if have[j].as_py() != [[p._asdict() for p in t.placements] for t in others]}

    def check_scenario(self, path: Path, s: ScenarioRow, variant: str, arrangements: VariantArrangements,
                       history_matches: bool) -> None:
        """One scenario against its target and environment (derived again from the arrangements:
        the module's docstring says why). `history_matches`: whether its history placements are its
        history arrangements' (compared in Arrow by the batch)."""
        sid = s.scenario_id
        bad = lambda message: self.bad(path, sid, message)  # noqa: E731
        if s.variant != variant:
            bad(f"variant column is {s.variant!r}, the file is {variant}")
        if sid != f"{s.target_arrangement_id}-{s.mode}":
            bad("scenario_id is not <target_arrangement_id>-<mode>")
        target = arrangements.targets.get(s.target_arrangement_id)
        if target is None:
            bad(f"target {s.target_arrangement_id} is not in arrangements/{variant}.parquet")
            return
        removed = removed_count(s.mode)  # PARSEC: n - m of the goal's n objects stay shown
        k, n_errors = MODE_SHAPE[s.mode] if removed is None else (len(target.placements) - removed, 0)
        if (s.k, s.n_errors) != (k, n_errors):
            bad(f"k={s.k}, n_errors={s.n_errors} but mode {s.mode} means k={k}, n_errors={n_errors}")
        env = self.envs.get(target.env_id)
        if env is None:
            return  # reported with the arrangement
        if (s.env_id, s.user_id, s.profile_id, s.room) != (env.env_id, env.user_id, env.profile_id, env.room):
            bad("env/user/profile/room differ from the target's environment")
        if (s.complexity, s.complexity_tercile) != (env.complexity, env.complexity_tercile):
            bad("complexity differs from the environment's")
        if s.surfaces != [*env.surface_ids, UNPLACED]:
            bad("surfaces are not the environment's surfaces followed by UNPLACED")
        if tuple(s.goal) != target.placements:  # PlacementRow tuples, field by field
            bad(f"goal differs from the placements of {target.arrangement_id} ({variant})")
        others = arrangements.history_of(target)
        if s.history_ids != [t.arrangement_id for t in others]:
            bad(f"history_ids {s.history_ids} are not the other arrangements of {env.env_id} by index")
        elif not history_matches:
            bad("history placements differ from the history arrangements")
        truth = {p.instance_id: p for p in target.placements}
        real = set(env.surface_ids)
        in_scene: dict[str, PlacementRow] = {}
        for p in s.partial:
            if p.instance_id in in_scene:
                bad(f"{p.instance_id} is twice in the partial scene")
            in_scene[p.instance_id] = p
            if p.surface_id not in real:
                bad(f"{p.instance_id} is in the partial scene on {p.surface_id}, not a real surface of {env.env_id}")
            goal = truth.get(p.instance_id)
            if goal is None:
                bad(f"{p.instance_id} is in the partial scene but not in the goal")
            elif goal.object_id != p.object_id:
                bad(f"{p.instance_id} has object_id {p.object_id} in the partial scene, {goal.object_id} in the goal")
        expected_actionable = [(p.instance_id, p.object_id) for p in target.placements if p.instance_id not in in_scene]
        actionable = [(a.instance_id, a.object_id) for a in s.actionable]
        actionable_ids = {a for a, _ in actionable}
        if not actionable:
            bad("no actionable object: nothing to predict, the scenario cannot be scored")
        if actionable != expected_actionable:
            bad("actionable is not the goal objects absent from the partial scene (in goal order)")
        for p in target.placements:
            if p.surface_id == UNPLACED and p.instance_id not in actionable_ids:
                bad(f"{p.instance_id} has target UNPLACED but is not actionable")
        wrong = {i: p.surface_id for i, p in in_scene.items() if i in truth and truth[i].surface_id != p.surface_id}
        injected = {}
        for e in s.injected_errors:
            injected[e.instance_id] = e.shown_surface_id
            goal = truth.get(e.instance_id)
            if goal is None:
                bad(f"injected error {e.instance_id} is not in the goal")
                continue
            if e.object_id != goal.object_id or e.true_surface_id != goal.surface_id:
                bad(f"injected error {e.instance_id} does not record its true object/surface")
            if e.shown_surface_id == goal.surface_id:
                bad(f"injected error {e.instance_id} is shown on its true surface")
            if e.shown_surface_id not in real:
                bad(f"injected error {e.instance_id} is shown on {e.shown_surface_id}, not a real surface")
            if e.instance_id in actionable_ids:
                bad(f"injected error {e.instance_id} is actionable")
            shown = in_scene.get(e.instance_id)
            if shown is None or shown.surface_id != e.shown_surface_id:
                bad(f"injected error {e.instance_id} is not in the partial scene at {e.shown_surface_id}")
        if wrong != injected:
            extra = sorted(set(wrong) - set(injected))
            if extra:
                bad(f"{extra} are in the partial scene on a wrong surface without being injected errors")
        if len(s.injected_errors) != s.n_errors:
            bad(f"{len(s.injected_errors)} injected errors but n_errors={s.n_errors}")
        n_placed = sum(p.surface_id != UNPLACED for p in target.placements)
        if s.mode == "empty" and s.partial:
            bad("the empty mode has objects in the partial scene")
        elif s.mode == "missing1" and len(s.partial) != n_placed - 1:
            bad(f"missing1 shows {len(s.partial)} of the {n_placed} placed objects, expected {n_placed - 1}")
        elif k is not None and len(s.partial) != k:
            bad(f"{s.mode} shows {len(s.partial)} objects, expected {k}")

    def check_pairs(self, scenarios: dict[str, _Seen]) -> None:
        """Paired error/correct scenarios share their k objects and their actionable set."""
        for sid, s in scenarios.items():
            if s.mode not in PAIRED_MODE:
                continue
            pair_id = f"{s.target_arrangement_id}-{PAIRED_MODE[s.mode]}"
            pair = scenarios.get(pair_id)
            if pair is None:
                self.bad(s.path, sid, f"its paired scenario {pair_id} is missing")
                continue
            if s.in_scene != pair.in_scene:
                self.bad(s.path, sid, f"its in-scene objects differ from those of {pair_id}")
            if s.actionable != pair.actionable:
                self.bad(s.path, sid, f"its actionable objects differ from those of {pair_id}")

    def check_removal_series(self, scenarios: dict[str, _Seen]) -> None:
        """PARSEC: one removal order per goal, so removed<m> takes out removed<m-1>'s objects and one more."""
        for sid, s in scenarios.items():
            m = removed_count(s.mode)
            before_id = f"{s.target_arrangement_id}-{removed_mode(m - 1)}" if m else None
            before = scenarios.get(before_id) if before_id else None
            if before is not None and not before.actionable_ids < s.actionable_ids:
                self.bad(s.path, sid, f"does not remove the objects of {before_id} and one more "
                         "(one removal order per goal)")

    def check_completeness(self, variant: str, arrangements: VariantArrangements, scenarios: dict[str, _Seen],
                           usable: set[str]) -> None:
        """Every feasible mode of every target (schema.feasible_modes, the rule the stage builds
        by) is there, and nothing else."""
        expected: set[str] = set()
        for env_id, group in arrangements.by_env.items():
            if len(group) < 2:
                continue
            env = self.envs.get(env_id)
            n_surfaces = len(env.surface_ids) if env is not None else 0
            for t in group:
                n_placed = sum(p.surface_id != UNPLACED for p in t.placements)
                expected.update(f"{t.arrangement_id}-{m}" for m in feasible_modes(len(t.placements), n_placed, n_surfaces, self.rule))
        for sid in sorted(expected - set(scenarios)):
            split = split_of(sid.rsplit("-", 1)[1], self.rule)
            if split in usable:
                self.bad(self.layout.scenarios(variant, split), sid, "feasible scenario is missing")
        for sid in sorted(set(scenarios) - expected):
            s = scenarios[sid]
            if s.target_arrangement_id in arrangements.targets and split_of(s.mode, self.rule) and s.has_actionable:
                # (one with no actionable object is reported as such by check_scenario)
                self.bad(s.path, sid, "scenario is not feasible (too few placed objects, or no history)")

    def check_cross_variant(self) -> None:
        """The raw and reduced versions of a scenario share their partial scene."""
        reduced, raw = (self.partials.get(v, {}) for v in self.layout.variants)
        for sid in sorted(set(reduced) & set(raw)):
            (path, partial), (_, raw_partial) = reduced[sid], raw[sid]
            if partial != raw_partial:
                self.bad(
                    path, sid,
                    "partial scene differs from the raw variant's (the placed objects are the same, so must the choices be)",
                )
