"""Stage 5: evaluation scenarios (DESIGN.md "5. Scenarios"; paper "Benchmarks and evaluation protocol").

Per (user, environment), every arrangement is once the target A*_G and the other arrangements of
the same environment, ordered by index, are its history H. A scenario shows a partial scene (what
lies on real surfaces) and asks for the actionable objects; the goal is always the whole target.

Modes, each built only when feasible (schema.feasible_modes; n_objects = target objects, n_placed =
those not on UNPLACED):

    mode               partial scene (on real surfaces)              actionable                 feasible
    empty              nothing                                        every object               n_objects >= 1
    missing1           every placed object but one                    that one + the unplaced    n_placed >= 1
    placed{k}_correct  k placed objects, on their true surfaces       every other object         n_placed > k
    placed{k}_err{e}   the same k objects, e of them on a wrong       same as placed{k}_correct  placed{k}_correct is,
                       real surface (injected_errors)                                            env has >= 2 surfaces

with k in (5, 10, 15) and (k, e) in ((5, 1), (10, 2), (15, 3)). The rule behind every row: a
mode is feasible only if its actionable list is non-empty (a scenario with nothing to predict
cannot be scored: eval.metrics raises ScoringError, eval.pem PEMError); with the other rules that
only ever drops `empty`, for a target with no object at all (an all-UNPLACED arrangement whose
unplaced objects the reduced variant drops, e.g. with abstention_ratio 0), so raw and reduced
have the same scenarios but such empties. An _err scenario follows its _correct twin. Objects
whose target is UNPLACED are never in the partial scene and always actionable. Corrupted objects
are context only: not actionable and not scored, but still in the goal (the goal is the target
arrangement).

Every random choice draws from derive_rng(master_seed, target_arrangement_id, purpose) over the
target's placed objects in instance-id order. The raw and reduced variants of an arrangement have
the same placed objects, so they get the same choices; nothing depends on processing order.
"""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import NamedTuple

from apor.checks.arrangement import arrangement_problems
from apor.models import (
    UNPLACED,
    ActionableObject,
    Arrangement,
    Environment,
    InjectedError,
    Placement,
    Scenario,
    cyclic_gc_paused,
)
from apor.schema import ERRORS_PER_K, MODE_SHAPE, PLACED_KS, correct_mode, error_mode, feasible_modes
from apor.seeding import derive_rng


class ScenarioSplits(NamedTuple):
    clean: list[Scenario]
    errors: list[Scenario]


def scenario_id(arrangement_id: str, mode: str) -> str:
    return f"{arrangement_id}-{mode}"


def canonical_order(arrangements: Iterable[Arrangement]) -> list[Arrangement]:
    """Arrangements sorted by (env_id, index): the order of every file we write."""
    return sorted(arrangements, key=lambda a: (a.env_id, a.index))


def missing_choice(master_seed: int, target: Arrangement) -> str | None:
    """The instance moved to UNPLACED in `missing1` (None when nothing is placed)."""
    placed = sorted(p.instance_id for p in target.placements if p.surface_id != UNPLACED)
    return derive_rng(master_seed, target.arrangement_id, "missing1").choice(placed) if placed else None


def kept_choice(master_seed: int, target: Arrangement, k: int) -> list[str] | None:
    """The k instances left in the scene by placed{k}_* (sorted), None when infeasible."""
    placed = sorted(p.instance_id for p in target.placements if p.surface_id != UNPLACED)
    if len(placed) <= k:
        return None
    return sorted(derive_rng(master_seed, target.arrangement_id, f"placed{k}").sample(placed, k))


def error_choice(
    master_seed: int, target: Arrangement, k: int, kept: Sequence[str], surface_ids: Sequence[str]
) -> dict[str, str] | None:
    """instance -> wrong real surface for the e corrupted objects of placed{k}_err{e}, chosen among
    the kept ones; None when the environment has no wrong real surface to offer."""
    if len(surface_ids) < 2:
        return None
    true = {p.instance_id: p.surface_id for p in target.placements}
    rng: random.Random = derive_rng(master_seed, target.arrangement_id, error_mode(k))
    corrupted = sorted(rng.sample(sorted(kept), ERRORS_PER_K[k]))
    return {i: rng.choice([s for s in surface_ids if s != true[i]]) for i in corrupted}


def _check_inputs(arrangements: Sequence[Arrangement], envs: dict[str, Environment]) -> None:
    """ValueError at the first arrangement that does not fit its environment (the validator's rule,
    checks.arrangement.arrangement_problems) or an environment listing UNPLACED as a real surface."""
    for env in {a.env_id: envs[a.env_id] for a in arrangements if a.env_id in envs}.values():
        if UNPLACED in env.surface_ids:
            raise ValueError(f"environment {env.env_id}: UNPLACED is listed as a real surface")
    for arrangement_id, problem in arrangement_problems(arrangements, envs):
        raise ValueError(f"arrangement {arrangement_id}: {problem}")


