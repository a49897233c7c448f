"""The room drawing shared by the environment, arrangement, scenario and review pages.

Each furniture piece is a box; inside it, its surfaces stacked by level (high on top, then mid,
then low), enclosed ones marked; on each surface, the objects the page puts there (`Item`s); below
the room, an UNPLACED tray. Pure functions: the pages decide what each item is and how it looks.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from apor.models import UNPLACED, Environment
from apor.view.data import FurnitureInfo, ObjectInfo, SurfaceInfo

LEVELS: tuple[str, ...] = ("high", "mid", "low")


@dataclass(frozen=True)
class Item:
    """One object instance drawn somewhere. `marks` are CSS classes (error, actionable, right,
    wrong, ...); `note` is shown beside it (for example "truly on cabinet_b.shelf_1")."""

    instance_id: str
    object_id: str
    surface_id: str
    marks: tuple[str, ...] = ()
    note: str = ""
    title: str = ""


@dataclass(frozen=True)
class SurfaceBox:
    info: SurfaceInfo
    items: list[Item]


@dataclass(frozen=True)
class PieceBox:
    info: FurnitureInfo
    levels: list[tuple[str, list[SurfaceBox]]]  # (level, surfaces), high to low, every level listed


@dataclass(frozen=True)
class Drawing:
    pieces: list[PieceBox]
    unplaced: list[Item]
    elsewhere: list[Item] = field(default_factory=list)  # on a surface this environment lacks (an invalid row)


def object_title(info: ObjectInfo | None, object_id: str) -> str:
    """`Coffee Mug (kitchenware, white)`: the tooltip of an object chip."""
    return f"{info.name} ({info.category}, {info.color})" if info else object_id


def draw(
    env: Environment,
    surfaces: Mapping[str, SurfaceInfo],
    furniture: Mapping[str, FurnitureInfo],
    items: Iterable[Item] = (),
) -> Drawing:
    """The environment's pieces with `items` on their surfaces (UNPLACED ones in the tray)."""
    on: dict[str, list[Item]] = defaultdict(list)
    for item in items:
        on[item.surface_id].append(item)
    env_surfaces = set(env.surface_ids)
    pieces = []
    for furniture_id in env.furniture_ids:
        by_level: dict[str, list[SurfaceBox]] = {level: [] for level in LEVELS}
        for surface_id in env.surface_ids:
            info = surfaces[surface_id]
            if info.furniture_id == furniture_id:
                by_level[info.level].append(SurfaceBox(info, on.get(surface_id, [])))
        pieces.append(PieceBox(furniture[furniture_id], [(level, by_level[level]) for level in LEVELS]))
    elsewhere = [i for sid, group in on.items() if sid != UNPLACED and sid not in env_surfaces for i in group]
    return Drawing(pieces, on.get(UNPLACED, []), elsewhere)
