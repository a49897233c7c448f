"""PARSEC's fixed facts (from its code: `utils/constants.py`, `utils_data.determine_variant`,
`utils/utils_plot.py`), and how they map onto APOR's identifiers.

    >>> INSTANCES["KitchenCabinet_3X1"].furniture_id, INSTANCES["KitchenCabinet_3X1"].household
    ('kitchen_cabinet_b', 2)
    >>> INSTANCES["KitchenCabinet_3X1"].group, INSTANCES["Fridge_2cs_1dr_3ds"].group
    ('U-1D', 'Non-Uniform')
    >>> group_of_furniture("bathroom_cabinet_b")
    'U-2D'

Mapping onto APOR's schema (no new column, so no schema version bump):
- a container type is a furniture type (`kitchen_cabinet`, ...), its three instances the variants
  a, b, c = households 1, 2, 3, so `furniture_id` `kitchen_cabinet_b` is KitchenCabinet_3X1;
- `room` is the room the container stands in (a fridge in the kitchen, a bookshelf in the living
  room, a dresser in the bedroom): APOR's rooms are a closed list;
- PARSEC's Table II group is `complexity_tercile` (U-1D low, U-2D mid, Non-Uniform high, the
  paper's order of increasing structure) with `complexity` 0, 0.5, 1: a per-tercile table of a
  PARSEC dataset is Table II.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Table II's columns, in the paper's order (PARSEC's Similar-1D, Similar-2D, Dissimilar).
GROUPS: tuple[str, ...] = ("U-1D", "U-2D", "Non-Uniform")
GROUP_TERCILE: dict[str, str] = {"U-1D": "low", "U-2D": "mid", "Non-Uniform": "high"}
GROUP_COMPLEXITY: dict[str, float] = {"U-1D": 0.0, "U-2D": 0.5, "Non-Uniform": 1.0}
HOUSEHOLD_VARIANT: dict[int, str] = {1: "a", 2: "b", 3: "c"}


@dataclass(frozen=True)
class ContainerType:
    name: str  # PARSEC's containerType
    furniture_type: str  # APOR furniture type
    room: str  # APOR room
    label_environment: str  # the `environment` of its bins in the surface label file


CONTAINERS: dict[str, ContainerType] = {
    c.name: c
    for c in (
        ContainerType("KitchenCabinet", "kitchen_cabinet", "kitchen", "kitchen"),
        ContainerType("BathroomCabinet", "bathroom_cabinet", "bathroom", "bathroom"),
        ContainerType("Fridge", "fridge", "kitchen", "fridge"),
        ContainerType("Bookshelf", "bookshelf", "living_room", "bookshelf"),
        ContainerType("DresserDrawer", "dresser_drawer", "bedroom", "dresser"),
    )
}


@dataclass(frozen=True)
class Instance:
    name: str  # KitchenCabinet_3X1
    container: ContainerType
    household: int
    group: str

    @property
    def furniture_id(self) -> str:
        return f"{self.container.furniture_type}_{HOUSEHOLD_VARIANT[self.household]}"


# (instance, household, group): determine_variant's three households, utils_plot's groups.
_TABLE = (
    ("KitchenCabinet_3X2", 1, "U-2D"), ("KitchenCabinet_3X1", 2, "U-1D"), ("KitchenCabinet_2X2", 3, "U-2D"),
    ("BathroomCabinet_2hs_1os", 1, "Non-Uniform"), ("BathroomCabinet_0hs_5os", 2, "U-2D"),
    ("BathroomCabinet_4hs_0os", 3, "U-1D"),
    ("Fridge_4cs_0dr_3ds", 1, "Non-Uniform"), ("Fridge_3cs_3dr_0ds", 2, "Non-Uniform"),
    ("Fridge_2cs_1dr_3ds", 3, "Non-Uniform"),
    ("Bookshelf_5s", 1, "U-1D"), ("Bookshelf_4s", 2, "U-1D"), ("Bookshelf_6s", 3, "U-1D"),
    ("DresserDrawer_6dr_3s_1ts", 1, "Non-Uniform"), ("DresserDrawer_5dr_0s_1ts", 2, "Non-Uniform"),
    ("DresserDrawer_2dr_4s_1ts", 3, "Non-Uniform"),
)
INSTANCES: dict[str, Instance] = {
    name: Instance(name, CONTAINERS[name.split("_", 1)[0]], household, group) for name, household, group in _TABLE
}
BY_FURNITURE: dict[str, Instance] = {i.furniture_id: i for i in INSTANCES.values()}


def group_of_furniture(furniture_id: str) -> str:
    """The Table II group of a PARSEC dataset's furniture piece (KeyError for any other id)."""
    return BY_FURNITURE[furniture_id].group
