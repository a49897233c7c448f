"""Dataset invariants (`apor validate DATASET`), checked from the files of the folder alone.

`validate_dataset(path)` returns one `Violation` per problem found (an empty list for a good
dataset): the file, the row (an id where there is one) and what is wrong. Memory is bounded by
a batch of rows, not by the dataset: no file is held as a Python object per row (the arrangements
are light `Target`s, the scenario files are read in batches). What it checks:

- manifest.json: every file of the layout is listed, and every listed file exists with its row
  count, size and sha256; no other file lies in the folder (logs/, reviews/ and the editable
  README.md aside); the config hash is the sha256 of the canonical config it records (apor.io.
  canonical_hash), and its name is that config's;
- schemas: environments, arrangements, failures and scenarios have the contract's columns;
- identifiers: user `<profile_id>-<n>`, env `<user_id>-<room>`, arrangement `<env_id>-a<index>`,
  scenario `<target>-<mode>`; every reference (profile, user, environment, arrangement) exists and
  agrees (user/profile/room); surfaces and furniture exist in the catalog when it is there;
- arrangements: object ids are the canonical ids of their instances, surfaces are the
  environment's or UNPLACED, n_objects/n_unplaced are right, failures are not also arrangements;
- reduction: the reduced variant has the same arrangements and placed objects, its unplaced objects
  are a subsequence of the raw ones and number round_half_up(ratio * raw unplaced);
- scenarios (each variant): goal = the target's placements, surfaces = env surfaces + UNPLACED,
  history = the other arrangements of the environment in that variant by index, partial objects on
  real surfaces and in the goal, actionable = the goal objects not in the partial scene (so every
  UNPLACED target is actionable), injected errors on a real wrong surface, shown in the partial
  scene there and not actionable, at least one actionable object (nothing to predict cannot be
  scored), the mode's shape (k, n_errors, partial size, feasibility), paired error/correct
  scenarios share their k objects and actionable set, every feasible mode present,
  and the raw/reduced versions of a scenario share their partial scene (apor/checks/scenarios.py,
  a batch of rows at a time, derived again from the arrangements as an independent oracle);
- stats.json: equal to what the files give (recomputed by card.compute_stats, which reads them
  through figures.read_figures as the exporter does; its `fidelity` is the profile-fidelity
  report of the files, apor/fidelity.py); a fidelity chart, when there is one, is in the manifest;
- README.md, the dataset card, which may be edited after export: its facts, not its bytes. The
  front matter's owned keys (configs, size category, license) are what the files and manifest
  give and its data_files exist; every table the pipeline writes (figures, profiles, modes,
  files, columns) is there under its heading with the same rows; every column is documented.
  Keys, prose, sections and tables added later are accepted;
- croissant.json: what the files give (apor/croissant.py: record sets, distribution sha256).
"""

from __future__ import annotations

import json
import re
from sys import intern  # an id held per placement: one string for its many copies
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import yaml
from pydantic import BaseModel, ValidationError

from apor.card import (
    STATS_VERSION,
    CardFacts,
    card_table_differences,
    card_tables,
    compute_stats,
    front_matter_problems,
    owned_front_matter,
    parquet_columns,
    render_card,
    split_card,
    undocumented_columns,
)
from apor.checks.arrangement import arrangement_problems
from apor.checks.scenarios import ScenarioChecks, Target, VariantArrangements
from apor.config import OWNED_CARD_KEYS, RunConfig
from apor.croissant import croissant
from apor.croissant import description as croissant_description
from apor.dataset import (
    CATALOG_NAMES,
    DatasetLayout,
    PlacementRow,
    iter_records,
    read_row_count,
    read_table,
    schema_diff,
)
from apor.errors import AporError, InputError
from apor.io import arrow_schema, canonical_hash, json_differences, json_type, sha256_file
from apor.models import UNPLACED, Arrangement, Environment, GenerationFailure, canonical_object_id, cyclic_gc_paused
from apor.schema import RAW, profile_id_column, round_half_up


