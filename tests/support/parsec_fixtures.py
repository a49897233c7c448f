"""A synthetic folder in PARSEC's raw format (its README's zip of per-user JSON files plus its
labels/ folder), small enough to reason about by hand: three instances of three container types
(one per Table II group), five users, duplicates, a fullId holding `:1`, one arrangement PARSEC's
filter drops for a single distinct object and one for repeating an earlier one, and a user log
with one failed attention check.

Each user's arrangements are written with the outcome PARSEC's filter must give (KEEP / DROP), so
the tests compute the expected scenario count from this file, not from the importer."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

KEEP, DROP = True, False

#: instance -> [(bin name, label text, surface_type, position)] in PARSEC's bin order
BINS: dict[str, list[tuple[str, str, str, list[int]]]] = {
    "KitchenCabinet_3X1": [  # U-1D, household 2
        ("kitchen-cabinet-3X1-shelf-top", "cabinet top shelf", "closed_shelf", [2, 0]),
        ("kitchen-cabinet-3X1-shelf-middle", "cabinet middle shelf", "closed_shelf", [1, 0]),
        ("kitchen-cabinet-3X1-shelf-bottom", "cabinet bottom shelf", "closed_shelf", [0, 0]),
    ],
    "BathroomCabinet_0hs_5os": [  # U-2D, household 2
        ("bathroom-cabinet-0hs-5os-top-left", "cabinet top-left shelf", "open_shelf", [1, 0]),
        ("bathroom-cabinet-0hs-5os-top-right", "cabinet top-right shelf", "open_shelf", [1, 1]),
        ("bathroom-cabinet-0hs-5os-bottom", "cabinet bottom shelf (open)", "open_shelf", [0, 0]),
    ],
    "Fridge_4cs_0dr_3ds": [  # Non-Uniform, household 1
        ("fridge-4cs-0dr-3ds-shelf-1", "fridge shelf 1 (top)", "closed_shelf", [1, 0]),
        ("fridge-4cs-0dr-3ds-shelf-2", "fridge shelf 2 (bottom)", "closed_shelf", [0, 0]),
        ("fridge-4cs-0dr-3ds-door-top", "fridge top door shelf", "door_shelf", [1, 1]),
    ],
}
LABEL_ENVIRONMENT = {"KitchenCabinet": "kitchen", "BathroomCabinet": "bathroom", "Fridge": "fridge"}
GROUP = {"KitchenCabinet_3X1": "U-1D", "BathroomCabinet_0hs_5os": "U-2D", "Fridge_4cs_0dr_3ds": "Non-Uniform"}
HOUSEHOLDS = {
    1: ["KitchenCabinet_3X2", "BathroomCabinet_2hs_1os", "Fridge_4cs_0dr_3ds", "Bookshelf_5s", "DresserDrawer_6dr_3s_1ts"],
    2: ["KitchenCabinet_3X1", "BathroomCabinet_0hs_5os", "Fridge_3cs_3dr_0ds", "Bookshelf_4s", "DresserDrawer_5dr_0s_1ts"],
}
HOUSEHOLD_OF = {"KitchenCabinet_3X1": 2, "BathroomCabinet_0hs_5os": 2, "Fridge_4cs_0dr_3ds": 1}

#: (fullId, dataset, name, text, relevant_receptacle): ShapeNet-style hex ids and readable ids
OBJECTS = [
    ("4202a6d62a6ac3df998225687dd5f056Razor", "shapenetsem", "electric razor", "razor", "bathroom_cabinet"),
    ("1a2b3c4d5e6f708192a3b4c5d6e7f809", "shapenetsem", "bottle of lemonade", "lemonade", "fridge; kitchen_cabinet"),
    ("carton_of_eggs", "googleobjs", "carton of eggs", "eggs", "fridge"),
    ("Focus_8643_Lime_Squeezer_10", "amazon", "lime squeezer", "lime squeezer", "kitchen_cabinet"),
    ("box_of_cereal", "googleobjs", "box of cereal", "cereal", "kitchen_cabinet"),
    ("jar_of_honey", "amazon", "jar of honey", "honey", "kitchen_cabinet"),
    ("toothpaste_tube", "amazon", "tube of toothpaste", "toothpaste", "bathroom_cabinet"),
    ("bar_of_soap", "amazon", "bar of soap", "soap", "bathroom_cabinet"),
    ("bottle_of_shampoo", "amazon", "bottle of shampoo", "shampoo", "bathroom_cabinet"),
    ("stick_of_butter", "googleobjs", "stick of butter", "butter", "fridge"),
    ("jug_of_milk", "googleobjs", "jug of milk", "milk", "fridge"),
    ("paperback_novel", "shapenetsem", "a paperback novel", "novel", "shelving_unit"),
    ("tea:1", "amazon", "box of tea", "tea", "kitchen_cabinet"),  # a fullId with a `:N` tail, looked up as is
]
LEMONADE, EGGS, SQUEEZER, CEREAL, HONEY = (o[0] for o in OBJECTS[1:6])
TEA = OBJECTS[-1][0]
RAZOR, TOOTHPASTE, SOAP, SHAMPOO, BUTTER, MILK = OBJECTS[0][0], *(o[0] for o in OBJECTS[6:11])


@dataclass(frozen=True)
class FixtureUser:
    file: str
    turk_id: str
    instance: str
    #: (objects per bin, in BINS order; the filter's expected verdict)
    arrangements: list[tuple[list[list[str]], bool]]
    acq: str = "PASS"

    @property
    def container(self) -> str:
        return self.instance.split("_", 1)[0]


USERS = [
    FixtureUser("2024_03_06_15_48_05_KitchenCabinet_problemId3_a1.json", "a1b2c3d4e5f60718293a4b5c", "KitchenCabinet_3X1", [
        ([[CEREAL, HONEY], [SQUEEZER], [LEMONADE, LEMONADE]], KEEP),  # a duplicate: lemonade twice
        ([[HONEY], [CEREAL, SQUEEZER], [TEA]], KEEP),  # the fullId `tea:1`
        ([[CEREAL], [HONEY, SQUEEZER, LEMONADE], []], KEEP),  # an empty bin
        ([[HONEY, CEREAL], [], [SQUEEZER, LEMONADE]], KEEP),
    ]),
    FixtureUser("2024_03_07_10_01_44_KitchenCabinet_problemId5_b2.json", "b2c3d4e5f60718293a4b5c6d", "KitchenCabinet_3X1", [
        ([[CEREAL], [LEMONADE], [HONEY]], KEEP),
        ([[], [LEMONADE, LEMONADE], []], DROP),  # two instances, one distinct object
        ([[LEMONADE], [CEREAL], [HONEY]], KEEP),
        ([[CEREAL], [LEMONADE], [HONEY]], DROP),  # the same as the first
    ]),
    FixtureUser("2024_03_08_09_12_00_BathroomCabinet_problemId2_c3.json", "c3d4e5f60718293a4b5c6d7e", "BathroomCabinet_0hs_5os", [
        ([[RAZOR, TOOTHPASTE], [SOAP], [SHAMPOO]], KEEP),
        ([[SOAP], [RAZOR, TOOTHPASTE, SHAMPOO], []], KEEP),
        ([[SHAMPOO, SOAP], [TOOTHPASTE], [RAZOR]], KEEP),
    ]),
    FixtureUser("2024_03_09_11_30_15_Fridge_problemId7_d4.json", "d4e5f60718293a4b5c6d7e8f", "Fridge_4cs_0dr_3ds", [
        ([[MILK, BUTTER], [EGGS], [LEMONADE]], KEEP),
        ([[EGGS, EGGS], [MILK], [BUTTER, LEMONADE]], KEEP),
    ]),
    FixtureUser("2024_03_10_14_02_09_Fridge_problemId7_e5.json", "e5f60718293a4b5c6d7e8f90", "Fridge_4cs_0dr_3ds", [
        ([[MILK], [BUTTER], [EGGS]], KEEP),
        ([[BUTTER], [MILK, EGGS], []], KEEP),
    ], acq="FAIL"),
]


def expected_scenarios(users: list[FixtureUser]) -> int:
    """The rule: for a user with K >= 2 kept arrangements, n scenarios per kept goal of n objects."""
    total = 0
    for user in users:
        kept = [bins for bins, keep in user.arrangements if keep]
        if len(kept) >= 2:
            total += sum(len(objects) for bins in kept for objects in bins)
    return total


def user_json(user: FixtureUser) -> dict:
    household = HOUSEHOLD_OF[user.instance]
    return {
        "turkId": user.turk_id,
        "problemSetIndex": 3,
        "containerType": user.container,
        "environmentVariants": {f"{name.split('_', 1)[0]}Variant": name for name in HOUSEHOLDS[household]},
        "dataArray": [
            {"timeElapsed": 41.5 + i, "finalBins": [
                {"binName": name, "objectIdsInBin": list(objects)}  # a copy: tests edit it
                for (name, *_), objects in zip(BINS[user.instance], bins)
            ]}
            for i, (bins, _) in enumerate(user.arrangements)
        ],
        "Final_comments_data": {"totalTimeElapsed": 612.0, "comments": "none"},
    }


def surface_labels() -> dict:
    labels = {
        name: {"environment": LABEL_ENVIRONMENT[instance.split("_", 1)[0]], "surface_type": kind,
               "position": position, "text": text}
        for instance, bins in BINS.items() for name, text, kind, position in bins
    }
    labels["bookshelf-4s-shelf-1"] = {"environment": "bookshelf", "surface_type": "open_shelf", "position": [3, 0],
                                      "text": "shelf 1 (top)"}  # an instance nobody in the fixture uses
    labels["unplaced_surface"] = {"environment": "not_placed", "surface_type": "not_placed", "position": "None", "text": "None"}
    return labels


@dataclass(frozen=True)
class ParsecFolder:
    users: Path
    labels: Path
    log: Path

    def user_file(self, user: FixtureUser) -> Path:
        return self.users / user.file


def write_parsec_folder(root: Path) -> ParsecFolder:
    """users/ (one JSON file per user), labels/ (the two label files), logs/user-log.csv."""
    folder = ParsecFolder(root / "users", root / "labels", root / "logs" / "user-log-2024-05-30.csv")
    for path in (folder.users, folder.labels, folder.log.parent):
        path.mkdir(parents=True)
    for user in USERS:
        folder.user_file(user).write_text(json.dumps(user_json(user), indent=1), encoding="utf-8")
    (folder.labels / "surface_labels_2024_02_29.json").write_text(json.dumps(surface_labels(), indent=1), encoding="utf-8")
    with (folder.labels / "object_labels_2024_06_26.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["fullId", "dataset", "source (if applicable)", "name", "text", "relevant_receptacle",
                         "thumbnail_number"])
        writer.writerows([full_id, dataset, "", name, text, receptacle, ""]
                         for full_id, dataset, name, text, receptacle in OBJECTS)
    with folder.log.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["File Name", "User ID", "Container Type", "Problem Set Index", "Household", "ACQ"])
        writer.writerows([u.file, u.turk_id, u.container, 3, HOUSEHOLD_OF[u.instance],
                          "PASS (~)" if i == 1 else u.acq] for i, u in enumerate(USERS))
    return folder
