"""Hard checks on one LLM answer, and the profile signatures re-prompted under `profile_checks: reprompt`."""

from __future__ import annotations

import json

import pytest

from functools import partial

from apor.checks.arrangement import RATIONALE, answer_schema, check_answer, signature_misses
from apor.figures import ObjectFacts
from apor.models import ObjectInstance, ProfileSignatures, Surface

SURFACES = {
    "shelf_a.low": Surface(name="low", kind="open_shelf", level="low", enclosed=False),
    "shelf_a.high": Surface(name="high", kind="open_shelf", level="high", enclosed=False),
    "cabinet_a.drawer_1": Surface(name="drawer_1", kind="drawer", level="mid", enclosed=True),
}
POOL = [ObjectInstance(instance_id="mug", object_id="mug"), ObjectInstance(instance_id="mug#2", object_id="mug"),
        ObjectInstance(instance_id="pen", object_id="pen")]
SCHEMA = answer_schema(POOL, list(SURFACES))
MAX_TOKENS = 1024
OBJECTS = {"mug": ObjectFacts("kitchenware", frozenset({"kitchen"})), "pen": ObjectFacts("stationery", frozenset({"office"}))}


def signatures_check(**signatures):
    declared = ProfileSignatures.model_validate(signatures)
    return partial(signature_misses, room="kitchen", surfaces=SURFACES, objects=OBJECTS, signatures=declared)


def check(answer, soft_check=None, truncated=False, schema=SCHEMA):
    content = answer if isinstance(answer, str) else json.dumps(answer)
    return check_answer(content, truncated, POOL, SURFACES, schema, soft_check, max_tokens=MAX_TOKENS)


def test_schema_is_keyed_enum():
    assert SCHEMA["required"] == ["mug", "mug#2", "pen"]
    assert SCHEMA["additionalProperties"] is False
    assert SCHEMA["properties"]["mug#2"]["enum"] == [*SURFACES, "UNPLACED"]
    with_rationale = answer_schema(POOL, list(SURFACES), rationale_chars=100)
    assert list(with_rationale["properties"])[0] == RATIONALE
    assert with_rationale["properties"][RATIONALE]["maxLength"] == 100


def test_valid_answer():
    v = check({"mug": "shelf_a.low", "mug#2": "UNPLACED", "pen": "cabinet_a.drawer_1"})
    assert v.ok and v.placements == {"mug": "shelf_a.low", "mug#2": "UNPLACED", "pen": "cabinet_a.drawer_1"}


@pytest.mark.parametrize(
    "answer, expected",
    [
        ('{"mug": "shelf_a.low"', "not valid JSON"),
        ("[1, 2]", "must be a JSON object"),
        ({"mug": "shelf_a.low", "pen": "UNPLACED"}, "missing from the answer: mug#2"),
        ({"mug": "shelf_a.low", "mug#2": "UNPLACED", "pen": "UNPLACED", "cup": "UNPLACED"}, "unknown objects"),
        ({"mug": "fridge.top", "mug#2": "UNPLACED", "pen": "UNPLACED"}, "unknown surfaces: mug -> 'fridge.top'"),
        ({"mug": 3, "mug#2": "UNPLACED", "pen": "UNPLACED"}, "unknown surfaces"),
    ],
)
def test_hard_problems_are_named(answer, expected):
    v = check(answer)
    assert not v.ok and v.hard and expected in v.feedback()
    assert v.placements == {}


def test_truncated_answer_is_a_failure_even_if_it_parses():
    v = check({"mug": "shelf_a.low", "mug#2": "UNPLACED", "pen": "UNPLACED"}, truncated=True)
    assert not v.ok and "cut off" in v.feedback()


def test_schema_catches_a_long_rationale():
    schema = answer_schema(POOL, list(SURFACES), rationale_chars=5)
    v = check({RATIONALE: "far too long", "mug": "shelf_a.low", "mug#2": "UNPLACED", "pen": "UNPLACED"}, schema=schema)
    assert v.hard and "schema" in v.feedback()


def test_a_missed_signature_is_a_soft_miss():
    v = check({"mug": "shelf_a.high", "mug#2": "UNPLACED", "pen": "shelf_a.low"}, signatures_check(high_share={"max": 0.0}))
    assert not v.hard and v.soft == [
        "for this user the share of placed objects on high surfaces is <= 0; this answer gives 0.50"
    ]
    assert v.placements["mug"] == "shelf_a.high"


def test_several_signatures_and_what_one_answer_cannot_show():
    soft_check = signatures_check(
        enclosed_share={"max": 0.0},
        unplaced_ratio={"min": 0.5},
        consistency={"min": 0.9},  # needs several arrangements: never checked on one answer
        high_share={"vs_others": "above"},  # needs the other profiles: never checked on one answer
        off_room_unplaced_ratio={"min": 1.0},
    )
    v = check({"mug": "cabinet_a.drawer_1", "mug#2": "shelf_a.low", "pen": "shelf_a.low"}, soft_check)
    assert len(v.soft) == 3
    assert ">= 0.5; this answer gives 0.00" in v.soft[0] and "enclosed" in v.soft[1] and "room hints exclude" in v.soft[2]
    ok = check({"mug": "UNPLACED", "mug#2": "shelf_a.low", "pen": "UNPLACED"}, soft_check)
    assert ok.ok


def test_without_a_soft_check_only_structure_counts():
    assert check({"mug": "shelf_a.high", "mug#2": "shelf_a.high", "pen": "shelf_a.high"}).ok


def test_a_code_fenced_answer_is_read_like_the_probe_reads_it():
    fenced = '```json\n{"mug": "shelf_a.low", "mug#2": "UNPLACED", "pen": "UNPLACED"}\n```'
    assert check(fenced).ok


def test_a_surface_outside_the_room_is_unknown():
    room = {k: v for k, v in SURFACES.items() if k != "cabinet_a.drawer_1"}
    v = check_answer(json.dumps({"mug": "cabinet_a.drawer_1", "mug#2": "UNPLACED", "pen": "UNPLACED"}), False,
                     POOL, room, answer_schema(POOL, list(room)), max_tokens=MAX_TOKENS)
    assert v.hard == ["unknown surfaces: mug -> 'cabinet_a.drawer_1'"]
