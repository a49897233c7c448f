"""`apor import parsec`: read -> build -> write `datasets/<name>/`, all or nothing.

Everything is read, checked and built in memory before the first byte is written (a bad file is
one InputError naming the file and the field, and no folder, lock file or dataset appears), but
the scenarios: a goal of n objects has n of them, each holding the goal and the user's other
arrangements, so they are derived while they are written, one goal's series at a time
(`write_parsec_scenarios`, also the scenario stage of `apor scenarios` and `apor reduce` on a
PARSEC dataset). The folder is written through the exporter's own stages (stages/export.py): a
staging folder beside the dataset, the Parquet files, stats.json, the card, croissant.json and
the manifest (`write_metadata`), the validator (`refuse_violations`) and the atomic swap
(`publish`), under the dataset's lock. `export_dataset` itself derives APOR's scenario modes from the arrangements,
so PARSEC's scenarios (scenarios.py) are written here instead.

PARSEC has no abstention: the reduced variant is abstention ratio 0 (`reduced0`), the same
arrangements and scenarios as raw (no goal holds UNPLACED, so there is nothing to reduce).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from apor.card import CardFacts, llm_record
from apor.config import RunConfig
from apor.dataset import CATALOG_NAMES, DatasetLayout
from apor.errors import AporError, InputError
from apor.io import arrow_schema, records_table, write_parquet, write_parquet_parts
from apor.locking import dataset_lock
from apor.models import ROOMS, Arrangement, Environment, GenerationFailure, Profile, Scenario, User
from apor.outputs import refuse_unsafe_output
from apor.parsec.build import AUTHOR, COMPLEXITY_DOC, PROFILE_ID, World, build_world
from apor.parsec.labels import read_labels
from apor.parsec.reader import passing_users, read_users
from apor.parsec.scenarios import removal_series
from apor.schema import RAW
from apor.stages.scenarios import canonical_order
from apor.stages.export import (
    ensure_replaceable,
    publish,
    refuse_violations,
    staging_folder,
    write_metadata,
)

#: PARSEC's own seed (utils/constants.py SEED)
DEFAULT_SEED = 42
NO_ABSTENTION = 0.0
CARD_METADATA = {
    "pretty_name": "PARSEC in APOR's layout",
    "annotations_creators": ["crowdsourced"],
    "source_datasets": ["extended|parsec"],
    "tags": ["robotics", "object-rearrangement", "personalization", "parsec", "crowdsourced"],
}


@dataclass(frozen=True)
class ImportResult:
    path: Path
    users: int  # users imported (after the user log)
    users_left_out: int  # by the user log
    arrangements: int  # kept by PARSEC's filter
    dropped: int  # left out by the filter (failures.parquet)
    scenarios: int


def import_parsec(
    users_dir: Path, labels_dir: Path, *, name: str = "parsec", user_log: Path | None = None,
    seed: int = DEFAULT_SEED, datasets_dir: Path = Path("datasets"),
) -> ImportResult:
    """Import PARSEC's per-user files into `datasets_dir/<name>` (see the module docstring)."""
    config = _config(name, seed, datasets_dir)
    refuse_unsafe_output(config.dataset_dir, "--name", replaces_folder=True,
                         reads={"USERS_DIR": users_dir, "--labels": labels_dir, "--user-log": user_log})
    labels = read_labels(labels_dir)
    users = read_users(users_dir, labels)
    left_out = 0
    if user_log is not None:
        passed = passing_users(user_log)
        kept = [u for u in users if u.turk_id in passed]
        left_out = len(users) - len(kept)
        users = kept
        if not users:
            raise InputError(user_log, "ACQ", f"no user of {users_dir} passed the attention check (and eligible_users.txt)")
    world = build_world(labels, users)
    rooms = sorted({e.room for e in world.environments}, key=ROOMS.index)
    config = config.model_copy(update={"users_per_profile": len(world.users), "rooms": rooms})
    scenarios = write_dataset(config, world)
    return ImportResult(config.dataset_dir, len(world.users), left_out, len(world.arrangements), len(world.dropped),
                        scenarios)


def _config(name: str, seed: int, datasets_dir: Path) -> RunConfig:
    """The run config the manifest records: the name, the seed, one profile, no abstention."""
    try:
        config = RunConfig(name=name, seed=seed, profiles=[PROFILE_ID], abstention_ratio=NO_ABSTENTION,
                           scenario_rule="parsec", license="unknown", card_metadata=CARD_METADATA)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise AporError(f"--{first['loc'][0]}: {first['msg']}") from None
    return config.model_copy(update={"paths": config.paths.model_copy(update={"datasets": Path(datasets_dir)})})


def write_dataset(config: RunConfig, world: World) -> int:
    """Write, validate and swap in the folder `config.dataset_dir`; DataInvalid (nothing changed)
    when the validator finds a violation. Returns the evaluation variant's scenario count."""
    dest = config.dataset_dir
    facts = CardFacts.from_config(config, llm_record(AUTHOR), COMPLEXITY_DOC)
    with dataset_lock(dest), staging_folder(dest) as tmp:
        ensure_replaceable(DatasetLayout(dest, config.reduced_variant))
        layout = DatasetLayout(tmp, config.reduced_variant)
        for name in CATALOG_NAMES:
            write_parquet(world.catalog[name], layout.catalog(name))
        write_parquet(records_table([world.profile], Profile), layout.profiles)
        write_parquet(records_table(world.users, User), layout.users)
        write_parquet(records_table(world.environments, Environment), layout.environments)
        write_parquet(records_table(world.dropped, GenerationFailure), layout.failures)
        for variant in (RAW, config.reduced_variant):  # no UNPLACED to reduce: the same arrangements
            write_parquet(records_table(canonical_order(world.arrangements), Arrangement), layout.arrangements(variant))
        written = {variant: write_parsec_scenarios(layout, variant, world.arrangements, world.environments, config.seed)
                   for variant in layout.variants}
        write_metadata(layout, facts)
        refuse_violations(tmp, dest)
        publish(tmp, dest)
    return written[config.reduced_variant][0]  # (clean, errors)


def write_parsec_scenarios(
    layout: DatasetLayout, variant: str, arrangements: Sequence[Arrangement], environments: Sequence[Environment],
    seed: int,
) -> tuple[int, int]:
    """PARSEC's scenarios of one variant into `layout`, one goal's removal series in memory at a
    time: (clean, errors) rows written, errors always 0 (export.write_scenarios' counterpart)."""
    series = (records_table(goal_series, Scenario)
              for goal_series in removal_series(arrangements, environments, variant, seed))
    clean = write_parquet_parts(series, arrow_schema(Scenario), layout.scenarios(variant, "clean"))
    write_parquet(records_table([], Scenario), layout.scenarios(variant, "errors"))
    return clean, 0