@dataclass(frozen=True, order=True)
class Violation:
    file: str  # path relative to the dataset folder
    row: str | None  # an id (scenario_id, arrangement_id, ...) or "row N"
    message: str

    def __str__(self) -> str:
        return f"{self.file}" + (f" [{self.row}]" if self.row else "") + f": {self.message}"


@cyclic_gc_paused()
def validate_dataset(path: Path | str) -> list[Violation]:
    """Every invariant of the dataset folder `path`; [] when it is sound."""
    return _Validator(Path(path)).run()


_INSTANCE = re.compile(r"^(?P<object>[a-z0-9]+(?:_[a-z0-9]+)*)(?:#(?P<n>[2-9]|[1-9][0-9]+))?$")


#: rows turned into pydantic records at a time (a whole arrangements file of them is ~175 MB at 10x)
RECORD_BATCH_ROWS = 2_048

#: what `_Validator.json_file` returns for a file it could not read as JSON (null is a JSON value)
_UNREADABLE = object()


class _Validator:
    def __init__(self, root: Path):
        self.root = root
        self.layout = DatasetLayout.discover(root)
        self.violations: list[Violation] = []
        self.manifest: dict = {}
        self.run_config: RunConfig | None = None  # the config the manifest records, when it is one
        self.facts: CardFacts | None = None  # what the manifest records, when it is all of the right shape

    @property
    def rule(self) -> str:
        """The scenario rule of the recorded config (APOR's when there is none to read)."""
        return self.run_config.scenario_rule if self.run_config is not None else "apor"

    # -------------------------------------------------------------- plumbing

    def bad(self, path: Path | str, row: str | None, message: str) -> None:
        rel = self.layout.relative(path) if isinstance(path, Path) else path
        self.violations.append(Violation(rel, row, message))

    def json_file(self, path: Path) -> object:
        """The JSON value in `path`, or _UNREADABLE (a violation says why: missing, not JSON)."""
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except OSError:
            self.bad(path, None, "file is missing")
        except ValueError as exc:
            self.bad(path, None, f"not valid JSON ({exc})")
        return _UNREADABLE

    def table(self, path: Path, model: type[BaseModel] | None = None) -> pa.Table | None:
        """The file as a table (None when missing or unreadable), its schema diffed against the
        contract of `model`."""
        if not path.exists():
            self.bad(path, None, "file is missing")
            return None
        try:
            table = read_table(path)
        except InputError as exc:
            self.bad(path, None, exc.message)
            return None
        diff = schema_diff(table.schema, arrow_schema(model)) if model is not None else None
        if diff is not None:
            self.bad(path, None, diff)
        return table

    def records(self, path: Path, table: pa.Table | None, model: type[BaseModel], key: str) -> Iterator[tuple[int, BaseModel]]:
        """(row number, record) for the rows of `table`, converted RECORD_BATCH_ROWS at a time (so
        the records of a whole file never exist at once); a row that is not a valid record is a
        violation and is skipped."""
        for start in range(0, table.num_rows if table is not None else 0, RECORD_BATCH_ROWS):
            for i, row, record in iter_records(table.slice(start, RECORD_BATCH_ROWS), model):
                i += start
                if isinstance(record, ValidationError):
                    first = record.errors()[0]
                    where = ".".join(str(p) for p in first["loc"])
                    self.bad(path, str(row.get(key) or f"row {i}"), f"invalid row: {where}: {first['msg']}")
                    continue
                for name in model.model_computed_fields:
                    if name in row and row[name] != getattr(record, name):
                        self.bad(path, getattr(record, key), f"{name} is {row[name]}, the placements give {getattr(record, name)}")
                yield i, record

    def unique(self, path: Path, ids: Iterable[str], what: str) -> None:
        for i, n in Counter(ids).items():
            if n > 1:
                self.bad(path, i, f"duplicate {what}")

    # -------------------------------------------------------------- run

    def run(self) -> list[Violation]:
        if not self.root.is_dir():
            return [Violation(str(self.root.name), None, "dataset folder not found")]
        self.check_manifest()
        lay = self.layout
        profiles_t = self.table(lay.profiles)
        users_t = self.table(lay.users)
        env_t = self.table(lay.environments, Environment)
        fail_t = self.table(lay.failures, GenerationFailure)
        catalog = {n: self.table(lay.catalog(n)) for n in CATALOG_NAMES}
        self.envs = {e.env_id: e for _, e in self.records(lay.environments, env_t, Environment, "env_id")}
        self.check_ids(profiles_t, users_t, env_t, catalog)
        self.arrangements = {variant: self.check_arrangements(variant, catalog) for variant in (RAW, lay.reduced_variant)}
        self.check_failures(fail_t)
        self.check_reduction()
        scenarios = ScenarioChecks(lay, self.rule, self.envs, self.bad)
        for variant in lay.variants:
            scenarios.check_variant(variant, self.arrangements[variant])
        scenarios.check_cross_variant()
        del scenarios, self.arrangements  # light as they are, not held while the statistics are recomputed
        self.check_stats_and_card()
        return sorted(set(self.violations), key=self.violations.index)

    # -------------------------------------------------------------- manifest

    def check_manifest(self) -> None:
        """manifest.json of any shape: every field of the wrong type is a violation naming it,
        never an exception (the rest of the validator reads only what passed here)."""
        lay = self.layout
        manifest = self.json_file(lay.manifest)
        if manifest is _UNREADABLE:
            return
        if not isinstance(manifest, dict):
            self.bad(lay.manifest, None, f"is a JSON {json_type(manifest)}, not an object")
            return
        self.manifest = manifest
        self.check_recorded_facts()
        if manifest.get("variants") != list(lay.variants):
            self.bad(lay.manifest, "variants", f"is {manifest.get('variants')!r}, not {list(lay.variants)!r}")
        if manifest.get("evaluation_variant") != lay.reduced_variant:
            self.bad(lay.manifest, "evaluation_variant", f"is {manifest.get('evaluation_variant')!r}, not {lay.reduced_variant!r}")
        files = manifest.get("files")
        if not isinstance(files, dict):
            self.bad(lay.manifest, "files", "no file list (an object: path -> sha256, bytes, rows)")
            return
        for rel, info in sorted(files.items()):
            path = self.root / rel
            if Path(rel).is_absolute() or ".." in Path(rel).parts:
                self.bad(lay.manifest, rel, "is not a path inside the dataset folder")
                continue
            if not isinstance(info, dict):
                self.bad(lay.manifest, rel, f"entry is a JSON {json_type(info)}, not an object with sha256, bytes and rows")
                continue
            if not path.is_file():
                self.bad(lay.manifest, rel, "listed file is missing")
                continue
            if info.get("sha256") != sha256_file(path):
                self.bad(lay.manifest, rel, "sha256 does not match the file")
            if info.get("bytes") != path.stat().st_size:
                self.bad(lay.manifest, rel, f"size {info.get('bytes')} != {path.stat().st_size} bytes on disk")
            if path.suffix == ".parquet":
                try:
                    rows = read_row_count(path)
                except InputError:
                    continue  # reported when the file is read
                if info.get("rows") != rows:
                    self.bad(lay.manifest, rel, f"rows {info.get('rows')} != {rows} in the file")
        required = [lay.relative(p) for p in lay.data_files()] + [lay.relative(lay.stats), lay.relative(lay.croissant)]
        for rel in required:
            if rel not in files:
                self.bad(lay.manifest, rel, "file is not listed")
        for path in sorted(self.root.rglob("*")):
            rel = path.relative_to(self.root).as_posix()
            # run logs, reviews and the Hub's tooling are not data; README.md is the editable card,
            # checked for its facts
            if path.is_dir() or path in (lay.manifest, lay.readme) or lay.is_non_data(path) or lay.is_hub_tooling(path):
                continue
            if rel not in files and rel not in required:
                self.bad(lay.manifest, rel, "file in the folder is not listed (stale or foreign?)")

    def check_recorded_facts(self) -> None:
        """The config (a run config whose sha256 is config_hash, naming the dataset) and the LLM
        record the manifest holds; `self.run_config` and `self.facts` are set only when they are
        sound, since the reduction is checked against the one and the card and croissant.json are
        rendered again from the other."""
        lay, manifest = self.layout, self.manifest
        config = manifest.get("config")
        if not isinstance(config, dict):
            self.bad(lay.manifest, "config", "no config recorded")
            return
        if canonical_hash(config) != manifest.get("config_hash"):
            self.bad(lay.manifest, "config_hash", "is not the sha256 of the canonical config recorded beside it")
        if manifest.get("name") != config.get("name"):
            self.bad(lay.manifest, "name", f"is {manifest.get('name')!r}, the config recorded beside it names {config.get('name')!r}")
        try:
            self.run_config = RunConfig.model_validate(config)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"])
            self.bad(lay.manifest, "config", f"not a run config this version reads: {where}: {first['msg']}")
            return
        if not isinstance(manifest.get("llm"), dict):
            self.bad(lay.manifest, "llm", "no LLM record (an object with model and dialect)")
            return
        try:
            self.facts = CardFacts.from_manifest(manifest)
        except ValueError as exc:  # the record names a URL
            self.bad(lay.manifest, "llm", str(exc))

    # -------------------------------------------------------------- identifiers

    def check_ids(self, profiles_t, users_t, env_t, catalog) -> None:
        lay = self.layout
        profile_ids: set[str] = set()
        if profiles_t is not None:
            col = profile_id_column(profiles_t.column_names)
            if col is None:
                self.bad(lay.profiles, None, "no id column")
            else:
                ids = profiles_t.column(col).to_pylist()
                self.unique(lay.profiles, ids, "profile id")
                profile_ids = set(ids)
        self.users: dict[str, dict] = {}
        if users_t is not None:
            missing = {"user_id", "profile_id", "index"} - set(users_t.column_names)
            if missing:
                self.bad(lay.users, None, f"missing columns {sorted(missing)}")
            else:
                rows = users_t.to_pylist()
                self.unique(lay.users, (u["user_id"] for u in rows), "user_id")
                for u in rows:
                    self.users[u["user_id"]] = u
                    if u["profile_id"] not in profile_ids:
                        self.bad(lay.users, u["user_id"], f"unknown profile {u['profile_id']}")
                    if u["user_id"] != f"{u['profile_id']}-{u['index']}":
                        self.bad(lay.users, u["user_id"], f"user_id is not <profile_id>-<index> ({u['profile_id']}-{u['index']})")
        if env_t is not None:
            self.unique(lay.environments, env_t.column("env_id").to_pylist(), "env_id")
        furniture = self._catalog_ids(catalog, "furniture", "furniture_id")
        surfaces = self._catalog_ids(catalog, "surfaces", "surface_id")
        for env in self.envs.values():
            user = self.users.get(env.user_id)
            if user is None:
                self.bad(lay.environments, env.env_id, f"unknown user {env.user_id}")
            elif user["profile_id"] != env.profile_id:
                self.bad(lay.environments, env.env_id, f"profile {env.profile_id} but its user has {user['profile_id']}")
            if env.env_id != f"{env.user_id}-{env.room}":
                self.bad(lay.environments, env.env_id, f"env_id is not <user_id>-<room> ({env.user_id}-{env.room})")
            if UNPLACED in env.surface_ids:
                self.bad(lay.environments, env.env_id, "UNPLACED is listed among the real surfaces")
            if len(set(env.surface_ids)) != len(env.surface_ids):
                self.bad(lay.environments, env.env_id, "a surface is listed twice")
            for s in env.surface_ids:
                if s != UNPLACED and s.split(".", 1)[0] not in env.furniture_ids:
                    self.bad(lay.environments, env.env_id, f"surface {s} is not on one of its furniture pieces")
                if surfaces is not None and s not in surfaces:
                    self.bad(lay.environments, env.env_id, f"surface {s} is not in catalog/surfaces")
            for f in env.furniture_ids if furniture is not None else ():
                if f not in furniture:
                    self.bad(lay.environments, env.env_id, f"furniture {f} is not in catalog/furniture")

    def _catalog_ids(self, catalog: dict, name: str, column: str) -> set[str] | None:
        table = catalog.get(name)
        if table is None or column not in table.column_names:
            return None
        return set(table.column(column).to_pylist())

    # -------------------------------------------------------------- arrangements

    def check_arrangements(self, variant: str, catalog: dict) -> VariantArrangements:
        """The arrangements file of `variant`: its rows, how each fits its environment
        (arrangement_problems) and its ids; its valid rows as light Targets, record by record."""
        path = self.layout.arrangements(variant)
        table = self.table(path, Arrangement)
        found = VariantArrangements(table.column("placements") if table is not None and "placements" in table.column_names else None)
        objects = self._catalog_ids(catalog, "objects", "object_id")
        own: list[tuple[str, str]] = []  # (arrangement_id, problem) of its ids, said after those of its environment

        def records() -> Iterator[Arrangement]:
            for i, a in self.records(path, table, Arrangement, "arrangement_id"):
                own.extend(self.id_problems(a, objects))
                found.add(i, Target(a.arrangement_id, a.env_id, a.index,
                                    tuple(PlacementRow(*map(intern, (p.instance_id, p.object_id, p.surface_id))) for p in a.placements),
                                    a.model_dump(exclude={"placements", *Arrangement.model_computed_fields})))
                yield a

        for aid, problem in [*arrangement_problems(records(), self.envs), *own]:
            self.bad(path, aid, problem)
        return found.finish()

    def id_problems(self, a: Arrangement, objects: set[str] | None) -> Iterator[tuple[str, str]]:
        """(arrangement_id, problem) for its id, its instances' ids and their objects."""
        if a.arrangement_id != f"{a.env_id}-a{a.index}":
            yield a.arrangement_id, f"arrangement_id is not <env_id>-a<index> ({a.env_id}-a{a.index})"
        for p in a.placements:
            if _INSTANCE.match(p.instance_id) is None:
                yield a.arrangement_id, f"instance id {p.instance_id!r} is not <object_id> or <object_id>#<n>"
            if p.object_id != canonical_object_id(p.instance_id):
                yield a.arrangement_id, f"{p.instance_id} has object_id {p.object_id}"
            if objects is not None and p.object_id not in objects:
                yield a.arrangement_id, f"object {p.object_id} is not in catalog/objects"
            if self.rule == "parsec" and p.surface_id == UNPLACED:
                yield a.arrangement_id, f"{p.instance_id} is UNPLACED, but a PARSEC goal places every object"

    def check_failures(self, fail_t) -> None:
        path = self.layout.failures
        recs = [f for _, f in self.records(path, fail_t, GenerationFailure, "arrangement_id")]
        self.unique(path, (f.arrangement_id for f in recs), "arrangement_id")
        raw = self.arrangements[RAW].targets
        for f in recs:
            env = self.envs.get(f.env_id)
            if env is None:
                self.bad(path, f.arrangement_id, f"unknown environment {f.env_id}")
            elif (f.user_id, f.profile_id, f.room) != (env.user_id, env.profile_id, env.room):
                self.bad(path, f.arrangement_id, "user/profile/room differ from its environment")
            if f.arrangement_id != f"{f.env_id}-a{f.index}":
                self.bad(path, f.arrangement_id, "arrangement_id is not <env_id>-a<index>")
            if f.arrangement_id in raw:
                self.bad(path, f.arrangement_id, "recorded as failed but present in arrangements/raw.parquet")
            if not f.reasons:
                self.bad(path, f.arrangement_id, "no reason recorded")

    # -------------------------------------------------------------- reduction

    def check_reduction(self) -> None:
        variant = self.layout.reduced_variant
        path = self.layout.arrangements(variant)
        ratio = self.run_config.abstention_ratio if self.run_config is not None else None  # None: said in check_manifest
        raw, reduced = self.arrangements[RAW].targets, self.arrangements[variant].targets
        for aid in sorted(set(raw) ^ set(reduced)):
            where = "raw only" if aid in raw else f"{variant} only"
            self.bad(path, aid, f"arrangement in {where}")
        for aid in sorted(set(raw) & set(reduced)):
            r, d = raw[aid], reduced[aid]
            if r.other_fields != d.other_fields:
                self.bad(path, aid, "fields other than placements differ from raw")
            if [p for p in r.placements if p.surface_id != UNPLACED] != [p for p in d.placements if p.surface_id != UNPLACED]:
                self.bad(path, aid, "placed objects differ from raw")
            raw_unplaced = [p for p in r.placements if p.surface_id == UNPLACED]
            kept = [p for p in d.placements if p.surface_id == UNPLACED]
            it = iter(r.placements)
            if not all(any(p == q for q in it) for p in d.placements):
                self.bad(path, aid, "placements are not a subsequence of raw (order or content changed)")
            elif ratio is not None and len(kept) != round_half_up(ratio, len(raw_unplaced)):
                self.bad(
                    path, aid,
                    f"keeps {len(kept)} of {len(raw_unplaced)} unplaced objects, expected "
                    f"round_half_up({ratio} * {len(raw_unplaced)}) = {round_half_up(ratio, len(raw_unplaced))}",
                )

    # -------------------------------------------------------------- stats and card

    def check_stats_and_card(self) -> None:
        lay = self.layout
        if not all(p.exists() for p in lay.data_files()):
            return  # missing files reported above; the stats cannot be recomputed
        try:
            stats = compute_stats(lay)
        except (OSError, pa.ArrowException, KeyError, TypeError, AporError) as exc:
            self.bad(lay.stats, None, f"cannot recompute the statistics from the files ({exc})")
            return
        written = self.json_file(lay.stats)
        if isinstance(written, dict) and written.get("stats_version") != STATS_VERSION:
            # An older layout differs in every moved key: one line saying what to do, not dozens of diffs.
            self.bad(lay.stats, "stats_version", f"is {written.get('stats_version')!r}: a stats.json of an older "
                     f"layout (this apor writes {STATS_VERSION}); export the dataset again (`apor run`)")
        elif written is not _UNREADABLE:
            for key, have, want in json_differences(written, json.loads(json.dumps(stats))):
                self.bad(lay.stats, key, f"is {have!r}, the files give {want!r}")
        for rel, column in undocumented_columns(parquet_columns(lay)):
            self.bad(lay.readme, rel, f"column {column} is not described in the card")
        try:
            card = lay.readme.read_text(encoding="utf-8")
        except OSError:
            self.bad(lay.readme, None, "file is missing")
            return
        try:
            yaml_text, body = split_card(card)
            meta = yaml.safe_load(yaml_text) or {}
        except (ValueError, yaml.YAMLError) as exc:
            self.bad(lay.readme, None, f"front matter: {exc}")
            return
        if not isinstance(meta, dict):
            self.bad(lay.readme, None, "front matter is not a YAML mapping")
            return
        for where, message in front_matter_problems(lay, meta):
            self.bad(lay.readme, where, message)
        facts = self.facts
        if facts is None:  # the manifest's violations say why
            return
        self.check_croissant(croissant(lay, facts, croissant_description(facts, stats)))
        owned = owned_front_matter(lay, stats, facts)
        for key, want in owned.items():
            if meta.get(key) != want:
                self.bad(lay.readme, key, f"front matter {key} is {meta.get(key)!r}, the files give {want!r}")
        for key in OWNED_CARD_KEYS:
            if key in meta and key not in owned:
                self.bad(lay.readme, key, f"front matter {key} is set, but the pipeline owns it and the manifest has none")
        want = card_tables(split_card(render_card(lay, stats=stats, facts=facts))[1])
        for where, message in card_table_differences(card_tables(body), want):
            self.bad(lay.readme, where, message)

    def check_croissant(self, want: dict) -> None:
        """croissant.json is what the files give (the record sets, the distribution's sha256)."""
        lay = self.layout
        have = self.json_file(lay.croissant)
        if have is _UNREADABLE:
            return
        for key, found, expected in json_differences(have, json.loads(json.dumps(want)))[:20]:
            self.bad(lay.croissant, key, f"is {found!r}, the files give {expected!r}")
