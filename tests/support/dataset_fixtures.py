"""Small realistic synthetic datasets for the curation/export tests: a furniture and object catalog,
profiles, users, environments and arrangements with random placements (duplicates like mug and
mug#2, some objects UNPLACED), a few generation failures, all from a fixed seed."""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import pyarrow as pa

from apor.config import RunConfig
from apor.models import (
    UNPLACED,
    Arrangement,
    Environment,
    GenerationFailure,
    Placement,
    Profile,
    Provenance,
    User,
)
from apor.stages.export import ExportResult, export_dataset

COMPLEXITY_DOC = "complexity = 0.5 * min(n_surfaces / 20, 1) + 0.5 * (n_pieces - 3) / 3   (test formula)"
LLM = {"model": "test-model-q4", "dialect": "json_schema"}

FURNITURE: dict[str, list[str]] = {
    "counter_a": ["top", "drawer_1", "drawer_2"],
    "cabinet_b": ["shelf_1", "shelf_2", "shelf_3", "inside"],
    "fridge_a": ["shelf_1", "shelf_2", "door_shelf"],
    "bookshelf_c": ["shelf_1", "shelf_2", "shelf_3", "shelf_4"],
    "table_a": ["top"],
    "dresser_b": ["top", "drawer_1", "drawer_2", "drawer_3"],
    "rack_a": ["rack"],
}
OBJECTS = [
    "mug", "plate", "bowl", "fork", "spoon", "knife", "apple", "banana", "bread", "kettle",
    "book", "pen", "notebook", "lamp", "towel", "soap", "toothbrush", "candle", "vase", "remote",
    "phone", "keys", "wallet", "glasses", "scissors", "tape", "stapler", "plant", "clock", "pillow",
]
PROFILES = ["room", "lowreach", "cluttercore"]
ROOMS = ["kitchen", "office"]


def catalog_tables() -> dict[str, pa.Table]:
    objects = pa.Table.from_pylist(
        [
            {"object_id": o, "name": o.title(), "category": "misc", "color": "red", "rooms": ["kitchen"],
             "profiles": [], "source": "curated", "ithor_type": None, "provenance": None}
            for o in OBJECTS
        ],
        schema=pa.schema([
            ("object_id", pa.string()), ("name", pa.string()), ("category", pa.string()), ("color", pa.string()),
            ("rooms", pa.list_(pa.string())), ("profiles", pa.list_(pa.string())), ("source", pa.string()),
            ("ithor_type", pa.string()), ("provenance", pa.string()),
        ]),
    )
    furniture = pa.Table.from_pylist(
        [
            {"furniture_id": f, "type": f[:-2], "variant": f[-1], "description": f"A plain {f[:-2]}.",
             "surface_ids": [f"{f}.{s}" for s in surfaces], "rooms": ROOMS}
            for f, surfaces in FURNITURE.items()
        ]
    )
    surfaces = pa.Table.from_pylist(
        [
            {"surface_id": f"{f}.{s}", "furniture_id": f, "name": s, "kind": "top", "level": "mid", "enclosed": False}
            for f, ss in FURNITURE.items()
            for s in ss
        ]
    )
    return {"objects": objects, "furniture": furniture, "surfaces": surfaces}


def profiles() -> list[Profile]:
    return [
        Profile(
            id=p, name=p.title(), summary=f"The {p} organiser.", description=f"A user who organises by {p} rules.",
            traits=["tidy"], principles=["consistency"], abstention="Leaves unrelated things unplaced.",
        )
        for p in PROFILES
    ]


def users(per_profile: int = 2) -> list[User]:
    return [User(user_id=f"{p}-{n}", profile_id=p, index=n) for p in PROFILES for n in range(1, per_profile + 1)]


def environment(rng: random.Random, user: User, room: str) -> Environment:
    pieces = rng.sample(sorted(FURNITURE), rng.randint(3, 5))
    surface_ids = [f"{f}.{s}" for f in pieces for s in FURNITURE[f]]
    score = round(rng.random(), 6)
    return Environment(
        env_id=f"{user.user_id}-{room}", user_id=user.user_id, profile_id=user.profile_id, room=room,
        furniture_ids=pieces, surface_ids=surface_ids, complexity=score,
        complexity_tercile="low" if score < 1 / 3 else "mid" if score < 2 / 3 else "high",
    )


