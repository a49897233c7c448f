"""The dataset as the viewer reads it: every record indexed by id, loaded once at start.

Arrangements, environments, profiles, users and the catalog are read as records. Scenario files
are kept as Arrow tables with an id -> row index (a scenario row carries its whole history, so
rows become `Scenario` records one page at a time, not all at once). Everything goes through
`DatasetLayout`, like the exporter and the validator.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from urllib.parse import quote

import pyarrow as pa

from apor.dataset import (
    RAW, SPLITS, DatasetLayout, read_arrangements, read_environments, read_failures, read_records, read_table,
    row_to_record,
)
from apor.errors import InputError
from apor.models import Arrangement, Environment, GenerationFailure, Profile, Scenario, User, canonical_object_id

#: Columns of a scenario file kept for lists, filters and search (the rest is read per page).
SCENARIO_KEYS: tuple[str, ...] = ("scenario_id", "mode", "profile_id", "user_id", "env_id", "room", "target_arrangement_id")
SURFACE_COLUMNS: tuple[str, ...] = ("surface_id", "furniture_id", "name", "kind", "level", "enclosed")
FURNITURE_COLUMNS: tuple[str, ...] = ("furniture_id", "type", "description")
OBJECT_COLUMNS: tuple[str, ...] = ("object_id", "name", "category", "color")


@dataclass(frozen=True)
class SurfaceInfo:
    surface_id: str
    furniture_id: str
    name: str
    kind: str
    level: str
    enclosed: bool


@dataclass(frozen=True)
class FurnitureInfo:
    furniture_id: str
    type: str
    description: str


@dataclass(frozen=True)
class ObjectInfo:
    object_id: str
    name: str
    category: str
    color: str


@dataclass(frozen=True)
class ScenarioKey:
    """What lists, filters and search need of a scenario, without reading its row."""

    variant: str
    split: str
    row: int
    scenario_id: str
    mode: str
    profile_id: str
    user_id: str
    env_id: str
    room: str
    target_arrangement_id: str


@dataclass(frozen=True)
class ProfileRow:
    """One profile on the index: its users and how many arrangements, scenarios and failures."""

    profile: Profile
    users: list[str]
    arrangements: dict[str, int]  # per variant
    scenarios: int  # of the reduced variant
    failures: int


@dataclass(frozen=True)
class Hit:
    """One search result: what kind of id, the id, and the page that shows it."""

    kind: str
    id: str
    url: str


def _catalog_rows(layout: DatasetLayout, name: str, columns: tuple[str, ...]) -> list[dict]:
    return read_table(layout.catalog(name), columns, required=columns).to_pylist()


#: What `DatasetView.change` says of a folder that is no longer the dataset the viewer read.
REPLACED, DELETED = "replaced", "deleted"


def _stamp(path: Path) -> tuple[int, int, int, int] | None:
    """(device, inode, size, mtime) of `path`, or None when it is not there: one stat, cheap
    enough per request. A new export swaps in a new manifest file (another inode); a rewrite in
    place changes its size or time."""
    try:
        st = path.stat()
    except (FileNotFoundError, NotADirectoryError):
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


class DatasetView:
    """An exported dataset folder, indexed for the viewer. Raises InputError naming the first
    missing or unreadable file."""

    def __init__(self, root: Path | str):
        root = Path(root)
        if not root.is_dir():
            raise InputError(root, None, "dataset folder not found")
        self.layout = layout = DatasetLayout.discover(root)
        # taken before anything is read: a change while loading shows as a change afterwards
        self._manifest_stamp = _stamp(layout.manifest)
        for path in [layout.manifest, layout.stats, *layout.data_files()]:
            if not path.is_file():
                raise InputError(path, None, f"missing; is {root} an exported APOR dataset?")
        self.manifest = self._json(layout.manifest)
        self.stats = self._json(layout.stats)
        self.name = str(self.manifest.get("name") or root.name)

        self.surfaces = {r["surface_id"]: SurfaceInfo(**r) for r in _catalog_rows(layout, "surfaces", SURFACE_COLUMNS)}
        self.furniture = {r["furniture_id"]: FurnitureInfo(**r) for r in _catalog_rows(layout, "furniture", FURNITURE_COLUMNS)}
        self.objects = {r["object_id"]: ObjectInfo(**r) for r in _catalog_rows(layout, "objects", OBJECT_COLUMNS)}
        self.profiles = {p.id: p for p in read_records(layout.profiles, Profile)}
        self.users = {u.user_id: u for u in read_records(layout.users, User)}
        self.environments = {e.env_id: e for e in read_environments(layout)}
        self.failures = read_failures(layout)
        for env in self.environments.values():
            unknown = [s for s in env.surface_ids if s not in self.surfaces] + [f for f in env.furniture_ids if f not in self.furniture]
            if unknown:
                raise InputError(layout.environments, "surface_ids", f"{env.env_id}: {unknown[0]!r} is not in the catalog")

        self.arrangements: dict[str, dict[str, Arrangement]] = {}
        self.by_env: dict[str, dict[str, list[Arrangement]]] = {}
        for variant in self.variants:
            rows = read_arrangements(layout, variant)
            self.arrangements[variant] = {a.arrangement_id: a for a in rows}
            per_env: dict[str, list[Arrangement]] = defaultdict(list)
            for a in rows:
                per_env[a.env_id].append(a)
            self.by_env[variant] = {env: sorted(group, key=lambda a: a.index) for env, group in per_env.items()}

        self._scenario_tables: dict[tuple[str, str], pa.Table] = {}
        self.scenario_keys: dict[str, dict[str, ScenarioKey]] = {v: {} for v in self.variants}
        self.scenarios_of: dict[str, dict[str, list[ScenarioKey]]] = {v: defaultdict(list) for v in self.variants}
        for variant in self.variants:
            for split in SPLITS:
                self._index_scenarios(variant, split)

    @staticmethod
    def _json(path: Path) -> dict:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(path, None, f"unreadable ({exc})") from None
        if not isinstance(data, dict):
            raise InputError(path, None, "not a JSON object")
        return data

    def _index_scenarios(self, variant: str, split: str) -> None:
        path = self.layout.scenarios(variant, split)
        table = read_table(path, required=Scenario.model_fields).select(list(Scenario.model_fields))
        self._scenario_tables[(variant, split)] = table
        columns = {c: table.column(c).to_pylist() for c in SCENARIO_KEYS}
        for row in range(table.num_rows):
            key = ScenarioKey(variant, split, row, *(columns[c][row] for c in SCENARIO_KEYS))
            self.scenario_keys[variant][key.scenario_id] = key
            self.scenarios_of[variant][key.target_arrangement_id].append(key)

    # -------------------------------------------------------------- the folder since

    def change(self) -> str | None:
        """DELETED when the folder has no manifest any more (removed, moved), REPLACED when its
        manifest is another file or was rewritten since it was read (a new run or export), else None."""
        now = _stamp(self.layout.manifest)
        if now is None:
            return DELETED
        return REPLACED if now != self._manifest_stamp else None

    def change_message(self, change: str) -> str:
        """What the pages and the API say of a `change`."""
        root = self.layout.root
        if change == DELETED:
            return (f"the dataset folder {root} is gone (deleted or moved) since this viewer read it: "
                    "nothing is written there; restart apor view on a dataset")
        return (f"the dataset {root} changed on disk since this viewer read it (a new run or export replaced it): "
                "these pages show the old data and reviews are refused; restart apor view to see the new one")

    def listed_content(self, path: Path) -> bytes | None:
        """The bytes of the dataset file at `path` when they are the ones the manifest lists for it
        (its size and sha256), else None: a file the manifest does not list, a symbolic link, or
        other bytes, such as a hard link to a file outside the folder, are never served. The bytes
        checked are the bytes returned, read once through one descriptor."""
        entry = self.manifest.get("files", {})
        entry = entry.get(self.layout.relative(path)) if isinstance(entry, dict) else None
        size, digest = (entry.get("bytes"), entry.get("sha256")) if isinstance(entry, dict) else (None, None)
        if not isinstance(size, int) or not isinstance(digest, str):
            return None
        try:  # O_NONBLOCK: a FIFO put in its place opens at once (and is no regular file)
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            return None
        with os.fdopen(fd, "rb") as file:
            info = os.fstat(file.fileno())
            if not stat.S_ISREG(info.st_mode) or info.st_size != size:
                return None
            content = file.read(size + 1)
        return content if len(content) == size and hashlib.sha256(content).hexdigest() == digest else None

    # -------------------------------------------------------------- lookups

    @property
    def variants(self) -> tuple[str, str]:
        """(reduced, raw), as the layout orders them."""
        return self.layout.variants

    @property
    def reduced(self) -> str:
        return self.layout.reduced_variant

    def arrangement(self, variant: str, arrangement_id: str) -> Arrangement | None:
        return self.arrangements.get(variant, {}).get(arrangement_id)

    def neighbours(self, arrangement: Arrangement, variant: str) -> tuple[Arrangement | None, Arrangement | None]:
        """The previous and next arrangements of the same (user, environment), by index."""
        group = self.by_env[variant][arrangement.env_id]
        at = next(i for i, a in enumerate(group) if a.arrangement_id == arrangement.arrangement_id)
        return (group[at - 1] if at > 0 else None, group[at + 1] if at + 1 < len(group) else None)

    def scenario(self, variant: str, scenario_id: str) -> tuple[ScenarioKey, Scenario] | None:
        key = self.scenario_keys.get(variant, {}).get(scenario_id)
        if key is None:
            return None
        row = self._scenario_tables[(variant, key.split)].slice(key.row, 1).to_pylist()[0]
        return key, row_to_record(row, Scenario)

    def failures_of(self, env_id: str) -> list[GenerationFailure]:
        return [f for f in self.failures if f.env_id == env_id]

    def environment_arrangements(self, env: Environment) -> dict[str, list[Arrangement]]:
        return {v: self.by_env[v].get(env.env_id, []) for v in self.variants}

    @cached_property
    def profile_rows(self) -> dict[str, ProfileRow]:
        """The index's table, counted once (the files do not change under a running viewer)."""
        users: dict[str, list[str]] = defaultdict(list)
        for u in sorted(self.users.values(), key=lambda u: u.user_id):
            users[u.profile_id].append(u.user_id)
        def count(items: Iterable) -> Counter[str]:
            return Counter(x.profile_id for x in items)

        arrangements = {v: count(self.arrangements[v].values()) for v in self.variants}
        scenarios = count(self.scenario_keys[self.reduced].values())
        failures = count(self.failures)
        return {
            pid: ProfileRow(p, users[pid], {v: arrangements[v][pid] for v in self.variants}, scenarios[pid], failures[pid])
            for pid, p in self.profiles.items()
        }

    # -------------------------------------------------------------- filters

    @cached_property
    def rooms(self) -> list[str]:
        return sorted({e.room for e in self.environments.values()})

    @cached_property
    def modes(self) -> list[str]:
        return sorted({k.mode for keys in self.scenario_keys.values() for k in keys.values()})

    def filter_arrangements(
        self, variant: str, *, profile: str = "", room: str = "", user: str = "", object_id: str = "", surface: str = "",
    ) -> list[Arrangement]:
        """Arrangements of `variant` matching every non-empty filter. `object_id` matches any of its
        instances, `surface` a surface id or a furniture id (any of its surfaces)."""
        out = []
        for a in self.arrangements.get(variant, {}).values():
            if (profile and a.profile_id != profile) or (room and a.room != room) or (user and a.user_id != user):
                continue
            if object_id and all(canonical_object_id(p.instance_id) != object_id for p in a.placements):
                continue
            if surface and all(p.surface_id != surface and not p.surface_id.startswith(f"{surface}.") for p in a.placements):
                continue
            out.append(a)
        return out

    def filter_scenarios(
        self, variant: str, *, profile: str = "", room: str = "", mode: str = "", user: str = "", target: str = "",
    ) -> list[ScenarioKey]:
        """Scenarios of `variant` (both splits) matching every non-empty filter, in file order."""
        wanted = {"profile_id": profile, "room": room, "mode": mode, "user_id": user, "target_arrangement_id": target}
        keys = sorted(self.scenario_keys.get(variant, {}).values(), key=lambda k: (k.split, k.row))
        return [k for k in keys if all(not v or getattr(k, f) == v for f, v in wanted.items())]

    # -------------------------------------------------------------- search

    def id_kinds(self) -> Iterable[tuple[str, Iterable[str], str]]:
        """(kind, ids, URL pattern) of every kind of id a search can find."""
        red = self.reduced
        yield "profile", self.profiles, "/arrangements?variant=raw&profile={}"
        yield "user", self.users, "/arrangements?variant=raw&user={}"
        yield "environment", self.environments, "/environment/{}"
        yield "arrangement", self.arrangements[RAW], "/arrangement/{}"
        yield "failed arrangement", [f.arrangement_id for f in self.failures], "/environment/{}"
        yield "scenario", self.scenario_keys[red], "/scenario/{}"
        yield "scenario", self.scenario_keys[RAW].keys() - self.scenario_keys[red].keys(), f"/scenario/{{}}?variant={RAW}"
        yield "furniture", self.furniture, "/arrangements?variant=raw&surface={}"
        yield "surface", self.surfaces, "/arrangements?variant=raw&surface={}"
        yield "object", self.objects, "/arrangements?variant=raw&object={}"

    def search(self, query: str, limit: int = 200) -> tuple[list[Hit], list[Hit]]:
        """(exact hits, other ids containing the query), case-insensitive; at most `limit` others."""
        q = query.strip().lower()
        exact: list[Hit] = []
        partial: list[Hit] = []
        if not q:
            return exact, partial
        failed_envs = {f.arrangement_id: f.env_id for f in self.failures}
        for kind, ids, pattern in self.id_kinds():
            for ident in sorted(ids):
                low = ident.lower()
                if q not in low:
                    continue
                target = failed_envs[ident] if kind == "failed arrangement" else ident
                hit = Hit(kind, ident, pattern.format(quote(target, safe="")))
                if low == q:
                    exact.append(hit)
                elif len(partial) < limit:
                    partial.append(hit)
        return exact, partial