@cyclic_gc_paused()
def build_scenarios(
    arrangements: Sequence[Arrangement], environments: Sequence[Environment], variant: str, master_seed: int
) -> ScenarioSplits:
    """Every feasible scenario of every target, as (clean, errors), in (env_id, index, mode) order.

    `arrangements` are those of one variant (raw or reduced); environments with fewer than two
    arrangements (generation failures) yield no scenario; with two to five, the history is the
    arrangements that exist."""
    envs = {e.env_id: e for e in environments}
    ordered = canonical_order(arrangements)
    _check_inputs(ordered, envs)
    by_env: dict[str, list[Arrangement]] = defaultdict(list)
    for a in ordered:
        by_env[a.env_id].append(a)
    clean: list[Scenario] = []
    errors: list[Scenario] = []
    for env_id in sorted(by_env):
        group = by_env[env_id]
        if len(group) < 2:
            continue
        for target in group:
            history = [a for a in group if a is not target]
            c, e = _target_scenarios(target, history, envs[env_id], variant, master_seed)
            clean += c
            errors += e
    return ScenarioSplits(clean, errors)


def _target_scenarios(
    target: Arrangement, history: list[Arrangement], env: Environment, variant: str, master_seed: int
) -> tuple[list[Scenario], list[Scenario]]:
    goal = target.placements
    placed = [p for p in goal if p.surface_id != UNPLACED]
    common = dict(
        variant=variant,
        user_id=env.user_id,
        profile_id=env.profile_id,
        env_id=env.env_id,
        room=env.room,
        complexity=env.complexity,
        complexity_tercile=env.complexity_tercile,
        target_arrangement_id=target.arrangement_id,
        surfaces=[*env.surface_ids, UNPLACED],
        history_ids=[a.arrangement_id for a in history],
        history=[a.placements for a in history],
        goal=goal,
    )

    def scenario(mode: str, partial: list[Placement], injected: list[InjectedError] = ()) -> Scenario:
        in_scene = {p.instance_id for p in partial}
        k, n_errors = MODE_SHAPE[mode]
        return Scenario(
            scenario_id=scenario_id(target.arrangement_id, mode),
            mode=mode,
            k=k,
            n_errors=n_errors,
            partial=partial,
            actionable=[
                ActionableObject(instance_id=p.instance_id, object_id=p.object_id)
                for p in goal
                if p.instance_id not in in_scene
            ],
            injected_errors=list(injected),
            **common,
        )

    # schema.feasible_modes is the rule (every mode it names has a non-empty actionable list); the
    # choices below exist whenever it names the mode
    feasible = feasible_modes(len(goal), len(placed), len(env.surface_ids))
    clean: list[Scenario] = []
    errors: list[Scenario] = []
    if "empty" in feasible:
        clean.append(scenario("empty", []))
    if "missing1" in feasible:
        missing = missing_choice(master_seed, target)
        clean.append(scenario("missing1", [p for p in placed if p.instance_id != missing]))
    for k in PLACED_KS:
        if correct_mode(k) not in feasible:
            continue
        keep = set(kept_choice(master_seed, target, k))
        partial = [p for p in placed if p.instance_id in keep]
        clean.append(scenario(correct_mode(k), partial))
        if error_mode(k) not in feasible:
            continue
        shown = error_choice(master_seed, target, k, sorted(keep), env.surface_ids)
        errors.append(
            scenario(
                error_mode(k),
                [p.model_copy(update={"surface_id": shown[p.instance_id]}) if p.instance_id in shown else p for p in partial],
                [
                    InjectedError(
                        instance_id=p.instance_id,
                        object_id=p.object_id,
                        true_surface_id=p.surface_id,
                        shown_surface_id=shown[p.instance_id],
                    )
                    for p in partial
                    if p.instance_id in shown
                ],
            ),
        )
    return clean, errors


def scenario_coverage(arrangements: Sequence[Arrangement], environments: Sequence[Environment]) -> dict[str, int]:
    """How many environments yield scenarios, and how many cannot (fewer than two arrangements)."""
    counts: dict[str, int] = defaultdict(int)
    for a in arrangements:
        counts[a.env_id] += 1
    n = [counts.get(e.env_id, 0) for e in environments]
    return {
        "environments": len(n),
        "environments_with_scenarios": sum(c >= 2 for c in n),
        "environments_with_one_arrangement": sum(c == 1 for c in n),
        "environments_without_arrangements": sum(c == 0 for c in n),
    }
