"""A scene in PARSEC's code form: readable labels for ids, lists, `pick_and_place` lines, states.

PARSEC's LLM baselines never show ids: a surface is "cabinet top shelf", an object "milk carton".
Here a surface id `counter_a.drawer_1` with the catalog description "drawer, mid, enclosed"
becomes "counter drawer 1 (drawer; mid; enclosed)" and an instance `coffee_mug#2` becomes
"coffee mug 2". `UNPLACED` keeps its name: it is offered as a receptacle like any surface (the
paper: "CSLM is evaluated with an action space that includes UNPLACED").

Labels never hold `"` or `,` (PARSEC's line parser splits a call on its comma and drops quotes),
nor line breaks, and are unique within a scene: two surfaces or objects that would share a label
keep their ids instead, so every label maps back to one id.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from apor.models import UNPLACED, Placement, canonical_object_id
from apor.seeding import derive_rng

_UNSAFE = re.compile(r'[",\x00-\x1f\x7f]')


def _clean(text: str) -> str:
    """A label fragment: commas become semicolons, quotes apostrophes, control characters spaces.

    >>> _clean('drawer, mid, "enclosed"')
    "drawer; mid; 'enclosed'"
    """
    swapped = text.replace(",", ";").replace('"', "'")
    return " ".join(_UNSAFE.sub(" ", swapped).split())


def surface_label(surface_id: str, description: str = "") -> str:
    """A readable label: the piece's type and the surface's name in words, then the description.

    >>> surface_label("counter_a.drawer_1", "drawer, mid, enclosed")
    'counter drawer 1 (drawer; mid; enclosed)'
    >>> surface_label("upper_cabinet_b.shelf_2")
    'upper cabinet shelf 2'
    >>> surface_label("UNPLACED")
    'UNPLACED'
    """
    if surface_id == UNPLACED:
        return UNPLACED
    furniture, _, name = surface_id.partition(".")
    kind = re.sub(r"_[a-z]$", "", furniture)  # the variant letter does not help a reader
    words = _clean(f"{kind} {name}".replace("_", " "))
    extra = _clean(description)
    return f"{words} ({extra})" if extra else words


def object_label(instance_id: str) -> str:
    """The object's id in words, a twin's number after it.

    >>> object_label("coffee_mug"), object_label("coffee_mug#2")
    ('coffee mug', 'coffee mug 2')
    """
    base, _, copy = instance_id.partition("#")
    words = _clean(base.replace("_", " "))
    return f"{words} {_clean(copy)}" if copy else words


def base_name(instance_id: str) -> str:
    """The label every twin of the object shares (its label without the twin's number).

    >>> base_name("coffee_mug#3")
    'coffee mug'
    """
    return object_label(canonical_object_id(instance_id))


def _unique(labels: Mapping[str, str]) -> dict[str, str]:
    """id -> label, with every label shared by two ids replaced by the id itself."""
    counts: dict[str, int] = {}
    for label in labels.values():
        counts[label] = counts.get(label, 0) + 1
    return {i: (label if counts[label] == 1 else i) for i, label in labels.items()}


@dataclass(frozen=True)
class Labels:
    """The labels of one scene: surfaces (S+, UNPLACED included) and object instances.

    >>> labels = Labels.of(["shelf_a.top", "UNPLACED"], ["mug", "mug#2"], {"shelf_a.top": "top, mid, open"})
    >>> labels.receptacles
    ['shelf top (top; mid; open)', 'UNPLACED']
    >>> labels.surface_of("Shelf Top"), labels.surface_of("UNPLACED"), labels.surface_of("floor")
    ('shelf_a.top', 'UNPLACED', None)
    """

    surfaces: dict[str, str]  # surface_id -> label, in S+ order
    objects: dict[str, str]  # instance_id -> label

    @classmethod
    def of(cls, surfaces: Sequence[str], instance_ids: Iterable[str], surface_info: Mapping[str, str] | None = None) -> Labels:
        info = surface_info or {}
        named = _unique({s: surface_label(s, info.get(s, "")) for s in surfaces})
        return cls(named, _unique({i: object_label(i) for i in dict.fromkeys(instance_ids)}))

    @property
    def receptacles(self) -> list[str]:
        """Every surface's label in S+ order: the action space, UNPLACED included."""
        return list(self.surfaces.values())

    def surface_of(self, text: str) -> str | None:
        """The surface a receptacle names: its label exactly or, ignoring case, its label or the
        label's name without the parenthesised description (when one surface has it); None otherwise."""
        wanted = text.strip()
        for surface_id, label in self.surfaces.items():
            if wanted == label:
                return surface_id
        folded = wanted.casefold()
        matches = [s for s, label in self.surfaces.items() if folded in (label.casefold(), label.split(" (", 1)[0].casefold())]
        return matches[0] if len(matches) == 1 else None  # a name two surfaces share names neither


def quoted_list(items: Iterable[str]) -> str:
    """A Python list of double-quoted strings, as PARSEC writes them.

    >>> quoted_list(["mug", "tea towel"])
    '["mug", "tea towel"]'
    """
    return "[" + ", ".join(f'"{x}"' for x in items) + "]"


def call(obj: str, receptacle: str) -> str:
    """One placement line.

    >>> call("mug", "top shelf")
    'pick_and_place("mug", "top shelf")'
    """
    return f'pick_and_place("{obj}", "{receptacle}")'


def shuffled(items: Sequence[str], seed: int, *why: object) -> list[str]:
    """`items` in an order drawn from (seed, why, the items): PARSEC shuffles the objects of each
    surface with an unseeded global stream; here the order is a function of the content, so a
    prompt (and its cache key) is the same whatever the processing order."""
    out = list(items)
    derive_rng(seed, *why, *out).shuffle(out)
    return out


def by_surface(placements: Iterable[Placement], surfaces: Sequence[str]) -> list[tuple[str, list[str]]]:
    """(surface_id, [instance_ids]) for every surface of S+ in its order, empty ones included,
    objects in their stored order.

    >>> from apor.models import Placement
    >>> by_surface([Placement(instance_id="mug", object_id="mug", surface_id="b")], ["a", "b"])
    [('a', []), ('b', ['mug'])]
    """
    groups: dict[str, list[str]] = {s: [] for s in surfaces}
    for p in placements:
        groups.setdefault(p.surface_id, []).append(p.instance_id)
    return list(groups.items())


def state(groups: Sequence[tuple[str, Sequence[str]]], labels: Labels) -> str:
    """APRICOT's state: one `"<surface>": ["a","b"]` line per surface (no space between items).

    >>> labels = Labels.of(["s.top", "UNPLACED"], ["mug"])
    >>> print(state([("s.top", ["mug"]), ("UNPLACED", [])], labels))
    {
    "s top": ["mug"],
    "UNPLACED": []
    }
    """
    lines = [f'"{labels.surfaces[s]}": [' + ",".join(f'"{labels.objects[i]}"' for i in ids) + "]" for s, ids in groups]
    return "{\n" + ",\n".join(lines) + "\n}"


__all__ = [
    "Labels",
    "base_name",
    "by_surface",
    "call",
    "object_label",
    "quoted_list",
    "shuffled",
    "state",
    "surface_label",
]
