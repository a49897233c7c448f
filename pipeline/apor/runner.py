"""Stage runners: read a stage's inputs from disk, call the pure stage functions, write outputs.

This is the I/O edge between the CLI and the stages. Every runner validates all of its inputs
before it writes anything, so bad input never leaves partial output behind.
"""

from __future__ import annotations

import asyncio
import json
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import pyarrow as pa
import yaml
from pydantic import ValidationError

from apor.card import CardFacts, llm_record
from apor.config import PUBLICATION_SETTINGS, LLMSettings, RunConfig
from apor.dataset import DatasetLayout, read_arrangements, read_environments, read_table
from apor.errors import AporError, InputError
from apor.inputs import LLM_OBJECTS_FILE, Catalog, check_run_rules, load_catalog, load_model, load_profiles
from apor.io import check_writable, records_table, write_parquet, write_text
from apor.locking import dataset_lock
from apor.llm.client import LLMClient
from apor.llm.prompts import PromptLibrary
from apor.models import Arrangement, Environment, GenerationFailure, ObjectsFile, Profile, User, display_model
from apor.parsec.runner import write_parsec_scenarios
from apor.progress import progress_bar
from apor.schema import RAW, SPLITS
from apor.stages.catalogs import Expansion, catalog_tables, expand_catalog
from apor.stages.environments import COMPLEXITY_DOC, build_environments, build_users
from apor.stages.abstention import reduce_all
from apor.stages.export import (
    ExportResult,
    ensure_replaceable,
    export_dataset,
    recover_interrupted_swap,
    restage_dataset,
    write_scenarios,
)
from apor.stages.scenarios import canonical_order
from apor.stages.generate import ArrangementGenerator, EnvironmentTask, GenerationResult, generate_arrangements

#: One variant's scenarios into a layout, from its arrangements, the environments and the seed:
#: the (clean, errors) rows written.
ScenarioWriter = Callable[[DatasetLayout, str, Sequence[Arrangement], Sequence[Environment], int], tuple[int, int]]
#: The scenario stage of each scenario rule (a dataset's config.scenario_rule): APOR's modes, or
#: PARSEC's removal series on a dataset of `apor import parsec`, so that `apor reduce` and
#: `apor scenarios` build the scenarios its validator holds it to.
SCENARIO_WRITERS: dict[str, ScenarioWriter] = {"apor": write_scenarios, "parsec": write_parsec_scenarios}


@dataclass(frozen=True)
class Inputs:
    catalog: Catalog
    profiles: list[Profile]


def load_inputs(config: RunConfig) -> Inputs:
    """The validated catalogs and the run's profiles (raises InputError naming file and field)."""
    catalog = load_catalog(config.path("catalogs"))
    profiles = load_profiles(config.path("profiles"), config.profiles)
    check_run_rules(
        catalog, profiles, rooms=config.rooms, catalogs_dir=config.path("catalogs"), profiles_dir=config.path("profiles")
    )
    return Inputs(catalog=catalog, profiles=profiles)


def run_catalogs(config: RunConfig) -> dict[str, int]:
    inputs = load_inputs(config)
    tables = catalog_tables(inputs.catalog)
    layout = DatasetLayout.from_config(config)
    with dataset_lock(config.dataset_dir):
        for name, table in tables.items():
            write_parquet(table, layout.catalog(name))
    return {name: table.num_rows for name, table in tables.items()}


@dataclass(frozen=True)
class World:
    """Everything stage 2 decides: who the users are and what their rooms look like."""

    inputs: Inputs
    users: list[User]
    environments: list[Environment]


def build_world(config: RunConfig) -> World:
    inputs = load_inputs(config)
    users = build_users(inputs.profiles, config.users_per_profile)
    environments = build_environments(users, config.rooms, inputs.catalog, config.seed)
    return World(inputs=inputs, users=users, environments=environments)


def run_environments(config: RunConfig) -> dict[str, int]:
    world = build_world(config)
    layout = DatasetLayout.from_config(config)
    with dataset_lock(config.dataset_dir):
        write_parquet(records_table(world.inputs.profiles, Profile), layout.profiles)
        write_parquet(records_table(world.users, User), layout.users)
        write_parquet(records_table(world.environments, Environment), layout.environments)
    return {"profiles": len(world.inputs.profiles), "users": len(world.users), "environments": len(world.environments)}


# ---------------------------------------------------------------- stage 3: generation


