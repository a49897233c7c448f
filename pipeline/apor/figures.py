"""Every figure of stats.json, the card and the fidelity report, counted in one pass over the
files of a dataset folder (`read_figures`: each file read once, only the columns needed, the
arrangement and scenario files batch by batch through apor.dataset.read_batches), and the two
helpers every table of figures uses (`ratio`, `fmt`).

Memory: one batch of rows, plus, for the variant being read, per-arrangement counts (a Tally per
raw arrangement, for the separability classifier) and UNPLACED instance ids (dropped once its
scenarios are matched with them), plus three integer codes per placement (consistency).

card.compute_stats turns a `DatasetFigures` into stats.json (Table I's figures) and hands the same
object to fidelity.fidelity_of (the profile-fidelity figures); `apor fidelity` reads it too. So
the exporter, the validator (which recomputes stats.json) and `apor fidelity` read the same files
the same way, and no figure has two routes.

An arrangement is counted as it streams by (`tally_arrangement`: a `Tally` of numerators and
denominators, all integers or exact fractions) and dropped: a variant keeps its totals, one Tally
per profile, the arrangements per environment and, for the separability classifier, one Tally per
raw arrangement (`ArrangementCounts`). Consistency (pairs of arrangements of one environment
putting an instance on the same surface) is counted from integer codes of (environment, instance,
surface). Every sum is exact, so no figure depends on the order of the rows in a file.

Table I's UNPLACED counts per profile: over the clean scenarios of a variant, the actionable
objects whose target surface is UNPLACED, and the actionable objects (`ScenarioCounts.actionable`);
their pooled ratio (`ScenarioCounts.gt_unplaced_ratio`) is computed here once, for stats.json's
`by_variant` and the fidelity report alike.
"""

from __future__ import annotations

from array import array
from collections import Counter, defaultdict
from collections.abc import Collection, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, fields
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from apor.dataset import CATALOG_NAMES, DatasetLayout, read_batches, read_records, read_row_count, read_table
from apor.errors import InputError
from apor.models import UNPLACED, Profile, canonical_object_id
from apor.schema import RAW, SPLITS

#: rows of an arrangement or scenario file counted at a time (only a few of their columns are read)
FIGURES_BATCH_ROWS = 1024
#: placed objects on one surface from which "all on one surface" counts as a degenerate answer
DEGENERATE_MIN_PLACED = 5


def ratio(num: float | Fraction, den: float) -> float | None:
    """num / den to 6 decimals, None when there is nothing to divide by (every figure's rounding;
    a Fraction's exact quotient is rounded once, to a float)."""
    return round(float(num / den), 6) if den else None


def pooled_ratio(counts: Mapping[str, tuple[int, int]]) -> float | None:
    """Table I's pooled GT-unplaced ratio: UNPLACED actionable / actionable, summed over profiles
    (`counts`: profile -> (UNPLACED actionable, actionable))."""
    return ratio(sum(u for u, _ in counts.values()), sum(n for _, n in counts.values()))


def fmt(value: object, digits: int = 2) -> str:
    """A figure as the card's tables print it: "–" for none, floats to `digits` decimals."""
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


@dataclass(frozen=True)
class SurfaceFacts:
    level: str
    enclosed: bool


@dataclass(frozen=True)
class ObjectFacts:
    category: str
    rooms: frozenset[str]


class SurfaceLike(Protocol):
    level: str
    enclosed: bool


class ObjectLike(Protocol):
    category: str
    rooms: Collection[str]


# ------------------------------------------------------------------ counting one arrangement


