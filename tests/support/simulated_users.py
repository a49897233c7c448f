"""Simulated users behind a real OpenAI-compatible server (tests/support/fault_server.py, 127.0.0.1), for
the profile-fidelity tests and benchmarks:

    with faithful_server() as server: ...   # a rule-following user of each profile
    with random_server() as server: ...     # every answer uniformly random over S+ (surfaces + UNPLACED)

The faithful user reads the arrangement prompt as a person would (the profile's name, the persona,
the room, every surface's level and whether it is enclosed, the objects) and knows the catalog
(categories, room hints). Each decision is a fixed function of (user, object or category, the
room's surfaces), so a user is consistent across the arrangements of one environment. The rules
are plain readings of the profiles' principles, tuned so that each profile's declared signatures
hold; nothing here reads the signatures themselves.
"""

from __future__ import annotations

import re
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from apor.inputs import load_catalog, load_profiles
from apor.models import UNPLACED, canonical_object_id
from support.fault_server import FaultConfig, FaultServer, _unit

ROOT = Path(__file__).resolve().parents[2]
OBJECTS_HEADER = "Objects to arrange now"
_PROFILE = re.compile(r"^Organising profile: (?P<name>[^.]+)\.", re.M)
_PERSONA = re.compile(r"^You are (?P<name>[^:]+):", re.M)
_ROOM = re.compile(r"^The room is a (?P<room>[a-z ]+) with this furniture", re.M)
_SURFACE = re.compile(r"^  - (?P<id>[a-z0-9_]+\.[a-z0-9_]+): [a-z ]+, (?P<level>low|mid|high), (?P<open>open|enclosed)$", re.M)
_OBJECT = re.compile(r"^- (?P<id>[a-z0-9_]+(?:#[0-9]+)?): ", re.M)


@dataclass(frozen=True)
class SurfaceSeen:
    surface_id: str
    level: str
    enclosed: bool


@dataclass(frozen=True)
class Scene:
    """What the prompt shows, and the user's knowledge of the catalog."""

    user: str
    room: str
    surfaces: tuple[SurfaceSeen, ...]
    instances: tuple[str, ...]
    categories: dict[str, str]  # object_id -> category
    rooms: dict[str, frozenset[str]]  # object_id -> room hints

    def category(self, instance: str) -> str:
        return self.categories[canonical_object_id(instance)]

    def in_room(self, instance: str) -> bool:
        return self.room in self.rooms[canonical_object_id(instance)]

    def leaves(self, key: str, share: float) -> bool:
        """A fixed share of objects (by key) this user never keeps here."""
        return _unit(f"{self.user}:leave:{key}") < share

    def pick(self, key: str, fits: Callable[[SurfaceSeen], bool] = lambda s: True) -> str:
        """The user's surface for `key` among those that fit (all of them if none fits)."""
        options = sorted(s.surface_id for s in self.surfaces if fits(s)) or sorted(s.surface_id for s in self.surfaces)
        return options[int(_unit(f"{self.user}:pick:{key}") * len(options))]


def _by_object(scene: Scene, share: float, fits=lambda s: True, spares_out: bool = False, off_room_out: bool = False):
    out = {}
    for i in scene.instances:
        obj = canonical_object_id(i)
        left = scene.leaves(obj, share) or (spares_out and "#" in i) or (off_room_out and not scene.in_room(i))
        out[i] = UNPLACED if left else scene.pick(obj, fits)
    return out


def _by_group(
    scene: Scene, group_of: Callable[[str], str], share: float, exclusive: bool, min_size: int = 1, object_share: float = 0.0
):
    """Objects grouped (by category or theme): one surface per group, chosen by the group; a share
    of groups (and of single objects) stays out; with `exclusive`, a group whose surface another
    group already holds stays out (groups in the user's fixed order), and so does a group left
    with fewer than `min_size` objects."""
    out = {i: UNPLACED for i in scene.instances}
    groups: dict[str, list[str]] = defaultdict(list)
    for i in scene.instances:
        if not scene.leaves(group_of(i), share) and not scene.leaves(canonical_object_id(i), object_share):
            groups[group_of(i)].append(i)
    taken: set[str] = set()
    for group in sorted(groups, key=lambda g: _unit(f"{scene.user}:order:{g}")):
        members = groups[group]
        surface = scene.pick(group)
        if len(members) < min_size or (exclusive and surface in taken):
            continue
        taken.add(surface)
        out.update({i: surface for i in members})
    return out