def random_placements(
    rng: random.Random, surface_ids: list[str], n_objects: int, unplaced_share: float, duplicate_share: float = 0.15
) -> list[Placement]:
    """n_objects instances (a drawn object gets a second instance `x#2` with duplicate_share)."""
    instances: list[tuple[str, str]] = []
    for obj in rng.sample(OBJECTS, len(OBJECTS)):
        if len(instances) >= n_objects:
            break
        instances.append((obj, obj))
        if len(instances) < n_objects and rng.random() < duplicate_share:
            instances.append((f"{obj}#2", obj))
    return [
        Placement(
            instance_id=i, object_id=o, surface_id=UNPLACED if rng.random() < unplaced_share else rng.choice(surface_ids)
        )
        for i, o in instances
    ]


def arrangement(env: Environment, index: int, placements: list[Placement]) -> Arrangement:
    return Arrangement(
        arrangement_id=f"{env.env_id}-a{index}", env_id=env.env_id, user_id=env.user_id, profile_id=env.profile_id,
        room=env.room, index=index, placements=placements,
        provenance=Provenance(model=LLM["model"], dialect=LLM["dialect"], request_hash=f"{env.env_id}{index}".ljust(64, "0")[:64],
                              attempts=1 + index % 2, flags=["unplaced_ratio"] if index == 3 else [],
                              prompt_tokens=100 + index, completion_tokens=50),
    )


@dataclass
class World:
    catalog: dict[str, pa.Table]
    profiles: list[Profile]
    users: list[User]
    environments: list[Environment]
    arrangements: list[Arrangement]
    failures: list[GenerationFailure] = field(default_factory=list)


def build_world(seed: int = 7, per_env: int = 6, max_objects: int = 20, drop: dict[str, int] | None = None) -> World:
    """`drop` maps an env index (into the environment list) to how many of its arrangements failed:
    by default the second environment keeps 3 of 6 and the third keeps only 1 (no scenario)."""
    rng = random.Random(seed)
    us = users()
    envs = [environment(rng, u, room) for u in us for room in ROOMS]
    drop = {1: 3, 2: per_env - 1} if drop is None else drop
    arrangements, failures = [], []
    for e_index, env in enumerate(envs):
        failed = set(rng.sample(range(per_env), drop.get(e_index, 0)))
        share = {"room": 0.3, "lowreach": 0.5, "cluttercore": 0.05}[env.profile_id]
        for i in range(per_env):
            if i in failed:
                failures.append(
                    GenerationFailure(arrangement_id=f"{env.env_id}-a{i}", env_id=env.env_id, user_id=env.user_id,
                                      profile_id=env.profile_id, room=env.room, index=i, attempts=3,
                                      reasons=["schema", "unknown surface", "truncated"])
                )
                continue
            n = rng.randint(3, max_objects)
            arrangements.append(arrangement(env, i, random_placements(rng, env.surface_ids, n, share)))
    return World(catalog_tables(), profiles(), us, envs, arrangements, failures)


def fixture_config(root: Path, name: str = "fixture", **updates) -> RunConfig:
    """The run config of the fixture world (2 users per profile, kitchen and office), under `root`."""
    fields = {"seed": 20260101, "users_per_profile": 2, "rooms": ROOMS, "profiles": PROFILES, **updates}
    return RunConfig(name=name, **fields).model_copy(update={"root": Path(root)})


def write_dataset(
    root: Path, world: World | None = None, name: str = "fixture", dest: Path | None = None, **config_updates
) -> ExportResult:
    """Export the fixture world into root/datasets/<name> (or `dest`) with the real exporter."""
    world = world or build_world()
    config = fixture_config(root, name, **config_updates)
    return export_dataset(
        dest or config.dataset_dir,
        config=config,
        catalog=world.catalog,
        profiles=world.profiles,
        users=world.users,
        environments=world.environments,
        arrangements=world.arrangements,
        failures=world.failures,
        llm=LLM,
        complexity_doc=COMPLEXITY_DOC,
    )


def goal_predictions(dataset: Path, variant: str = "reduced40") -> pd.DataFrame:
    """A perfect predictions file for `apor score`: the goal surface of every actionable object."""
    rows = []
    for split in ("clean", "errors"):
        frame = pd.read_parquet(dataset / f"scenarios/{variant}/{split}.parquet",
                                columns=["scenario_id", "actionable", "goal"])  # not the large history
        for scenario in frame.itertuples():
            goal = {g["instance_id"]: g["surface_id"] for g in scenario.goal}
            rows += [(scenario.scenario_id, a["instance_id"], goal[a["instance_id"]]) for a in scenario.actionable]
    return pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id"])