@dataclass(slots=True)
class Tally:
    """Numerators and denominators of the figures; tallies of arrangements add up to a pool's."""

    arrangements: int = 0
    objects: int = 0
    unplaced: int = 0
    placed: int = 0
    low: int = 0
    mid: int = 0
    high: int = 0
    enclosed: int = 0
    surfaces_used: int = 0
    degenerate: int = 0
    groups: int = 0  # surfaces holding >= 2 objects
    purity_sum: Fraction = Fraction(0)  # exact: a float sum would depend on the order of the arrangements
    lone: int = 0
    off_room: int = 0
    off_room_unplaced: int = 0
    in_room: int = 0
    in_room_unplaced: int = 0
    spares: int = 0
    spares_unplaced: int = 0
    pairs: int = 0  # consistency: pairs of arrangements sharing an instance
    same_pairs: int = 0

    def add(self, other: Tally) -> Tally:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
        return self

    def figures(self) -> dict[str, float | int | None]:
        placed = self.placed
        return {
            "arrangements": self.arrangements,
            "objects": self.objects,
            "unplaced_ratio": ratio(self.unplaced, self.objects),
            "low_share": ratio(self.low, placed),
            "mid_share": ratio(self.mid, placed),
            "high_share": ratio(self.high, placed),
            "enclosed_share": ratio(self.enclosed, placed),
            "distinct_surfaces": ratio(self.surfaces_used, self.arrangements),
            "degenerate": self.degenerate,
            "degenerate_share": ratio(self.degenerate, self.arrangements),
            "category_purity": ratio(self.purity_sum, self.groups),
            "lone_object_share": ratio(self.lone, placed),
            "consistency": ratio(self.same_pairs, self.pairs),
            "off_room_unplaced_ratio": ratio(self.off_room_unplaced, self.off_room),
            "in_room_unplaced_ratio": ratio(self.in_room_unplaced, self.in_room),
            "spare_unplaced_ratio": ratio(self.spares_unplaced, self.spares),
        }


def tally_arrangement(
    placements: Iterable[tuple[str, str]],
    room: str,
    surfaces: Mapping[str, SurfaceLike],
    objects: Mapping[str, ObjectLike],
) -> Tally:
    """The counts of one arrangement: `placements` are (instance_id, surface_id) pairs, `surfaces`
    and `objects` give level/enclosed and category/room hints (an object or surface missing from
    them counts as placed but is left out of the level, enclosed, category and room figures)."""
    t = Tally(arrangements=1)
    by_surface: dict[str, list[str]] = defaultdict(list)
    per_object: dict[str, list[bool]] = defaultdict(list)  # object_id -> unplaced flag per instance
    for instance_id, surface_id in placements:
        object_id = canonical_object_id(instance_id)
        unplaced = surface_id == UNPLACED
        t.objects += 1
        per_object[object_id].append(unplaced)
        facts = objects.get(object_id)
        if facts is not None:
            if room in facts.rooms:
                t.in_room += 1
                t.in_room_unplaced += unplaced
            else:
                t.off_room += 1
                t.off_room_unplaced += unplaced
        if unplaced:
            t.unplaced += 1
            continue
        t.placed += 1
        by_surface[surface_id].append(object_id)
        surface = surfaces.get(surface_id)
        if surface is not None:
            t.low += surface.level == "low"
            t.mid += surface.level == "mid"
            t.high += surface.level == "high"
            t.enclosed += bool(surface.enclosed)
    t.surfaces_used = len(by_surface)
    for held in by_surface.values():
        if len(held) == 1:
            t.lone += 1
            continue
        categories = Counter(objects[o].category for o in held if o in objects)
        if categories:
            t.groups += 1
            t.purity_sum += Fraction(categories.most_common(1)[0][1], sum(categories.values()))
    for flags in per_object.values():
        if len(flags) >= 2:
            t.spares += 1
            t.spares_unplaced += any(flags)
    all_unplaced = t.objects > 0 and t.placed == 0
    one_surface = t.placed >= DEGENERATE_MIN_PLACED and t.surfaces_used == 1
    t.degenerate = int(all_unplaced or one_surface)
    return t


@dataclass(frozen=True)
class ArrangementRow:
    """What the figures need of one arrangement."""

    arrangement_id: str
    env_id: str
    user_id: str
    profile_id: str
    room: str
    placements: tuple[tuple[str, str], ...]  # (instance_id, surface_id)
    object_ids: tuple[str, ...] = ()  # the placements' object ids, in their order


# ------------------------------------------------------------------ counting a variant's arrangements


class ArrangementTally(NamedTuple):
    """One raw arrangement as the separability classifier sees it."""

    arrangement_id: str
    user_id: str
    profile_id: str
    tally: Tally


