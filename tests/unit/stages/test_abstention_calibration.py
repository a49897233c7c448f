"""The profiles' abstention shares are calibrated on Table I: a model that leaves each object
UNPLACED with the profile's stated `abstention_share`, followed by the real controlled-abstention
reduction (40 %) and the real scenario builder at the paper's shape (6 arrangements of 20
objects per environment), reproduces the paper's per-profile unp_ratio and its overall 0.17."""

from __future__ import annotations

import random
from pathlib import Path

from apor.inputs import load_profiles
from apor.models import UNPLACED, Arrangement, Environment, Placement, Provenance
from apor.paper import PAPER_GLOBAL, PAPER_PROFILES
from apor.schema import DEFAULT_ABSTENTION_RATIO, reduced_variant_name
from apor.stages.abstention import reduce_all
from apor.stages.scenarios import build_scenarios
from support.project_copy import paper_profiles

ROOT = Path(__file__).resolve().parents[3]
ENVIRONMENTS_PER_PROFILE = 40  # 240 arrangements per profile: sampling noise about +-0.01
OBJECTS, SURFACES, SEED = 20, 12, 7


def _environment(env_id: str, profile_id: str) -> Environment:
    return Environment(
        env_id=env_id, user_id=env_id.rsplit("-", 1)[0], profile_id=profile_id, room="kitchen",
        furniture_ids=["shelf_a"], surface_ids=[f"shelf_a.s{i}" for i in range(SURFACES)],
        complexity=0.5, complexity_tercile="mid",
    )


def _arrangement(env: Environment, index: int, share: float, rng: random.Random) -> Arrangement:
    placements = [
        Placement(instance_id=f"o{i}", object_id=f"o{i}",
                  surface_id=UNPLACED if rng.random() < share else rng.choice(env.surface_ids))
        for i in range(OBJECTS)
    ]
    return Arrangement(
        arrangement_id=f"{env.env_id}-a{index}", env_id=env.env_id, user_id=env.user_id, profile_id=env.profile_id,
        room=env.room, index=index, placements=placements,
        provenance=Provenance(model="following-model", dialect="json_schema", request_hash="0" * 64, attempts=1),
    )


def test_following_the_stated_shares_reproduces_table_one(checkout):
    profiles = paper_profiles(checkout / "profiles")
    rng = random.Random(SEED)
    envs, raw = [], []
    for p in profiles:
        for e in range(ENVIRONMENTS_PER_PROFILE):
            env = _environment(f"{p.id}-{e}-kitchen", p.id)
            envs.append(env)
            raw += [_arrangement(env, i, p.abstention_share, rng) for i in range(6)]
    reduced = reduce_all(raw, DEFAULT_ABSTENTION_RATIO, SEED)
    clean = build_scenarios(reduced, envs, reduced_variant_name(DEFAULT_ABSTENTION_RATIO), SEED).clean

    per_profile: dict[str, list[int]] = {p.id: [0, 0] for p in profiles}
    for s in clean:
        goal = {g.instance_id: g.surface_id for g in s.goal}
        per_profile[s.profile_id][0] += sum(goal[a.instance_id] == UNPLACED for a in s.actionable)
        per_profile[s.profile_id][1] += len(s.actionable)
    unp_ratio = {pid: unplaced / actionable for pid, (unplaced, actionable) in per_profile.items()}
    off = {pid: round(r - PAPER_PROFILES[pid][2], 3) for pid, r in unp_ratio.items() if abs(r - PAPER_PROFILES[pid][2]) > 0.03}
    assert off == {}, f"simulated unp_ratio minus Table I, beyond 0.03: {off}"

    # The paper's overall 0.17 is the UNPLACED share of all objects of the reduced arrangements.
    objects = sum(len(a.placements) for a in reduced)
    unplaced = sum(p.surface_id == UNPLACED for a in reduced for p in a.placements)
    assert abs(unplaced / objects - float(PAPER_GLOBAL["gt_unplaced_ratio"])) <= 0.02, unplaced / objects
    # ... and not the pooled actionable share, which the same data puts far higher.
    pooled = sum(u for u, _ in per_profile.values()) / sum(n for _, n in per_profile.values())
    assert pooled > float(PAPER_GLOBAL["gt_unplaced_ratio"]) + 0.05, pooled


def test_every_profile_states_a_share_inside_its_own_unplaced_signature():
    for p in load_profiles(ROOT / "profiles"):
        bound = p.signatures.unplaced_ratio
        assert p.abstention_share is not None and bound is not None, p.id
        assert (bound.min or 0.0) <= p.abstention_share <= (1.0 if bound.max is None else bound.max), p.id
