"""Dataset invariants (`apor validate DATASET`), checked from the files of the folder alone.

`validate_dataset(path)` returns one `Violation` per problem found (an empty list for a good
dataset): the file, the row (an id where there is one) and what is wrong. What it checks:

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
  and the raw/reduced versions of a scenario share their partial scene;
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
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import yaml
from pydantic import BaseModel, ValidationError

from apor.card import (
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
from apor.config import OWNED_CARD_KEYS, RunConfig
from apor.croissant import croissant
from apor.croissant import description as croissant_description
from apor.dataset import (
    CATALOG_NAMES,
    DatasetLayout,
    ScenarioRow,
    iter_records,
    read_row_count,
    read_scenario_rows,
    read_table,
    schema_diff,
)
from apor.errors import AporError, InputError
from apor.io import arrow_schema, canonical_hash, json_differences, json_type, sha256_file
from apor.models import (
    UNPLACED,
    Arrangement,
    Environment,
    GenerationFailure,
    Placement,
    canonical_object_id,
    cyclic_gc_paused,
)
from apor.schema import (
    MODE_SHAPE,
    PAIRED_MODE,
    RAW,
    SPLITS,
    feasible_modes,
    profile_id_column,
    removed_count,
    removed_mode,
    round_half_up,
    split_of,
)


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

    def records(self, path: Path, table: pa.Table | None, model: type[BaseModel], key: str) -> list:
        """Rows as records; a row that is not a valid record is a violation and is skipped."""
        out: list = []
        if table is None:
            return out
        for i, row, record in iter_records(table, model):
            if isinstance(record, ValidationError):
                first = record.errors()[0]
                where = ".".join(str(p) for p in first["loc"])
                self.bad(path, str(row.get(key) or f"row {i}"), f"invalid row: {where}: {first['msg']}")
                continue
            for name in model.model_computed_fields:
                if name in row and row[name] != getattr(record, name):
                    self.bad(path, getattr(record, key), f"{name} is {row[name]}, the placements give {getattr(record, name)}")
            out.append(record)
        return out

    def scenario_rows(self, path: Path) -> Iterator[ScenarioRow] | None:
        """The rows of a scenario file as light tuples, streamed (None when the file is unusable).

        Scenario files are the bulk of a dataset; validating every nested placement as a pydantic
        record costs several seconds at paper scale. The Arrow schema is checked against the
        contract instead (dataset.scenario_row_batches), nulls and enumerated values row by row
        here, and the history is compared to the arrangements as read."""
        if not path.exists():
            self.bad(path, None, "file is missing")
            return None
        try:
            rows = read_scenario_rows(path)
        except InputError as exc:
            self.bad(path, None, exc.message)
            return None

        def checked() -> Iterator[ScenarioRow]:
            for i, row, light in rows:
                if isinstance(light, ValueError):
                    self.bad(path, str(row.get("scenario_id") or f"row {i}"), f"invalid row: {light}")
                else:
                    yield light

        return checked()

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
        self.envs = {e.env_id: e for e in self.records(lay.environments, env_t, Environment, "env_id")}
        self.check_ids(profiles_t, users_t, env_t, catalog)
        self.arrangements: dict[str, dict[str, Arrangement]] = {}
        for variant in (RAW, lay.reduced_variant):
            path = lay.arrangements(variant)
            table = self.table(path, Arrangement)
            recs = self.records(path, table, Arrangement, "arrangement_id")
            self.arrangements[variant] = {a.arrangement_id: a for a in recs}
            self.check_arrangements(path, recs, catalog)
        self.check_failures(fail_t)
        self.check_reduction()
        self.partials: dict[str, dict[str, tuple[Path, list]]] = {}  # variant -> scenario -> (file, partial)
        for variant in lay.variants:
            self.check_scenarios(variant)
        self.check_cross_variant()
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

    def check_arrangements(self, path: Path, recs: list[Arrangement], catalog: dict) -> None:
        for aid, problem in arrangement_problems(recs, self.envs):
            self.bad(path, aid, problem)
        objects = self._catalog_ids(catalog, "objects", "object_id")
        for a in recs:
            if a.arrangement_id != f"{a.env_id}-a{a.index}":
                self.bad(path, a.arrangement_id, f"arrangement_id is not <env_id>-a<index> ({a.env_id}-a{a.index})")
            for p in a.placements:
                if _INSTANCE.match(p.instance_id) is None:
                    self.bad(path, a.arrangement_id, f"instance id {p.instance_id!r} is not <object_id> or <object_id>#<n>")
                if p.object_id != canonical_object_id(p.instance_id):
                    self.bad(path, a.arrangement_id, f"{p.instance_id} has object_id {p.object_id}")
                if objects is not None and p.object_id not in objects:
                    self.bad(path, a.arrangement_id, f"object {p.object_id} is not in catalog/objects")
                if self.rule == "parsec" and p.surface_id == UNPLACED:
                    self.bad(path, a.arrangement_id, f"{p.instance_id} is UNPLACED, but a PARSEC goal places every object")

    def check_failures(self, fail_t) -> None:
        path = self.layout.failures
        recs = self.records(path, fail_t, GenerationFailure, "arrangement_id")
        self.unique(path, (f.arrangement_id for f in recs), "arrangement_id")
        raw = self.arrangements.get(RAW, {})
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
        raw, reduced = self.arrangements.get(RAW, {}), self.arrangements.get(variant, {})
        for aid in sorted(set(raw) ^ set(reduced)):
            where = "raw only" if aid in raw else f"{variant} only"
            self.bad(path, aid, f"arrangement in {where}")
        for aid in sorted(set(raw) & set(reduced)):
            r, d = raw[aid], reduced[aid]
            derived = {"placements", *Arrangement.model_computed_fields}
            if r.model_dump(exclude=derived) != d.model_dump(exclude=derived):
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

    # -------------------------------------------------------------- scenarios

    def check_scenarios(self, variant: str) -> None:
        lay = self.layout
        arrangements = self.arrangements.get(variant, {})
        by_env: dict[str, list[Arrangement]] = defaultdict(list)
        for a in arrangements.values():
            by_env[a.env_id].append(a)
        for group in by_env.values():
            group.sort(key=lambda a: a.index)
        placements = {aid: [p.model_dump() for p in a.placements] for aid, a in arrangements.items()}
        goals = {aid: [(p.instance_id, p.object_id, p.surface_id) for p in a.placements] for aid, a in arrangements.items()}
        scenarios: dict[str, tuple[Path, ScenarioRow]] = {}
        usable: set[str] = set()
        for split in SPLITS:
            path = lay.scenarios(variant, split)
            recs = self.scenario_rows(path)
            if recs is None:
                continue  # missing, unreadable or not the contract's schema: reported, not checked further
            usable.add(split)
            for s in recs:
                if s.scenario_id in scenarios:
                    self.bad(path, s.scenario_id, "duplicate scenario_id in this variant")
                    continue
                expected_split = split_of(s.mode, self.rule)
                if expected_split is None:
                    self.bad(path, s.scenario_id, f"unknown mode {s.mode!r}")
                    scenarios[s.scenario_id] = (path, s._replace(history=[]))
                    continue
                if expected_split != split:
                    self.bad(path, s.scenario_id, f"mode {s.mode} belongs to the {expected_split} split")
                self.check_scenario(path, s, variant, arrangements, placements, goals, by_env)
                scenarios[s.scenario_id] = (path, s._replace(history=[]))  # checked; drop the bulk
        self.partials[variant] = {sid: (path, s.partial) for sid, (path, s) in scenarios.items()}
        # pairing
        for sid, (path, s) in scenarios.items():
            if s.mode not in PAIRED_MODE:
                continue
            pair_id = f"{s.target_arrangement_id}-{PAIRED_MODE[s.mode]}"
            pair = scenarios.get(pair_id)
            if pair is None:
                self.bad(path, sid, f"its paired scenario {pair_id} is missing")
                continue
            _, c = pair
            if {p.instance_id for p in s.partial} != {p.instance_id for p in c.partial}:
                self.bad(path, sid, f"its in-scene objects differ from those of {pair_id}")
            if s.actionable != c.actionable:
                self.bad(path, sid, f"its actionable objects differ from those of {pair_id}")
        if self.rule == "parsec":
            self.check_removal_series(scenarios)
        # completeness: every feasible mode of every target (schema.feasible_modes, the rule the
        # stage builds by), nothing else
        expected: set[str] = set()
        for env_id, group in by_env.items():
            if len(group) < 2:
                continue
            env = self.envs.get(env_id)
            n_surfaces = len(env.surface_ids) if env is not None else 0
            for a in group:
                n_placed = sum(p.surface_id != UNPLACED for p in a.placements)
                expected.update(f"{a.arrangement_id}-{m}" for m in feasible_modes(len(a.placements), n_placed, n_surfaces, self.rule))
        for sid in sorted(expected - set(scenarios)):
            split = split_of(sid.rsplit("-", 1)[1], self.rule)
            if split in usable:
                self.bad(lay.scenarios(variant, split), sid, "feasible scenario is missing")
        for sid in sorted(set(scenarios) - expected):
            path, s = scenarios[sid]
            if s.target_arrangement_id in arrangements and split_of(s.mode, self.rule) and s.actionable:
                # (one with no actionable object is reported as such by check_scenario)
                self.bad(path, sid, "scenario is not feasible (too few placed objects, or no history)")

    def check_scenario(
        self, path: Path, s: ScenarioRow, variant: str, arrangements: dict, placements: dict, goals: dict, by_env: dict
    ) -> None:
        """One scenario against its target and environment. An independent oracle on purpose: the
        history, partial scene, actionable list and injected errors are derived again here from
        the arrangements, not by calling stages/scenarios.py, so a fault in the stage shows."""
        sid = s.scenario_id
        bad = lambda message: self.bad(path, sid, message)  # noqa: E731
        if s.variant != variant:
            bad(f"variant column is {s.variant!r}, the file is {variant}")
        if sid != f"{s.target_arrangement_id}-{s.mode}":
            bad("scenario_id is not <target_arrangement_id>-<mode>")
        target = arrangements.get(s.target_arrangement_id)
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
        if s.goal != goals[target.arrangement_id]:  # _P tuples == plain tuples field by field
            bad(f"goal differs from the placements of {target.arrangement_id} ({variant})")
        others = [a for a in by_env.get(target.env_id, []) if a.arrangement_id != target.arrangement_id]
        if s.history_ids != [a.arrangement_id for a in others]:
            bad(f"history_ids {s.history_ids} are not the other arrangements of {env.env_id} by index")
        elif s.history != [placements[a.arrangement_id] for a in others]:
            bad("history placements differ from the history arrangements")
        truth = {p.instance_id: p for p in target.placements}
        real = set(env.surface_ids)
        in_scene: dict[str, Placement] = {}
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
        if not actionable:
            bad("no actionable object: nothing to predict, the scenario cannot be scored")
        if actionable != expected_actionable:
            bad("actionable is not the goal objects absent from the partial scene (in goal order)")
        for p in target.placements:
            if p.surface_id == UNPLACED and p.instance_id not in {a for a, _ in actionable}:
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
            if e.instance_id in {a for a, _ in actionable}:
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

    def check_removal_series(self, scenarios: dict[str, tuple[Path, _Row]]) -> None:
        """PARSEC: one removal order per goal, so removed<m> takes out removed<m-1>'s objects and one more."""
        for sid, (path, s) in scenarios.items():
            m = removed_count(s.mode)
            before = scenarios.get(f"{s.target_arrangement_id}-{removed_mode(m - 1)}") if m else None
            if before is not None and not {a.instance_id for a in before[1].actionable} < {a.instance_id for a in s.actionable}:
                self.bad(path, sid, f"does not remove the objects of {before[1].scenario_id} and one more "
                         "(one removal order per goal)")

    def check_cross_variant(self) -> None:
        reduced, raw = (self.partials.get(v, {}) for v in self.layout.variants)
        for sid in sorted(set(reduced) & set(raw)):
            (path, partial), (_, raw_partial) = reduced[sid], raw[sid]
            if partial != raw_partial:
                self.bad(
                    path, sid,
                    "partial scene differs from the raw variant's (the placed objects are the same, so must the choices be)",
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
        if written is not _UNREADABLE:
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
