"""Small hand-built Scenario records for the scorer and PEM tests.

Independent of the real scenario builder (pipeline/apor/stages/scenarios.py): these helpers
build rows of the scenario schema directly, so the tests pin the scorer to the schema alone.
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from pathlib import Path

from apor.io import records_table, write_parquet
from apor.models import UNPLACED, ActionableObject, InjectedError, Placement, Scenario, canonical_object_id


def placements(pairs: Mapping[str, str] | Sequence[tuple[str, str]]) -> list[Placement]:
    """{"coffee_mug#2": "shelf_a.top"} -> [Placement(instance_id, object_id, surface_id)]."""
    items = pairs.items() if isinstance(pairs, Mapping) else pairs
    return [Placement(instance_id=i, object_id=canonical_object_id(i), surface_id=s) for i, s in items]


def make_scenario(
    scenario_id: str,
    goal: Mapping[str, str],
    actionable: Sequence[str],
    *,
    surfaces: Sequence[str],
    history: Sequence[Mapping[str, str]] = (),
    shown: Mapping[str, str] | None = None,
    mode: str = "empty",
    profile_id: str = "room",
    user_id: str | None = None,
    env_id: str | None = None,
    target_arrangement_id: str | None = None,
    complexity_tercile: str = "low",
    variant: str = "reduced40",
) -> Scenario:
    """A scenario whose partial scene holds every goal object that is not actionable, on its goal
    surface or on `shown[instance]` (an injected error)."""
    shown = dict(shown or {})
    user_id = user_id or f"{profile_id}-1"
    env_id = env_id or f"{user_id}-kitchen"
    target_arrangement_id = target_arrangement_id or f"{env_id}-a0"
    all_surfaces = list(surfaces) if UNPLACED in surfaces else [*surfaces, UNPLACED]
    partial = {i: shown.get(i, s) for i, s in goal.items() if i not in set(actionable)}
    partial = {i: s for i, s in partial.items() if s != UNPLACED}
    errors = [
        InjectedError(instance_id=i, object_id=canonical_object_id(i), true_surface_id=goal[i], shown_surface_id=s)
        for i, s in shown.items()
    ]
    k = None
    if mode.startswith("placed"):
        k = int(mode[len("placed") :].split("_", 1)[0])
    return Scenario(
        scenario_id=scenario_id,
        variant=variant,
        mode=mode,
        k=k,
        n_errors=len(errors),
        user_id=user_id,
        profile_id=profile_id,
        env_id=env_id,
        room="kitchen",
        complexity={"low": 0.2, "mid": 0.5, "high": 0.8}.get(complexity_tercile, 0.5),
        complexity_tercile=complexity_tercile,  # type: ignore[arg-type]
        target_arrangement_id=target_arrangement_id,
        surfaces=all_surfaces,
        history_ids=[f"{env_id}-h{i}" for i in range(len(history))],
        history=[placements(h) for h in history],
        partial=placements(partial),
        actionable=[ActionableObject(instance_id=i, object_id=canonical_object_id(i)) for i in actionable],
        goal=placements(goal),
        injected_errors=errors,
    )


def write_dataset(root: Path, clean: Sequence[Scenario], errors: Sequence[Scenario] = (), variant: str = "reduced40") -> Path:
    """scenarios/<variant>/{clean,errors}.parquet under `root`, in the dataset's Arrow schema."""
    folder = root / "scenarios" / variant
    write_parquet(records_table(clean, Scenario), folder / "clean.parquet")
    write_parquet(records_table(errors, Scenario), folder / "errors.parquet")
    return root


def preference_world(
    *,
    n_users: int = 2,
    n_surfaces: int = 6,
    pool_size: int = 14,
    per_arrangement: int = 10,
    n_unplaced_objects: int = 3,
    seed: int = 0,
    profile_id: str = "room",
) -> list[Scenario]:
    """Users with a fixed preference: each object always on one surface (a few always UNPLACED).

    Per user one environment with six arrangements; each is once the target (the other five are
    the history) in modes empty, missing1 and placed3_correct. PEM should learn this world almost
    perfectly; a random predictor scores about 1/|S+|.
    """
    rng = random.Random(seed)
    scenarios: list[Scenario] = []
    for u in range(1, n_users + 1):
        user_id = f"{profile_id}-{u}"
        env_id = f"{user_id}-kitchen"
        surfaces = [f"cupboard_a.shelf_{j}" for j in range(n_surfaces)]
        objects = [f"obj_{u}_{j}" for j in range(pool_size)]
        home = {o: surfaces[rng.randrange(n_surfaces)] for o in objects}
        for o in objects[:n_unplaced_objects]:
            home[o] = UNPLACED
        arrangements = []
        for _ in range(6):
            chosen = rng.sample(objects, per_arrangement)
            arrangement = {o: home[o] for o in chosen}
            twin = chosen[-1]  # one object comes twice: the duplicate-instance path is exercised
            arrangement[f"{twin}#2"] = home[twin]
            arrangements.append(arrangement)
        for t, goal in enumerate(arrangements):
            history = [a for i, a in enumerate(arrangements) if i != t]
            target_id = f"{env_id}-a{t}"
            placed = [i for i, s in goal.items() if s != UNPLACED]
            unplaced = [i for i, s in goal.items() if s == UNPLACED]
            common = dict(surfaces=surfaces, history=history, profile_id=profile_id, user_id=user_id, env_id=env_id,
                          target_arrangement_id=target_id)
            scenarios.append(make_scenario(f"{target_id}-empty", goal, list(goal), mode="empty", **common))
            scenarios.append(make_scenario(f"{target_id}-missing1", goal, [placed[0], *unplaced], mode="missing1", **common))
            kept = placed[:3]
            scenarios.append(make_scenario(
                f"{target_id}-placed3_correct", goal, [i for i in goal if i not in kept], mode="placed3_correct", **common))
    return scenarios