@dataclass(frozen=True)
class ArrangementCounts:
    """One variant's arrangements, counted (`count_arrangements`): what stats.json and the fidelity
    report need of them, without the arrangements themselves."""

    total: Tally  # every arrangement's counts added up; its consistency pairs are 0 (per_profile holds them)
    per_profile: dict[str, Tally]  # profile_id -> its arrangements' counts added up, consistency pairs included
    per_env: Counter[str]  # env_id -> arrangements
    sizes: frozenset[int]  # the numbers of objects an arrangement holds (the card prints their span)
    object_ids: frozenset[str]  # the object ids of every placement
    tallies: list[ArrangementTally]  # per arrangement, file order (kept when asked: the raw variant)


class _ArrangementPass:
    """Counts arrangements one at a time (`add`), holding none of them: `counts()` gives the
    variant's `ArrangementCounts`; `unplaced_instances` holds the UNPLACED instance ids of each
    arrangement, which the clean scenarios' actionable objects are matched with."""

    def __init__(self, surfaces: Mapping[str, SurfaceLike], objects: Mapping[str, ObjectLike], *, keep_tallies: bool):
        self._surfaces, self._objects, self._keep_tallies = surfaces, objects, keep_tallies
        self._total = Tally()
        self._per_profile: dict[str, Tally] = {}
        self._per_env: Counter[str] = Counter()
        self._env_profile: dict[str, str] = {}  # an environment's consistency counts for its first arrangement's profile
        self._sizes: set[int] = set()
        self._object_ids: set[str] = set()
        self._tallies: list[ArrangementTally] = []
        self.unplaced_instances: dict[str, frozenset[str]] = {}
        # consistency: per placement, the codes of its (environment, instance, surface), ints rather than strings
        self._codes: tuple[dict[str, int], dict[str, int], dict[str, int]] = ({}, {}, {})
        self._triples = (array("q"), array("q"), array("q"))

    def add(self, row: ArrangementRow) -> None:
        t = tally_arrangement(row.placements, row.room, self._surfaces, self._objects)
        self._total.add(t)
        self._per_profile.setdefault(row.profile_id, Tally()).add(t)
        self._per_env[row.env_id] += 1
        self._env_profile.setdefault(row.env_id, row.profile_id)
        self._sizes.add(len(row.placements))
        self._object_ids.update(row.object_ids)
        if self._keep_tallies:
            self._tallies.append(ArrangementTally(row.arrangement_id, row.user_id, row.profile_id, t))
        self.unplaced_instances[row.arrangement_id] = frozenset(i for i, s in row.placements if s == UNPLACED)
        envs, instances, surfaces = self._codes
        env = envs.setdefault(row.env_id, len(envs))
        for instance_id, surface_id in row.placements:
            self._triples[0].append(env)
            self._triples[1].append(instances.setdefault(instance_id, len(instances)))
            self._triples[2].append(surfaces.setdefault(surface_id, len(surfaces)))

    def counts(self) -> ArrangementCounts:
        """The counts so far, each environment's consistency pairs added to its profile's Tally."""
        per_profile = {pid: Tally().add(t) for pid, t in self._per_profile.items()}
        pairs, same = self._consistency()
        for env_id, code in self._codes[0].items():
            per_profile[self._env_profile[env_id]].add(Tally(pairs=int(pairs[code]), same_pairs=int(same[code])))
        return ArrangementCounts(
            Tally().add(self._total), per_profile, Counter(self._per_env), frozenset(self._sizes),
            frozenset(self._object_ids), list(self._tallies),
        )

    def _consistency(self) -> tuple[np.ndarray, np.ndarray]:
        """(pairs, same) per environment code: over the arrangements of an environment, every pair
        of arrangements holding the same instance id, and those of them putting it on the same
        surface (UNPLACED too)."""
        env, instance, surface = (np.frombuffer(a, dtype=np.int64) if a else np.zeros(0, np.int64) for a in self._triples)
        n_envs, n_instances, n_surfaces = (len(c) for c in self._codes)

        def pairs_per_env(keys: np.ndarray, keys_per_env: int) -> np.ndarray:
            # n occurrences of one key make n(n-1)/2 pairs; summed over the keys of each environment
            found, n = np.unique(keys, return_counts=True)
            return np.bincount(found // keys_per_env, weights=n * (n - 1) // 2, minlength=n_envs).astype(np.int64)

        held = env * n_instances + instance  # (environment, instance)
        return (pairs_per_env(held, max(n_instances, 1)),
                pairs_per_env(held * n_surfaces + surface, max(n_instances * n_surfaces, 1)))


def count_arrangements(
    rows: Iterable[ArrangementRow], surfaces: Mapping[str, SurfaceLike], objects: Mapping[str, ObjectLike],
    *, keep_tallies: bool,
) -> tuple[ArrangementCounts, dict[str, frozenset[str]]]:
    """The counts of `rows` (one variant's arrangements, in file order; `keep_tallies`: one Tally
    per arrangement too, which the separability classifier needs of the raw variant), and each
    arrangement's UNPLACED instance ids (arrangement_id -> ids). Pure; `rows` is read once."""
    counting = _ArrangementPass(surfaces, objects, keep_tallies=keep_tallies)
    for row in rows:
        counting.add(row)
    return counting.counts(), counting.unplaced_instances


# ------------------------------------------------------------------ counting a variant's scenarios


@dataclass(frozen=True)
class ScenarioCounts:
    """The scenario files of one variant, counted: rows per mode, per profile and split, and per
    profile (UNPLACED actionable, actionable) over the clean scenarios, with their pooled ratio
    (Table I's GT-unplaced ratio) computed once, here."""

    modes: Counter[str] = field(default_factory=Counter)
    per_profile: dict[str, dict[str, int]] = field(default_factory=dict)
    actionable: dict[str, tuple[int, int]] = field(default_factory=dict)
    gt_unplaced_ratio: float | None = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "gt_unplaced_ratio", pooled_ratio(self.actionable))


