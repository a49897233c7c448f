"""Stage 4: controlled abstention (round_half_up, reduce_unplaced, reduce_all)."""

from __future__ import annotations

import random
from decimal import Decimal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apor.models import UNPLACED, Arrangement, Placement, Provenance
from apor.seeding import derive_rng
from apor.stages.abstention import reduce_all, reduce_unplaced, round_half_up

PROV = Provenance(model="m", dialect="json_schema", request_hash="0" * 64, attempts=1)


def make(placements: list[tuple[str, str]], arrangement_id: str = "room-1-kitchen-a0") -> Arrangement:
    return Arrangement(
        arrangement_id=arrangement_id, env_id="room-1-kitchen", user_id="room-1", profile_id="room", room="kitchen",
        index=int(arrangement_id.rsplit("-a", 1)[1]), provenance=PROV,
        placements=[Placement(instance_id=i, object_id=i.split("#")[0], surface_id=s) for i, s in placements],
    )


@pytest.mark.parametrize(
    "ratio, n, expected",
    [
        (0.4, 5, 2),  # 2.0
        (0.4, 4, 2),  # 1.6
        (0.4, 3, 1),  # 1.2
        (0.4, 1, 0),  # 0.4
        (0.4, 0, 0),
        (0.5, 1, 1),  # half rounds up, not to even
        (0.5, 3, 2),  # 1.5
        (0.5, 5, 3),  # 2.5 (banker's rounding would give 2)
        (0.25, 2, 1),  # 0.5
        (0.25, 6, 2),  # 1.5
        (0.145, 100, 15),  # exactly 14.5; the float product is 14.499999999999998
        (0.0, 7, 0),
        (1.0, 7, 7),
        (1, 3, 3),
    ],
)
def test_round_half_up(ratio, n, expected):
    assert round_half_up(ratio, n) == expected


def test_round_half_up_uses_the_written_decimal_not_the_binary_float():
    assert 0.145 * 100 < 14.5  # the trap the function must avoid
    assert round(0.145 * 100) == 14
    assert round_half_up(0.145, 100) == 15
    assert round_half_up(Decimal("0.145"), 100) == 15


@pytest.mark.parametrize("ratio, n", [(-0.1, 3), (1.5, 3), (0.4, -1)])
def test_round_half_up_rejects_out_of_range(ratio, n):
    with pytest.raises(ValueError):
        round_half_up(ratio, n)


def test_round_half_up_rejects_non_numbers():
    with pytest.raises(TypeError):
        round_half_up("0.4", 3)  # type: ignore[arg-type]


def test_reduce_keeps_40_percent_of_five_unplaced_and_every_placed_object_in_order():
    a = make([("mug", "shelf_a.top"), ("pen", UNPLACED), ("mug#2", UNPLACED), ("book", "desk_a.top"),
              ("cup", UNPLACED), ("lamp", UNPLACED), ("vase", UNPLACED)])
    r = reduce_unplaced(a, 0.4, random.Random(1))
    assert r.n_unplaced == 2
    assert [p for p in r.placements if p.surface_id != UNPLACED] == [p for p in a.placements if p.surface_id != UNPLACED]
    positions = [a.placements.index(p) for p in r.placements]
    assert positions == sorted(positions)  # a subsequence: order preserved
    assert r.model_dump(exclude={"placements", "n_objects", "n_unplaced"}) == a.model_dump(
        exclude={"placements", "n_objects", "n_unplaced"}
    )


def test_reduce_without_unplaced_objects_changes_nothing():
    a = make([("mug", "shelf_a.top"), ("pen", "desk_a.top")])
    assert reduce_unplaced(a, 0.4, random.Random(0)) == a


def test_reduce_all_unplaced_arrangement():
    a = make([(f"o{i}", UNPLACED) for i in range(10)])
    r = reduce_unplaced(a, 0.4, random.Random(3))
    assert r.n_objects == r.n_unplaced == 4


def test_reduce_half_of_one_unplaced_keeps_it():
    a = make([("mug", "shelf_a.top"), ("pen", UNPLACED)])
    assert reduce_unplaced(a, 0.5, random.Random(0)).placements == a.placements


def test_choice_does_not_depend_on_listing_order():
    items = [("mug", "s.top")] + [(f"o{i}", UNPLACED) for i in range(9)]
    a = make(items)
    shuffled = items[:]
    random.Random(5).shuffle(shuffled)
    b = make(shuffled)
    kept_a = {p.instance_id for p in reduce_unplaced(a, 0.4, random.Random(42)).placements}
    kept_b = {p.instance_id for p in reduce_unplaced(b, 0.4, random.Random(42)).placements}
    assert kept_a == kept_b


def test_reduce_all_uses_one_derived_generator_per_arrangement():
    arrangements = [make([(f"o{i}", UNPLACED) for i in range(12)] + [("mug", "s.top")], f"room-1-kitchen-a{j}") for j in range(4)]
    out = reduce_all(arrangements, 0.4, master_seed=99)
    assert [a.arrangement_id for a in out] == [a.arrangement_id for a in arrangements]
    for a, r in zip(arrangements, out):
        assert r == reduce_unplaced(a, 0.4, derive_rng(99, a.arrangement_id, "reduce"))
    # independent of which other arrangements are processed and in which order
    assert reduce_all(arrangements[2:3], 0.4, 99) == [out[2]]
    assert reduce_all(arrangements[::-1], 0.4, 99) == out[::-1]
    # the same objects are unplaced in every arrangement, yet the choices differ by arrangement id
    assert len({frozenset(p.instance_id for p in r.placements) for r in out}) > 1
    # and with the master seed
    assert reduce_all(arrangements, 0.4, 100) != out


@settings(max_examples=150, deadline=None)
@given(
    surfaces=st.lists(st.sampled_from([UNPLACED, "a.top", "b.shelf_1", "c.drawer"]), max_size=25),
    ratio=st.sampled_from([0.0, 0.1, 0.25, 0.3, 0.4, 0.5, 0.6, 0.75, 1.0]),
    seed=st.integers(0, 2**32),
)
def test_reduce_properties(surfaces, ratio, seed):
    a = make([(f"obj{i}" if i % 3 else f"obj{i - 1}#2" if i else "obj0", s) for i, s in enumerate(surfaces)])
    r = reduce_unplaced(a, ratio, random.Random(seed))
    n = a.n_unplaced
    assert r.n_unplaced == int(Decimal(str(ratio)) * n + Decimal("0.5"))  # half-up, by definition
    assert {p.instance_id for p in r.placements if p.surface_id == UNPLACED} <= {
        p.instance_id for p in a.placements if p.surface_id == UNPLACED
    }
    assert [p for p in r.placements if p.surface_id != UNPLACED] == [p for p in a.placements if p.surface_id != UNPLACED]
    it = iter(a.placements)
    assert all(any(p == q for q in it) for p in r.placements)