@dataclass(frozen=True)
class Generated:
    result: GenerationResult
    llm_info: dict[str, str]


def llm_info(result: GenerationResult, settings: LLMSettings) -> dict[str, str]:
    """Which model and dialect produced the data (from provenance, so a cached rerun reports the
    same): `model` is the one asked for; `served_model` is added when the server said it
    answered with another (provenance holds what it said)."""
    served = sorted({a.provenance.model for a in result.arrangements})
    dialects = sorted({a.provenance.dialect for a in result.arrangements})
    # Nothing asked (no task): the configured model; a remote one named nowhere is "unknown".
    asked = result.requested_model or settings.model or ("unknown" if settings.base_urls else settings.embedded_model)
    info = {
        "model": display_model(asked),
        "dialect": ", ".join(dialects) or settings.dialect,
        "endpoint": "remote OpenAI-compatible server" if settings.base_urls else "embedded llama.cpp server",
    }
    if served and served != [info["model"]]:
        info["served_model"] = ", ".join(served)
    return info


async def _generate(config: RunConfig, world: World, progress: bool) -> GenerationResult:
    profiles = {p.id: p for p in world.inputs.profiles}
    users = {u.user_id: u for u in world.users}
    tasks = [EnvironmentTask(e, users[e.user_id], profiles[e.profile_id]) for e in world.environments]
    async with LLMClient.open(config.llm, config.path("cache")) as client:
        generator = ArrangementGenerator(config, world.inputs.catalog, client)
        total = len(tasks) * config.generation.arrangements_per_env
        with progress_bar("arrangements", total, client.stats.as_dict, progress) as advance:
            return await generate_arrangements(generator, tasks, lambda outcome, timing: advance(
                isinstance(outcome, GenerationFailure), cached=timing.requests_cached == timing.requests_total))


def generate(config: RunConfig, progress: bool = True, world: World | None = None) -> Generated:
    """Stage 3 for the run's world (built here unless given); the caller holds the dataset's lock.
    The output and cache folders are checked writable first, so a read-only or full disk fails
    before any request."""
    world = world or build_world(config)
    check_writable(config.dataset_dir.parent)
    check_writable(config.path("cache").parent)
    result = asyncio.run(_generate(config, world, progress))
    return Generated(result=result, llm_info=llm_info(result, config.llm))


def write_generation_log(result: GenerationResult, path: Path) -> None:
    """Wall-clock timing per arrangement: a log, not data (it differs between runs), so it lives
    under logs/ and is left out of the manifest's reproducible files."""
    write_parquet(
        pa.Table.from_pylist([asdict(t) for t in result.timings], schema=TIMING_SCHEMA),
        path,
    )


TIMING_SCHEMA = pa.schema(
    [("arrangement_id", pa.string()), ("latency_s", pa.float64()), ("requests_cached", pa.int64()), ("requests_total", pa.int64())]
)


def run_generate(config: RunConfig, progress: bool = True) -> dict[str, int]:
    world = build_world(config)  # bad input is refused before the lock file is made
    with dataset_lock(config.dataset_dir):
        generated = generate(config, progress, world)
        layout = DatasetLayout.from_config(config)
        write_parquet(records_table(generated.result.arrangements, Arrangement), layout.arrangements("raw"))
        write_parquet(records_table(generated.result.failures, GenerationFailure), layout.failures)
        write_generation_log(generated.result, layout.generation_log)
    return {"arrangements": len(generated.result.arrangements), "failures": len(generated.result.failures)}


# ---------------------------------------------------------------- stages 4-5 on an existing dataset folder


def _require(path: Path, hint: str) -> None:
    if not path.exists():
        raise AporError(f"{path} not found; {hint}")