def _scenario_counts(layout: DatasetLayout, variant: str, unplaced_of: Mapping[str, frozenset[str]]) -> ScenarioCounts:
    """Mode and profile counts of both splits; the actionable objects are read for the clean split
    only, as instance ids (not the rows' history), and matched with their target's UNPLACED ones."""
    modes: Counter[str] = Counter()
    per_profile: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(SPLITS, 0))
    pooled: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for split in SPLITS:
        columns = ["mode", "profile_id"] + (["target_arrangement_id", "actionable"] if split == "clean" else [])
        for table in read_batches(layout.scenarios(variant, split), columns, FIGURES_BATCH_ROWS):
            profiles = table.column("profile_id").to_pylist()
            modes.update(table.column("mode").to_pylist())
            for pid in profiles:
                per_profile[pid][split] += 1
            if split != "clean":
                continue
            actionable = table.column("actionable")
            instance_ids = pc.struct_field(pc.list_flatten(actionable), "instance_id").to_pylist()
            parents = pc.list_parent_indices(actionable).to_pylist()
            targets = table.column("target_arrangement_id").to_pylist()
            for instance_id, row in zip(instance_ids, parents):
                counts_of = pooled[profiles[row]]
                counts_of[0] += instance_id in unplaced_of.get(targets[row], ())
                counts_of[1] += 1
    return ScenarioCounts(modes, {p: dict(c) for p, c in sorted(per_profile.items())},
                          {pid: (u, n) for pid, (u, n) in pooled.items()})


# ------------------------------------------------------------------ reading a dataset folder


@dataclass(frozen=True)
class DatasetFigures:
    """Everything the figures are computed from, as counted in one reading of a dataset folder."""

    layout: DatasetLayout
    arrangements: dict[str, ArrangementCounts]  # variant -> counts
    scenarios: dict[str, ScenarioCounts]  # variant -> counts
    profiles: list[Profile]
    environments: list[dict]  # ENVIRONMENT_COLUMNS, with `surface_count` (how many) for surface_ids
    users: list[dict]  # user_id, profile_id
    failed_envs: list[str]  # env_id of every failure
    catalog_rows: dict[str, int]  # catalog name -> rows

    @property
    def variants(self) -> tuple[str, str]:
        return self.layout.variants


