"""Stage 2: users, room-level environments, their complexity, and per-arrangement object pools.

Pure functions: every random choice comes from a generator derived from (master seed, entity id,
purpose), so an environment or a pool depends only on its own id, never on which other profiles
or users exist or in which order they are built.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from apor.inputs import Catalog
from apor.models import CatalogObject, Environment, FurniturePiece, ObjectInstance, Profile, RoomRule, User
from apor.seeding import derive_rng

# ---------------------------------------------------------------- users


def build_users(profiles: Sequence[Profile], users_per_profile: int) -> list[User]:
    """`<profile_id>-<n>` for n = 1..users_per_profile; user n embodies the profile's n-th persona if any."""
    users = []
    for profile in profiles:
        for n in range(1, users_per_profile + 1):
            persona = profile.users[n - 1] if n <= len(profile.users) else None
            users.append(
                User(
                    user_id=f"{profile.id}-{n}",
                    profile_id=profile.id,
                    index=n,
                    persona_name=persona.name if persona else None,
                    persona_description=persona.description if persona else None,
                )
            )
    return users


# ---------------------------------------------------------------- furniture sampling


def sample_furniture(rng: random.Random, rule: RoomRule, catalog: Catalog) -> list[FurniturePiece]:
    """3-6 pieces of distinct types under the room's rules: one type of every required group first,
    the rest drawn from the other allowed types; one random variant per type."""
    chosen: list[str] = []
    for group in rule.required:
        options = [t for t in group if t not in chosen]
        if options:
            chosen.append(rng.choice(options))
    others = [t for t in rule.allowed if t not in chosen]
    n_pieces = rng.randint(max(rule.min_pieces, len(chosen)), min(rule.max_pieces, len(chosen) + len(others)))
    chosen += rng.sample(others, n_pieces - len(chosen))
    return [rng.choice(catalog.pieces_of_type(t)) for t in chosen]


# ---------------------------------------------------------------- complexity

COMPLEXITY_DOC = """\
complexity = 0.40 * min(n_surfaces / 30, 1)
           + 0.20 * (n_pieces - 3) / 3
           + 0.20 * enclosed_fraction
           + 0.20 * (n_distinct_surface_kinds - 1) / 6  (capped at 1)

n_surfaces counts the real surfaces of the environment (UNPLACED excluded), n_pieces its furniture
pieces (3-6), enclosed_fraction the share of surfaces behind a door or in a drawer, and
n_distinct_surface_kinds how many kinds of surface (top, open_shelf, drawer, ...) it offers.
More places to choose from, more pieces, more hidden places and more kinds of places make a room
harder to arrange and to predict. The score is in [0, 1].

Terciles (low / mid / high) cut at the 1/3 and 2/3 quantiles of the score over a fixed reference
sample of 1,000 environments per room type drawn under the room rules with the master seed. The
cut points therefore depend only on the catalogs and the seed, not on which profiles or users a
run includes, so adding a profile never relabels another profile's environments."""

REFERENCE_SAMPLE_PER_ROOM = 1000


def complexity_score(pieces: Sequence[FurniturePiece]) -> float:
    surfaces = [s for p in pieces for s in p.surfaces]
    n_surfaces = len(surfaces)
    enclosed = sum(s.enclosed for s in surfaces) / n_surfaces
    kinds = len({s.kind for s in surfaces})
    score = (
        0.40 * min(n_surfaces / 30, 1.0)
        + 0.20 * min(max(len(pieces) - 3, 0) / 3, 1.0)
        + 0.20 * enclosed
        + 0.20 * min((kinds - 1) / 6, 1.0)
    )
    return round(min(max(score, 0.0), 1.0), 6)


def tercile_cuts(catalog: Catalog, master_seed: int) -> tuple[float, float]:
    """The 1/3 and 2/3 quantiles of complexity over the fixed reference sample (see COMPLEXITY_DOC)."""
    scores = []
    for room, rule in sorted(catalog.rooms.items()):
        rng = derive_rng(master_seed, room, "complexity-reference")
        scores += [complexity_score(sample_furniture(rng, rule, catalog)) for _ in range(REFERENCE_SAMPLE_PER_ROOM)]
    scores.sort()
    return scores[len(scores) // 3], scores[(2 * len(scores)) // 3]


def tercile_of(score: float, cuts: tuple[float, float]) -> str:
    low_cut, high_cut = cuts
    return "low" if score < low_cut else "mid" if score < high_cut else "high"


# ---------------------------------------------------------------- environments


def build_environment(user: User, room: str, catalog: Catalog, master_seed: int, cuts: tuple[float, float]) -> Environment:
    env_id = f"{user.user_id}-{room}"
    pieces = sample_furniture(derive_rng(master_seed, env_id, "furniture"), catalog.rooms[room], catalog)
    score = complexity_score(pieces)
    return Environment(
        env_id=env_id,
        user_id=user.user_id,
        profile_id=user.profile_id,
        room=room,
        furniture_ids=[p.furniture_id for p in pieces],
        surface_ids=[sid for p in pieces for sid in p.surface_ids()],
        complexity=score,
        complexity_tercile=tercile_of(score, cuts),
    )


def build_environments(users: Sequence[User], rooms: Sequence[str], catalog: Catalog, master_seed: int) -> list[Environment]:
    """One environment per (user, room type)."""
    cuts = tercile_cuts(catalog, master_seed)
    return [build_environment(u, room, catalog, master_seed, cuts) for u in users for room in rooms]


# ---------------------------------------------------------------- object pools


def sample_object_pool(
    rng: random.Random,
    objects: Sequence[CatalogObject],
    room: str,
    max_objects: int,
    room_relevant_fraction: float = 0.5,
    max_instances: int = 2,
    duplicate_probability: float = 0.1,
) -> list[ObjectInstance]:
    """The objects of one arrangement: `max_objects` instances (fewer only if the catalog is smaller),
    about `room_relevant_fraction` of the canonical objects drawn from those whose room hints name
    the room and the rest from the whole catalog; a drawn object gets a second instance
    (`mug#2`) with `duplicate_probability`, never more than `max_instances` instances.
    Returned sorted by instance id, so the prompt's order is canonical."""
    relevant = [o.object_id for o in objects if room in o.rooms]
    everything = [o.object_id for o in objects]
    counts: dict[str, int] = {}
    total = 0
    n_relevant_target = round(max_objects * room_relevant_fraction)

    def add(object_id: str) -> None:
        nonlocal total
        counts[object_id] = 1
        total += 1
        if max_instances > 1 and total < max_objects and rng.random() < duplicate_probability:
            counts[object_id] = 2
            total += 1

    for object_id in rng.sample(relevant, len(relevant)):
        if len(counts) >= n_relevant_target or total >= max_objects:
            break
        add(object_id)
    rest = [o for o in everything if o not in counts]
    for object_id in rng.sample(rest, len(rest)):
        if total >= max_objects:
            break
        add(object_id)
    instances = [
        ObjectInstance(instance_id=oid if i == 1 else f"{oid}#{i}", object_id=oid)
        for oid, n in counts.items()
        for i in range(1, n + 1)
    ]
    return sorted(instances, key=lambda x: x.instance_id)


def pool_for(arrangement_id: str, room: str, objects: Sequence[CatalogObject], master_seed: int, **settings) -> list[ObjectInstance]:
    """The pool of one arrangement, from its own derived generator."""
    return sample_object_pool(derive_rng(master_seed, arrangement_id, "pool"), objects, room, **settings)