def _theme(scene: Scene, instance: str, themes: int) -> str:
    return f"theme{int(_unit(scene.category(instance)) * themes)}"


RULES: dict[str, Callable[[Scene], dict[str, str]]] = {
    "room": lambda s: {
        i: UNPLACED if not s.in_room(i) or s.leaves(canonical_object_id(i), 0.15) else s.pick(canonical_object_id(i))
        for i in s.instances
    },
    "frequency": lambda s: _by_object(s, 0.22),
    "exclusionist": lambda s: _by_object(s, 0.75, lambda x: x.enclosed or x.level == "mid", spares_out=True),
    "cluttercore": lambda s: _by_object(s, 0.04, lambda x: not x.enclosed),
    "taxonomic": lambda s: _by_group(s, s.category, 0.15, exclusive=True),
    "efficient": lambda s: _by_object(s, 0.3, lambda x: x.level == "mid", spares_out=True),
    "thematic": lambda s: _by_group(s, lambda i: _theme(s, i, 3), 0.0, exclusive=True, min_size=2, object_share=0.2),
    "ladybug": lambda s: {
        i: UNPLACED if s.leaves(canonical_object_id(i), 0.22) else s.pick(_theme(s, i, 4), lambda x: x.enclosed)
        for i in s.instances
    },
    "lowreach": lambda s: _by_object(s, 0.27, lambda x: x.level != "high"),
    "highreach": lambda s: _by_object(s, 0.27, lambda x: x.level == "high"),
}


@cache
def _knowledge() -> tuple[dict[str, str], dict[str, str], dict[str, frozenset[str]]]:
    profiles = {p.name: p.id for p in load_profiles(ROOT / "profiles")}
    catalog = load_catalog(ROOT / "catalogs")
    categories = {o.object_id: o.category for o in catalog.objects}
    rooms = {o.object_id: frozenset(o.rooms) for o in catalog.objects}
    return profiles, categories, rooms


def read_scene(prompt: str) -> tuple[str, Scene] | None:
    """(profile id, scene) of an arrangement prompt; None for any other request."""
    profile, persona, room = _PROFILE.search(prompt), _PERSONA.search(prompt), _ROOM.search(prompt)
    if not (profile and room and OBJECTS_HEADER in prompt):
        return None
    profiles, categories, rooms = _knowledge()
    head, objects = prompt.split(OBJECTS_HEADER, 1)
    surfaces = tuple(SurfaceSeen(m["id"], m["level"], m["open"] == "enclosed") for m in _SURFACE.finditer(head))
    user = f"{profile['name']}:{persona['name'] if persona else ''}"
    scene = Scene(
        user=user,
        room=room["room"].replace(" ", "_"),
        surfaces=surfaces,
        instances=tuple(m["id"] for m in _OBJECT.finditer(objects)),
        categories=categories,
        rooms=rooms,
    )
    return profiles[profile["name"]], scene


def faithful_answer(messages: list, schema: dict) -> dict | None:
    """The rule-following user's answer to the first turn's arrangement prompt."""
    read = read_scene(str(messages[0].get("content", "")))
    if read is None:
        return None
    profile_id, scene = read
    answer = RULES[profile_id](scene)
    if set(answer) != set(schema.get("required", ())):
        raise AssertionError(f"the prompt's objects {sorted(answer)} are not the schema's {schema.get('required')}")
    return answer


def faithful_server(**config: object) -> FaultServer:
    return FaultServer(FaultConfig(models=("faithful-user",), **config), answerer=faithful_answer)  # type: ignore[arg-type]


def random_server(**config: object) -> FaultServer:
    return FaultServer(FaultConfig(models=("random-user",), **config))  # type: ignore[arg-type]