def run_reduce(config: RunConfig) -> dict[str, int | str]:
    """`apor reduce`: arrangements/raw.parquet -> arrangements/<reduced>.parquet at the config's
    abstention ratio. On an exported dataset the scenarios of both variants, which derive from the
    arrangements, are built again with it, so the dataset stays consistent (see `_apply_stage`);
    `dataset` in the result says what happened to the folder."""
    with dataset_lock(config.dataset_dir):  # first: another run may be rewriting what is required
        current = _current_layout(config)
        _require(current.arrangements(RAW), "generate the arrangements first (`apor generate` or `apor run`)")
        if current.holds_manifest():  # its scenarios are built again too
            _require(current.environments, "rebuild the dataset with `apor run`")
        facts = _stage_facts(current, config)
        write_rule_scenarios = _scenario_writer(facts)
        raw = canonical_order(read_arrangements(current, RAW))
        reduced = reduce_all(raw, config.abstention_ratio, config.seed)
        target = DatasetLayout(current.root, config.reduced_variant)

        def build(layout: DatasetLayout) -> None:
            write_parquet(records_table(reduced, Arrangement), layout.arrangements(layout.reduced_variant))
            if current.holds_manifest():
                envs = read_environments(current)
                for variant, arrangements in ((layout.reduced_variant, reduced), (RAW, raw)):
                    write_rule_scenarios(layout, variant, arrangements, envs, config.seed)

        rebuilt = [current.arrangements(current.reduced_variant), current.root / "scenarios"] \
            if current.holds_manifest() else [target.arrangements(target.reduced_variant)]
        outcome = _apply_stage(current, target, facts, rebuilt, build)
    return {
        "arrangements": len(reduced),
        "unplaced_raw": sum(a.n_unplaced for a in raw),
        "unplaced_kept": sum(a.n_unplaced for a in reduced),
        "dataset": outcome,
    }


def run_scenarios(config: RunConfig) -> dict[str, int | str]:
    """`apor scenarios`: environments + arrangements of both variants -> scenarios/<variant>/{clean,errors}."""
    counts: dict[str, int | str] = {}
    with dataset_lock(config.dataset_dir):  # first: another run may be rewriting what is required
        current = _current_layout(config)
        if current.reduced_variant != config.reduced_variant:
            raise AporError(
                f"{current.root} holds the {current.reduced_variant} variant, the config asks for "
                f"{config.reduced_variant} (abstention_ratio {config.abstention_ratio}); run `apor reduce` "
                "first, which builds its scenarios too"
            )
        _require(current.environments, "build the environments first (`apor environments`)")
        _require(current.arrangements(RAW), "generate the arrangements first (`apor generate` or `apor run`)")
        _require(current.arrangements(current.reduced_variant), "run `apor reduce` first")
        facts = _stage_facts(current, config)
        write_rule_scenarios = _scenario_writer(facts)

        def build(layout: DatasetLayout) -> None:
            envs = read_environments(current)
            for variant in layout.variants:
                arrangements = read_arrangements(current, variant)
                clean, errors = write_rule_scenarios(layout, variant, arrangements, envs, config.seed)
                counts[f"{variant}_clean"], counts[f"{variant}_errors"] = clean, errors

        rebuilt = [current.root / "scenarios"] if current.holds_manifest() else \
            [current.scenarios(v, split) for v in current.variants for split in SPLITS]
        counts["dataset"] = _apply_stage(current, current, facts, rebuilt, build)
    return counts


def _current_layout(config: RunConfig) -> DatasetLayout:
    """The dataset folder as it is: an exported one's layout from its manifest (its reduced variant
    may differ from the config's), else the config's. Cleans up after an interrupted swap first."""
    recover_interrupted_swap(config.dataset_dir)
    configured = DatasetLayout.from_config(config)
    return DatasetLayout.discover(config.dataset_dir) if configured.holds_manifest() else configured


def _stage_facts(current: DatasetLayout, config: RunConfig) -> CardFacts:
    """What the card and manifest record after a standalone stage. An exported dataset keeps what
    its manifest records (the config that generated it, the LLM record, the complexity formula):
    the stage changes only the abstention ratio, so the shell's APOR_LLM_MODEL, or any other setting
    the stage does not use, never changes the record or its hash; the license and card metadata
    come from the config. A seed other than the recorded one is refused: the stage would mix two
    configs' draws. Before the first export the record is the config's, the model the one the
    arrangements' provenance names."""
    if not current.holds_manifest():
        return CardFacts.from_config(config, llm_record(_provenance_llm(current)), COMPLEXITY_DOC)
    manifest = json.loads(current.manifest.read_text(encoding="utf-8"))
    try:
        recorded = RunConfig.model_validate(manifest["config"])
    except (KeyError, TypeError, ValidationError):
        raise AporError(f"{current.manifest}: its config is not one this version reads; rebuild the dataset with "
                        "`apor run`") from None
    if recorded.config_hash() != manifest.get("config_hash"):
        raise AporError(f"{current.manifest}: its config does not give its config_hash; rebuild the dataset with `apor run`")
    if recorded.seed != config.seed:
        raise AporError(f"{current.root} was generated with seed {recorded.seed}, the config has {config.seed}; "
                        "a stage cannot mix the two: rebuild the dataset with `apor run`")
    publication = {name: getattr(config, name) for name in PUBLICATION_SETTINGS}
    recorded = recorded.model_copy(update={"abstention_ratio": config.abstention_ratio, **publication})
    return CardFacts.from_config(recorded, llm_record(manifest.get("llm")), str(manifest.get("complexity_formula")))


