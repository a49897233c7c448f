"""PARSEC's raw users -> APOR's records (pure: no I/O).

`build_world(labels, users)` gives the catalog tables, the one profile, the users, environments,
the kept arrangements and the dropped ones (as `failures.parquet` rows, the reason PARSEC's filter
drops them), in APOR's identifiers:

    object_id      slug of the object's PARSEC label text (`lemonade`); its fullId is the catalog
                   row's provenance (`parsec:<fullId> (<dataset>)`)
    furniture_id   `<container type>_<a|b|c>`: the instance of household 1, 2, 3 (instances.py)
    surface_id     `<furniture_id>.<slug of the bin's label text>`; the catalog row's `name` is the text
    user_id        `parsec-<n>`, n by turkId order; the turkId is the user's persona_name
    env_id         `<user_id>-<room>` (one container per PARSEC user)
    arrangement_id `<env_id>-a<i>`, i = the arrangement's position in the user's dataArray
                   (PARSEC's letter A, B, ...), so a dropped arrangement leaves a gap

Arrangement filter (PARSEC's `filter_arrangements`), over the user's arrangements in order: keep
one with at least 2 distinct objects that is not the same as an arrangement kept before it. Same
= every bin holds the same objects (as a multiset; PARSEC compares the lists in order, but then
drops any scenario whose history repeats its goal up to order, so a repeat up to order never
reaches its scenarios either way).
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import dataclass

import pyarrow as pa

from apor.errors import InputError
from apor.models import (
    ROOMS,
    Arrangement,
    Environment,
    GenerationFailure,
    Placement,
    Profile,
    Provenance,
    User,
    slugify,
)
from apor.parsec.instances import GROUP_COMPLEXITY, GROUP_TERCILE, Instance
from apor.parsec.labels import Labels, SurfaceLabel
from apor.parsec.reader import RawArrangement, RawUser

PROFILE_ID = "parsec"
#: What the manifest and the card name as the arrangements' author (no model generated them).
AUTHOR = {"model": "human (PARSEC crowd study)", "dialect": "none"}
SURFACE_KIND = {"closed_shelf": "closed_shelf", "open_shelf": "open_shelf", "drawer": "drawer",
                "door_shelf": "door_shelf", "table_surface": "top"}
ENCLOSED_TYPES = frozenset({"closed_shelf", "drawer", "door_shelf"})
#: PARSEC's relevant_receptacle kinds -> the APOR room they stand in
RECEPTACLE_ROOM = {"kitchen_cabinet": "kitchen", "fridge": "kitchen", "bathroom_cabinet": "bathroom",
                   "shelving_unit": "living_room", "chest_of_drawers": "bedroom"}
TOO_FEW_OBJECTS = "PARSEC's filter: fewer than 2 distinct objects"
COMPLEXITY_DOC = (
    "PARSEC import: complexity_tercile is the environment's Table II group (low = U-1D, PARSEC's Similar-1D; "
    "mid = U-2D, Similar-2D; high = Non-Uniform, Dissimilar), complexity 0, 0.5 and 1 accordingly "
    "(PARSEC's utils/utils_plot.py groups, by instance)."
)


@dataclass(frozen=True)
class World:
    catalog: dict[str, pa.Table]
    profile: Profile
    users: list[User]
    environments: list[Environment]
    arrangements: list[Arrangement]
    dropped: list[GenerationFailure]


def build_world(labels: Labels, users: list[RawUser]) -> World:
    """Every record of the dataset but the scenarios; InputError when two objects or two bins of
    one instance have label texts with the same slug, or two users of one instance list other bins."""
    object_ids = _object_ids(labels)
    instances = _instance_bins(users)
    surface_ids = {inst.name: _surface_ids(labels, inst, bins) for inst, bins in instances.values()}
    records_users, envs, kept, dropped = [], [], [], []
    for n, raw in enumerate(sorted(users, key=lambda u: u.turk_id), start=1):
        user = User(user_id=f"{PROFILE_ID}-{n}", profile_id=PROFILE_ID, index=n, persona_name=raw.turk_id,
                    persona_description=f"PARSEC participant {raw.turk_id}: {raw.instance.name} "
                    f"(household {raw.instance.household}), problem set {raw.problem_set}")
        env = _environment(user, raw.instance, [surface_ids[raw.instance.name][b] for b in raw.bin_names])
        records_users.append(user)
        envs.append(env)
        a, d = _arrangements(raw, env, surface_ids[raw.instance.name], object_ids)
        kept += a
        dropped += d
    return World(
        catalog={"objects": _objects_table(labels, object_ids), "furniture": _furniture_table(instances, surface_ids),
                 "surfaces": _surfaces_table(labels, instances, surface_ids)},
        profile=_profile(), users=records_users, environments=envs, arrangements=kept, dropped=dropped,
    )


def _object_ids(labels: Labels) -> dict[str, str]:
    ids: dict[str, str] = {}
    by_slug: dict[str, str] = {}
    for full_id, label in labels.objects.items():
        slug = slugify(label.text)
        if not slug or slug in by_slug:
            other = f" as {by_slug[slug]}'s does" if slug in by_slug else ""
            raise InputError(labels.objects_path, "text", f"{full_id}: {label.text!r} makes the object id {slug!r}{other}")
        by_slug[slug] = full_id
        ids[full_id] = slug
    return ids


def _instance_bins(users: list[RawUser]) -> dict[str, tuple[Instance, tuple[str, ...]]]:
    """instance name -> (instance, its bins in PARSEC's order), the same for all its users."""
    found: dict[str, tuple[Instance, tuple[str, ...], RawUser]] = {}
    for user in sorted(users, key=lambda u: u.path.name):
        first = found.setdefault(user.instance.name, (user.instance, user.bin_names, user))
        if first[1] != user.bin_names:
            raise InputError(user.path, "dataArray[0].finalBins",
                             f"lists other bins than {first[2].path.name} for the same instance {user.instance.name}")
    return {name: (inst, bins) for name, (inst, bins, _) in sorted(found.items())}


def _surface_ids(labels: Labels, instance: Instance, bins: tuple[str, ...]) -> dict[str, str]:
    ids: dict[str, str] = {}
    for bin_name in bins:
        text = labels.surfaces[bin_name].text
        slug = slugify(text)
        if not slug:
            raise InputError(labels.surfaces_path, f"{bin_name}.text",
                             f"{text!r} holds no ASCII letter or digit, so it makes no surface id")
        surface_id = f"{instance.furniture_id}.{slug}"
        if surface_id in ids.values():
            raise InputError(labels.surfaces_path, f"{bin_name}.text",
                             f"makes the surface id {surface_id}, as another bin of {instance.name} does")
        ids[bin_name] = surface_id
    return ids


def _level(label: SurfaceLabel, rows: list[int]) -> str:
    """low / mid / high by the bin's row (from the bottom) among the instance's distinct rows, in thirds."""
    if label.position is None or len(rows) < 2:
        return "mid"
    share = rows.index(label.position[0]) / (len(rows) - 1)
    return "low" if share < 1 / 3 else "high" if share > 2 / 3 else "mid"


def _environment(user: User, instance: Instance, surface_ids: list[str]) -> Environment:
    room = instance.container.room
    return Environment(
        env_id=f"{user.user_id}-{room}", user_id=user.user_id, profile_id=PROFILE_ID, room=room,
        furniture_ids=[instance.furniture_id], surface_ids=surface_ids,
        complexity=GROUP_COMPLEXITY[instance.group], complexity_tercile=GROUP_TERCILE[instance.group],
    )


def _placements(a: RawArrangement, surface_ids: dict[str, str], object_ids: dict[str, str]) -> list[Placement]:
    """Bins in order, objects in order; the second copy of an object is `<object_id>#2`."""
    copies: Counter[str] = Counter()
    out = []
    for bin_name, objects in a.bins:
        for full_id in objects:
            object_id = object_ids[full_id]
            copies[object_id] += 1
            n = copies[object_id]
            out.append(Placement(instance_id=object_id if n == 1 else f"{object_id}#{n}", object_id=object_id,
                                 surface_id=surface_ids[bin_name]))
    return out


def _arrangements(
    raw: RawUser, env: Environment, surface_ids: dict[str, str], object_ids: dict[str, str]
) -> tuple[list[Arrangement], list[GenerationFailure]]:
    """(kept, dropped) by PARSEC's arrangement filter (module docstring)."""
    kept: list[tuple[Arrangement, list]] = []
    dropped = []
    for a in raw.arrangements:
        arrangement_id = f"{env.env_id}-a{a.index}"
        content = [sorted(objects) for _, objects in a.bins]  # per bin, as a multiset
        same = next((k.arrangement_id for k, c in kept if c == content), None)
        if len({o for _, objects in a.bins for o in objects}) < 2:
            reason = TOO_FEW_OBJECTS
        elif same is not None:
            reason = f"PARSEC's filter: the same placements as {same}"
        else:
            canonical = json.dumps({"turkId": raw.turk_id, "index": a.index, "bins": a.bins}, separators=(",", ":"))
            kept.append((Arrangement(
                arrangement_id=arrangement_id, env_id=env.env_id, user_id=env.user_id, profile_id=PROFILE_ID,
                room=env.room, index=a.index, placements=_placements(a, surface_ids, object_ids),
                provenance=Provenance(model=AUTHOR["model"], dialect=AUTHOR["dialect"], attempts=1,
                                      request_hash=hashlib.sha256(canonical.encode()).hexdigest()),
            ), content))
            continue
        dropped.append(GenerationFailure(arrangement_id=arrangement_id, env_id=env.env_id, user_id=env.user_id,
                                         profile_id=PROFILE_ID, room=env.room, index=a.index, attempts=1,
                                         reasons=[reason]))
    return [k for k, _ in kept], dropped


def _profile() -> Profile:
    return Profile(
        id=PROFILE_ID, name="PARSEC participant",
        summary="A crowdsourced PARSEC participant arranging one piece of furniture their own way.",
        description="A real person from PARSEC's crowd study (kartikvrama/parsec), not a synthetic profile: "
        "each user arranged the objects of one furniture instance several times by their own preferences.",
        traits=["human"], principles=["their own preferences"],
        abstention="Never: PARSEC's task places every object, so no goal holds UNPLACED.", abstention_share=0.0,
    )


def _objects_table(labels: Labels, object_ids: dict[str, str]) -> pa.Table:
    rows = []
    for full_id, label in sorted(labels.objects.items(), key=lambda kv: object_ids[kv[0]]):
        rooms = sorted({RECEPTACLE_ROOM[r] for r in label.receptacles if r in RECEPTACLE_ROOM}, key=ROOMS.index)
        rows.append({"object_id": object_ids[full_id], "name": label.text, "category": "uncategorised",
                     "color": "unknown", "rooms": rooms, "profiles": [], "source": "curated", "ithor_type": None,
                     "provenance": f"parsec:{full_id} ({label.dataset})"})
    return pa.Table.from_pylist(rows, schema=pa.schema([
        ("object_id", pa.string()), ("name", pa.string()), ("category", pa.string()), ("color", pa.string()),
        ("rooms", pa.list_(pa.string())), ("profiles", pa.list_(pa.string())), ("source", pa.string()),
        ("ithor_type", pa.string()), ("provenance", pa.string()),
    ]))


def _furniture_table(instances: dict, surface_ids: dict[str, dict[str, str]]) -> pa.Table:
    rows = [{"furniture_id": inst.furniture_id, "type": inst.container.furniture_type,
             "variant": inst.furniture_id.rsplit("_", 1)[1],
             "description": f"PARSEC instance {inst.name} (household {inst.household}, Table II group {inst.group}).",
             "surface_ids": [surface_ids[name][b] for b in bins], "rooms": [inst.container.room]}
            for name, (inst, bins) in instances.items()]
    return pa.Table.from_pylist(sorted(rows, key=lambda r: r["furniture_id"]), schema=pa.schema([
        ("furniture_id", pa.string()), ("type", pa.string()), ("variant", pa.string()), ("description", pa.string()),
        ("surface_ids", pa.list_(pa.string())), ("rooms", pa.list_(pa.string())),
    ]))


def _surfaces_table(labels: Labels, instances: dict, surface_ids: dict[str, dict[str, str]]) -> pa.Table:
    rows = []
    for name, (inst, bins) in sorted(instances.items(), key=lambda kv: kv[1][0].furniture_id):
        rows_of = sorted({labels.surfaces[b].position[0] for b in bins if labels.surfaces[b].position is not None})
        for b in bins:
            label = labels.surfaces[b]
            rows.append({"surface_id": surface_ids[name][b], "furniture_id": inst.furniture_id, "name": label.text,
                         "kind": SURFACE_KIND[label.surface_type], "level": _level(label, rows_of),
                         "enclosed": label.surface_type in ENCLOSED_TYPES})
    return pa.Table.from_pylist(rows, schema=pa.schema([
        ("surface_id", pa.string()), ("furniture_id", pa.string()), ("name", pa.string()), ("kind", pa.string()),
        ("level", pa.string()), ("enclosed", pa.bool_()),
    ]))
