"""PARSEC's scenarios (its permutation step with the max-observation split), in APOR's rows.

For a user with K >= 2 kept arrangements, each kept arrangement is once the goal and the K - 1
others (by index) are its history. One removal order per goal: its instance ids sorted, then
shuffled by derive_rng(seed, goal arrangement_id, "parsec-removal") (PARSEC shuffles with an
unseeded stream inside worker processes, so its own orders cannot be reproduced). Removing the
first m = 1, 2, ..., n of its n objects gives n scenarios, mode `removed<m>`: the other n - m
objects stay on their goal surfaces (partial, k = n - m), the m removed ones are actionable,
`removed<n>` is the empty scene. So the partial scenes of one goal are nested, the count is the
sum of n over the kept goals, and the removal order is recorded by the scenarios themselves
(`removed<m>`'s actionable objects less `removed<m-1>`'s is the m-th removed).

Every scenario is in the `clean` split (PARSEC shows no wrong placement): `errors` stays empty.
S+ is the instance's bins followed by UNPLACED, and no goal holds UNPLACED (the reader refuses
objects in PARSEC's unplaced bin), so an abstention is always scored wrong.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator, Sequence

from apor.models import UNPLACED, ActionableObject, Arrangement, Environment, Scenario
from apor.schema import removed_mode
from apor.seeding import derive_rng
from apor.stages.scenarios import canonical_order, scenario_id

REMOVAL_PURPOSE = "parsec-removal"


def removal_order(seed: int, goal: Arrangement) -> list[str]:
    """The goal's instance ids in the order they are taken out of the scene."""
    order = sorted(p.instance_id for p in goal.placements)
    derive_rng(seed, goal.arrangement_id, REMOVAL_PURPOSE).shuffle(order)
    return order


def removal_series(
    arrangements: Sequence[Arrangement], environments: Sequence[Environment], variant: str, seed: int
) -> Iterator[list[Scenario]]:
    """Every scenario of one variant, one goal's series at a time, in (env_id, goal index, m) order
    (module docstring). A series of n objects holds the goal n times over: a writer keeps one
    series, never all of them (runner.write_parsec_scenarios)."""
    envs = {e.env_id: e for e in environments}
    by_env: dict[str, list[Arrangement]] = defaultdict(list)
    for a in canonical_order(arrangements):
        by_env[a.env_id].append(a)
    for env_id, group in sorted(by_env.items()):
        if len(group) < 2:
            continue
        env = envs[env_id]
        for goal in group:
            history = [a for a in group if a is not goal]
            yield _goal_scenarios(goal, history, env, variant, seed)


def _goal_scenarios(goal: Arrangement, history: list[Arrangement], env: Environment, variant: str, seed: int) -> list[Scenario]:
    order = removal_order(seed, goal)
    scenarios = []
    for m in range(1, len(order) + 1):
        removed = set(order[:m])
        mode = removed_mode(m)
        scenarios.append(Scenario(
            scenario_id=scenario_id(goal.arrangement_id, mode), variant=variant, mode=mode, k=len(order) - m,
            n_errors=0, user_id=env.user_id, profile_id=env.profile_id, env_id=env.env_id, room=env.room,
            complexity=env.complexity, complexity_tercile=env.complexity_tercile,
            target_arrangement_id=goal.arrangement_id, surfaces=[*env.surface_ids, UNPLACED],
            history_ids=[a.arrangement_id for a in history], history=[a.placements for a in history],
            partial=[p for p in goal.placements if p.instance_id not in removed],
            actionable=[ActionableObject(instance_id=p.instance_id, object_id=p.object_id)
                        for p in goal.placements if p.instance_id in removed],
            goal=goal.placements, injected_errors=[],
        ))
    return scenarios
