"""Stage runners: read a stage's inputs from disk, call the pure stage functions, write outputs.

This is the I/O edge between the CLI and the stages. Every runner validates all of its inputs
before it writes anything, so bad input never leaves partial output behind.
"""

from __future__ import annotations

from dataclasses import dataclass

from apor.config import RunConfig
from apor.inputs import Catalog, load_catalog, load_profiles
from apor.io import records_table, write_parquet
from apor.models import Environment, Profile, User
from apor.stages.catalogs import catalog_tables
from apor.stages.environments import build_environments, build_users


@dataclass(frozen=True)
class Inputs:
    catalog: Catalog
    profiles: list[Profile]


def load_inputs(config: RunConfig) -> Inputs:
    """The validated catalogs and the run's profiles (raises InputError naming file and field)."""
    catalog = load_catalog(config.path("catalogs"))
    profiles = load_profiles(config.path("profiles"), config.profiles)
    return Inputs(catalog=catalog, profiles=profiles)


def run_catalogs(config: RunConfig) -> dict[str, int]:
    inputs = load_inputs(config)
    tables = catalog_tables(inputs.catalog)
    for name, table in tables.items():
        write_parquet(table, config.dataset_dir / "catalog" / f"{name}.parquet")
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
    out = config.dataset_dir
    write_parquet(records_table(world.inputs.profiles, Profile), out / "profiles.parquet")
    write_parquet(records_table(world.users, User), out / "users.parquet")
    write_parquet(records_table(world.environments, Environment), out / "environments.parquet")
    return {"profiles": len(world.inputs.profiles), "users": len(world.users), "environments": len(world.environments)}