def _required(layout: DatasetLayout, paths: list[Path]) -> None:
    for path in paths:
        if not path.is_file():
            raise InputError(path, None, f"not found: {layout.root} is not a complete dataset folder (run `apor run`)")


def _columns(path: Path, columns: list[str]) -> pa.Table:
    return read_table(path, columns, required=columns)


ARRANGEMENT_COLUMNS = ["arrangement_id", "env_id", "user_id", "profile_id", "room", "placements"]
ENVIRONMENT_COLUMNS = ["env_id", "room", "furniture_ids", "surface_ids", "complexity", "complexity_tercile"]


def _arrangement_rows(batch: pa.Table) -> Iterator[ArrangementRow]:
    """The rows of a batch of an arrangements file, the placements' fields read column by column
    (no dict per placement)."""
    placements = batch.column("placements").combine_chunks()
    offsets = placements.offsets.to_pylist()
    flat = placements.flatten()
    instances, surfaces, object_ids = (pc.struct_field(flat, f).to_pylist() for f in ("instance_id", "surface_id", "object_id"))
    start = offsets[0]
    head = zip(*(batch.column(c).to_pylist() for c in ARRANGEMENT_COLUMNS[:5]))
    for (arrangement_id, env_id, user_id, profile_id, room), lo, hi in zip(head, offsets, offsets[1:]):
        lo, hi = lo - start, hi - start
        yield ArrangementRow(arrangement_id, env_id, user_id, profile_id, room,
                             tuple(zip(instances[lo:hi], surfaces[lo:hi])), tuple(object_ids[lo:hi]))


def _count_variant(layout: DatasetLayout, variant: str, surfaces: Mapping[str, SurfaceLike],
                   objects: Mapping[str, ObjectLike]) -> tuple[ArrangementCounts, ScenarioCounts]:
    """One variant's arrangements and scenarios, counted; its UNPLACED instance ids (what the
    scenarios are matched with) are dropped on return, before the next variant is read."""
    batches = read_batches(layout.arrangements(variant), ARRANGEMENT_COLUMNS, FIGURES_BATCH_ROWS)
    rows = (row for batch in batches for row in _arrangement_rows(batch))
    counts, unplaced_instances = count_arrangements(rows, surfaces, objects, keep_tallies=variant == RAW)
    return counts, _scenario_counts(layout, variant, unplaced_instances)


def read_figures(layout: DatasetLayout) -> DatasetFigures:
    """Count the folder of `layout` once for every figure; InputError naming the file (and the
    column) when one is missing, unreadable, lacks a column or holds a malformed profile."""
    if not layout.root.is_dir():
        raise InputError(layout.root, None, "dataset folder not found")
    _required(layout, layout.data_files())
    objects = {
        o["object_id"]: ObjectFacts(o["category"], frozenset(o["rooms"] or ()))
        for o in _columns(layout.catalog("objects"), ["object_id", "category", "rooms"]).to_pylist()
    }
    surfaces = {
        s["surface_id"]: SurfaceFacts(s["level"], bool(s["enclosed"]))
        for s in _columns(layout.catalog("surfaces"), ["surface_id", "level", "enclosed"]).to_pylist()
    }
    counted = {v: _count_variant(layout, v, surfaces, objects) for v in (RAW, layout.reduced_variant)}
    environments = _columns(layout.environments, ENVIRONMENT_COLUMNS)
    surface_counts = pc.list_value_length(environments.column("surface_ids"))
    environments = environments.set_column(ENVIRONMENT_COLUMNS.index("surface_ids"), "surface_count", surface_counts)
    return DatasetFigures(
        layout=layout,
        arrangements={v: arrangements for v, (arrangements, _) in counted.items()},
        scenarios={v: counted[v][1] for v in layout.variants},
        profiles=read_records(layout.profiles, Profile),
        environments=environments.to_pylist(),
        users=_columns(layout.users, ["user_id", "profile_id"]).to_pylist(),
        failed_envs=_columns(layout.failures, ["env_id"]).column("env_id").to_pylist(),
        catalog_rows={n: read_row_count(layout.catalog(n)) for n in CATALOG_NAMES},
    )