def _scenario_writer(facts: CardFacts) -> ScenarioWriter:
    """The scenario stage of the rule the dataset's recorded config names (SCENARIO_WRITERS)."""
    return SCENARIO_WRITERS[facts.config.get("scenario_rule", "apor")]


def _provenance_llm(layout: DatasetLayout) -> dict[str, str]:
    """The (model, dialect) most arrangements were generated with."""
    prov = read_table(layout.arrangements(RAW), ["provenance"]).column("provenance").to_pylist()
    pairs = Counter((p["model"], p["dialect"]) for p in prov)
    model, dialect = pairs.most_common(1)[0][0] if pairs else ("unknown", "unknown")
    return {"model": model, "dialect": dialect}


def _apply_stage(current: DatasetLayout, target: DatasetLayout, facts: CardFacts, rebuilt: Sequence[Path],
                 build: Callable[[DatasetLayout], None]) -> str:
    """Write a standalone stage's files and say what happened to the folder. An exported dataset,
    or a stage folder this stage completes, is replaced all at once with its metadata and only if
    it validates (export.restage_dataset): `unchanged` or `rewrote <files>`; a stop leaves it as it
    was. A stage folder still missing files is written into in place, each file atomically."""
    rest = [p for p in target.data_files() if p not in rebuilt]
    if current.holds_manifest() or all(p.exists() for p in rest):
        restaged = restage_dataset(current, target.reduced_variant, facts, [current.relative(p) for p in rebuilt], build)
        return restaged.summary
    build(target)
    return "wrote " + ", ".join(target.relative(p) for p in rebuilt) + " (not yet a complete dataset: no manifest)"


# ---------------------------------------------------------------- everything: `apor run`


def run_all(config: RunConfig, progress: bool = True) -> ExportResult:
    """Every stage from the curated inputs to the exported dataset folder, swapped in atomically,
    under the dataset's lock; a folder the export may not replace is refused before generation."""
    world = build_world(config)  # bad input is refused before the lock file is made
    with dataset_lock(config.dataset_dir):
        ensure_replaceable(DatasetLayout.from_config(config))
        return _generate_and_export(config, world, progress)


def _generate_and_export(config: RunConfig, world: World, progress: bool) -> ExportResult:
    generated = generate(config, progress, world)
    result = export_dataset(
        config.dataset_dir,
        config=config,
        catalog=catalog_tables(world.inputs.catalog),
        profiles=world.inputs.profiles,
        users=world.users,
        environments=world.environments,
        arrangements=generated.result.arrangements,
        failures=generated.result.failures,
        llm=generated.llm_info,
        complexity_doc=COMPLEXITY_DOC,
    )
    write_generation_log(generated.result, DatasetLayout.from_config(config).generation_log)
    return result


# ---------------------------------------------------------------- catalog expansion


async def _expand(config: RunConfig, profile_id: str, count: int) -> Expansion:
    inputs = load_inputs(config)
    profile = next((p for p in inputs.profiles if p.id == profile_id), None)
    if profile is None:
        raise InputError(config.path("profiles"), "profile", f"no profile {profile_id!r}")
    async with LLMClient.open(config.llm, config.path("cache")) as client:
        return await expand_catalog(
            client, PromptLibrary(config.path("prompts")), inputs.catalog, profile, count, config.seed
        )


def run_catalog_expand(config: RunConfig, profile_id: str, count: int) -> Expansion:
    """Append LLM-proposed objects to catalogs/objects_llm.yaml (validated, de-duplicated)."""
    expansion = asyncio.run(_expand(config, profile_id, count))
    if expansion.added:
        path = config.path("catalogs") / LLM_OBJECTS_FILE
        existing = list(load_model(path, ObjectsFile).objects) if path.exists() else []
        objects = [o.model_dump(mode="json", exclude_none=True) for o in [*existing, *expansion.added]]
        header = "# Objects proposed by the LLM (`apor catalog expand`), validated and de-duplicated.\n"
        write_text(header + yaml.safe_dump({"objects": objects}, sort_keys=False, allow_unicode=True), path)
    return expansion
