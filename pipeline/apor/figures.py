"""What every figure of stats.json, the card and the fidelity report is computed from, read from a
dataset folder in one pass (`read_figures`: each file once, only the columns needed), and the two
helpers every table of figures uses (`ratio`, `fmt`).

card.compute_stats turns a `DatasetFigures` into stats.json (Table I's figures) and hands the same
object to fidelity.fidelity_of (the profile-fidelity figures); `apor fidelity` reads it too. So
the exporter, the validator (which recomputes stats.json) and `apor fidelity` read the same files
the same way, and no figure has two routes.

Table I's UNPLACED counts per profile: over the clean scenarios of a variant, the actionable
objects whose target surface is UNPLACED, and the actionable objects (`ScenarioCounts.actionable`).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from apor.dataset import CATALOG_NAMES, DatasetLayout, read_records, read_row_count, read_table
from apor.errors import InputError
from apor.models import UNPLACED, Profile
from apor.schema import RAW, SPLITS


def ratio(num: float, den: float) -> float | None:
    """num / den to 6 decimals, None when there is nothing to divide by (every figure's rounding)."""
    return round(num / den, 6) if den else None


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

    @property
    def unplaced(self) -> int:
        return sum(surface == UNPLACED for _, surface in self.placements)


@dataclass
class ScenarioCounts:
    """The scenario files of one variant, counted: rows per mode, per profile and split, and per
    profile (UNPLACED actionable, actionable) over the clean scenarios."""

    modes: Counter[str] = field(default_factory=Counter)
    per_profile: dict[str, dict[str, int]] = field(default_factory=lambda: defaultdict(lambda: dict.fromkeys(SPLITS, 0)))
    actionable: dict[str, tuple[int, int]] = field(default_factory=dict)


@dataclass(frozen=True)
class DatasetFigures:
    """Everything the figures are computed from, as read from one dataset folder."""

    layout: DatasetLayout
    arrangements: dict[str, list[ArrangementRow]]  # variant -> rows, file order
    scenarios: dict[str, ScenarioCounts]  # variant -> counts
    profiles: list[Profile]
    objects: dict[str, ObjectFacts]
    surfaces: dict[str, SurfaceFacts]
    environments: list[dict]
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


def _arrangement_rows(table: pa.Table) -> list[ArrangementRow]:
    return [
        ArrangementRow(
            r["arrangement_id"], r["env_id"], r["user_id"], r["profile_id"], r["room"],
            tuple((p["instance_id"], p["surface_id"]) for p in r["placements"]),
            tuple(p["object_id"] for p in r["placements"]),
        )
        for r in table.to_pylist()
    ]


def _scenario_counts(layout: DatasetLayout, variant: str, rows: list[ArrangementRow]) -> ScenarioCounts:
    """Mode and profile counts of both splits; the actionable objects are read for the clean split
    only, as instance ids (not the rows' history), and matched with their target's UNPLACED ones."""
    unplaced_of = {a.arrangement_id: {i for i, s in a.placements if s == UNPLACED} for a in rows}
    counts = ScenarioCounts()
    pooled: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for split in SPLITS:
        columns = ["mode", "profile_id"] + (["target_arrangement_id", "actionable"] if split == "clean" else [])
        table = _columns(layout.scenarios(variant, split), columns)
        profiles = table.column("profile_id").to_pylist()
        counts.modes.update(table.column("mode").to_pylist())
        for pid in profiles:
            counts.per_profile[pid][split] += 1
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
    counts.actionable = {pid: (u, n) for pid, (u, n) in pooled.items()}
    return counts


def read_figures(layout: DatasetLayout) -> DatasetFigures:
    """Read the folder of `layout` once for every figure; InputError naming the file (and the
    column) when one is missing, unreadable, lacks a column or holds a malformed profile."""
    if not layout.root.is_dir():
        raise InputError(layout.root, None, "dataset folder not found")
    _required(layout, layout.data_files())
    arrangements = {v: _arrangement_rows(_columns(layout.arrangements(v), ARRANGEMENT_COLUMNS)) for v in (RAW, layout.reduced_variant)}
    objects = {
        o["object_id"]: ObjectFacts(o["category"], frozenset(o["rooms"] or ()))
        for o in _columns(layout.catalog("objects"), ["object_id", "category", "rooms"]).to_pylist()
    }
    surfaces = {
        s["surface_id"]: SurfaceFacts(s["level"], bool(s["enclosed"]))
        for s in _columns(layout.catalog("surfaces"), ["surface_id", "level", "enclosed"]).to_pylist()
    }
    return DatasetFigures(
        layout=layout,
        arrangements=arrangements,
        scenarios={v: _scenario_counts(layout, v, arrangements[v]) for v in layout.variants},
        profiles=read_records(layout.profiles, Profile),
        objects=objects,
        surfaces=surfaces,
        environments=read_table(layout.environments).to_pylist(),
        users=_columns(layout.users, ["user_id", "profile_id"]).to_pylist(),
        failed_envs=_columns(layout.failures, ["env_id"]).column("env_id").to_pylist(),
        catalog_rows={n: read_row_count(layout.catalog(n)) for n in CATALOG_NAMES},
    )
