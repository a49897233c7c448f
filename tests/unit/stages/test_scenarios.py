"""Stage 5: scenario modes, checked against the definitions (DESIGN.md "5. Scenarios")."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apor.models import UNPLACED, Arrangement, Environment, Placement, Provenance, Scenario
from apor.stages.abstention import reduce_all
from apor.schema import CLEAN_MODES, ERROR_MODES
from apor.stages.scenarios import build_scenarios, scenario_coverage

PROV = Provenance(model="m", dialect="json_schema", request_hash="0" * 64, attempts=1)
SEED = 20260101
KE = {5: 1, 10: 2, 15: 3}


def env(env_id: str = "room-1-kitchen", n_surfaces: int = 6) -> Environment:
    user_id, room = env_id.rsplit("-", 1)
    return Environment(
        env_id=env_id, user_id=user_id, profile_id=user_id.split("-")[0], room=room,
        furniture_ids=["shelf_a", "desk_b"], surface_ids=[f"shelf_a.s{i}" if i % 2 else f"desk_b.s{i}" for i in range(n_surfaces)],
        complexity=0.5, complexity_tercile="mid",
    )


def arrangement(e: Environment, index: int, placements: list[tuple[str, str]]) -> Arrangement:
    return Arrangement(
        arrangement_id=f"{e.env_id}-a{index}", env_id=e.env_id, user_id=e.user_id, profile_id=e.profile_id, room=e.room,
        index=index, provenance=PROV,
        placements=[Placement(instance_id=i, object_id=i.split("#")[0], surface_id=s) for i, s in placements],
    )


def with_placed(e: Environment, index: int, n_placed: int, n_unplaced: int = 2) -> Arrangement:
    items = [(f"obj{j}", e.surface_ids[j % len(e.surface_ids)]) for j in range(n_placed)]
    items += [(f"thing{j}", UNPLACED) for j in range(n_unplaced)]
    return arrangement(e, index, items)


def modes_of(scenarios: list[Scenario], target: str) -> set[str]:
    return {s.mode for s in scenarios if s.target_arrangement_id == target}


# ------------------------------------------------------------------ the definitions, as an oracle


def check_against_definitions(arrangements: list[Arrangement], envs: list[Environment], clean, errors, variant="raw"):
    by_env: dict[str, list[Arrangement]] = {}
    for a in arrangements:
        by_env.setdefault(a.env_id, []).append(a)
    envs_by_id = {e.env_id: e for e in envs}
    scenarios = {s.scenario_id: s for s in clean + errors}
    assert len(scenarios) == len(clean) + len(errors)
    assert all(s.mode in CLEAN_MODES for s in clean) and all(s.mode in ERROR_MODES for s in errors)
    expected_ids = set()
    for env_id, group in by_env.items():
        e = envs_by_id[env_id]
        group = sorted(group, key=lambda a: a.index)
        for target in group:
            placed = [p for p in target.placements if p.surface_id != UNPLACED]
            unplaced = [p for p in target.placements if p.surface_id == UNPLACED]
            if len(group) < 2:
                assert modes_of(clean + errors, target.arrangement_id) == set()
                continue
            # a mode is feasible only if it leaves something actionable: `empty` needs an object
            want = ({"empty"} if target.placements else set()) | ({"missing1"} if placed else set())
            for k, n_err in KE.items():
                if len(placed) > k:
                    want.add(f"placed{k}_correct")
                    if len(e.surface_ids) >= 2:
                        want.add(f"placed{k}_err{n_err}")
            assert modes_of(clean + errors, target.arrangement_id) == want
            expected_ids |= {f"{target.arrangement_id}-{m}" for m in want}
            for mode in want:
                s = scenarios[f"{target.arrangement_id}-{mode}"]
                assert len(s.actionable) >= 1  # something to predict, so the scenario can be scored
                assert s.variant == variant
                assert (s.env_id, s.user_id, s.profile_id, s.room) == (e.env_id, e.user_id, e.profile_id, e.room)
                assert s.goal == target.placements
                assert s.surfaces == e.surface_ids + [UNPLACED]
                others = [a for a in group if a is not target]
                assert s.history_ids == [a.arrangement_id for a in others]
                assert s.history == [a.placements for a in others]
                in_scene = {p.instance_id for p in s.partial}
                assert len(in_scene) == len(s.partial)
                assert all(p.surface_id in e.surface_ids for p in s.partial)  # real surfaces only
                assert [(a.instance_id, a.object_id) for a in s.actionable] == [
                    (p.instance_id, p.object_id) for p in target.placements if p.instance_id not in in_scene
                ]
                assert {p.instance_id for p in unplaced} <= {a.instance_id for a in s.actionable}
                truth = {p.instance_id: p.surface_id for p in target.placements}
                wrong = {p.instance_id for p in s.partial if truth[p.instance_id] != p.surface_id}
                if mode == "empty":
                    assert s.partial == [] and (s.k, s.n_errors) == (None, 0)
                    assert len(s.actionable) == len(target.placements)
                elif mode == "missing1":
                    assert (s.k, s.n_errors) == (None, 0) and not wrong
                    assert len(s.partial) == len(placed) - 1 and set(in_scene) < {p.instance_id for p in placed}
                    assert s.partial == [p for p in placed if p.instance_id in in_scene]
                elif mode.endswith("_correct"):
                    k = int(mode[len("placed"):-len("_correct")])
                    assert (s.k, s.n_errors) == (k, 0) and not wrong and s.injected_errors == []
                    assert len(s.partial) == k and in_scene <= {p.instance_id for p in placed}
                else:
                    k = int(mode[len("placed"):mode.index("_err")])
                    n_err = KE[k]
                    pair = scenarios[f"{target.arrangement_id}-placed{k}_correct"]
                    assert (s.k, s.n_errors) == (k, n_err)
                    assert in_scene == {p.instance_id for p in pair.partial}  # paired: the same k objects
                    assert s.actionable == pair.actionable
                    assert len(wrong) == n_err == len(s.injected_errors)
                    assert {x.instance_id for x in s.injected_errors} == wrong
                    shown = {p.instance_id: p.surface_id for p in s.partial}
                    for x in s.injected_errors:
                        assert x.true_surface_id == truth[x.instance_id]
                        assert x.shown_surface_id == shown[x.instance_id] != x.true_surface_id
                        assert x.shown_surface_id in e.surface_ids and x.shown_surface_id != UNPLACED
                        assert x.object_id == x.instance_id.split("#")[0]
                    assert not wrong & {a.instance_id for a in s.actionable}  # context only
                    # the correct ones are where they belong, in goal order
                    assert [p.instance_id for p in s.partial] == [p.instance_id for p in pair.partial]
    assert set(scenarios) == expected_ids


# ------------------------------------------------------------------ hypothesis

SURFACE_CHOICE = st.one_of(st.just(UNPLACED), st.integers(0, 9))


@st.composite
def worlds(draw):
    n_envs = draw(st.integers(1, 3))
    envs, arrangements = [], []
    for e_i in range(n_envs):
        e = env(f"room-{e_i + 1}-kitchen", n_surfaces=draw(st.integers(1, 8)))
        envs.append(e)
        n_arr = draw(st.integers(0, 6))
        indices = sorted(draw(st.sets(st.integers(0, 7), min_size=n_arr, max_size=n_arr)))
        for index in indices:
            n_objects = draw(st.integers(0, 22))
            p_unplaced = draw(st.sampled_from([0.0, 0.2, 0.5, 1.0]))
            items, names = [], [f"o{j}" for j in range(n_objects)]
            for j, name in enumerate(names):
                if j and draw(st.booleans()) and draw(st.booleans()):
                    name = f"o{j - 1}#2"  # a second instance of the previous object
                if any(i == name for i, _ in items):
                    name = f"o{j}"
                if draw(st.floats(0, 1)) < p_unplaced:
                    surface = UNPLACED
                else:
                    surface = e.surface_ids[draw(st.integers(0, len(e.surface_ids) - 1))]
                items.append((name, surface))
            arrangements.append(arrangement(e, index, items))
    return envs, arrangements


@settings(max_examples=120, deadline=None)
@given(worlds(), st.integers(0, 2**31))
def test_scenarios_follow_the_definitions(world, seed):
    envs, arrangements = world
    clean, errors = build_scenarios(arrangements, envs, "raw", seed)
    check_against_definitions(arrangements, envs, clean, errors)
    assert all(len(s.actionable) >= 1 for s in clean + errors)  # nothing unscorable is built


@settings(max_examples=60, deadline=None)
@given(worlds(), st.integers(0, 2**31))
def test_raw_and_reduced_share_their_choices_and_order_does_not_matter(world, seed):
    envs, arrangements = world
    raw = build_scenarios(arrangements, envs, "raw", seed)
    reduced_arrangements = reduce_all(arrangements, 0.4, seed)
    reduced = build_scenarios(reduced_arrangements, envs, "reduced40", seed)
    check_against_definitions(reduced_arrangements, envs, reduced.clean, reduced.errors, "reduced40")
    raw_by_id = {s.scenario_id: s for s in raw.clean + raw.errors}
    red_by_id = {s.scenario_id: s for s in reduced.clean + reduced.errors}
    assert all(len(s.actionable) >= 1 for s in reduced.clean + reduced.errors)
    # the placed objects decide feasibility, except that a target the reduction leaves without any
    # object has nothing actionable, so no `empty` scenario
    objectless = {a.arrangement_id for a in reduced_arrangements if not a.placements}
    assert set(red_by_id) <= set(raw_by_id)
    assert set(raw_by_id) - set(red_by_id) == {sid for sid in raw_by_id if sid.removesuffix("-empty") in objectless}
    for sid, s in red_by_id.items():
        assert s.partial == raw_by_id[sid].partial
        assert s.injected_errors == raw_by_id[sid].injected_errors
    shuffled = arrangements[:]
    random.Random(seed).shuffle(shuffled)
    assert build_scenarios(shuffled, envs[::-1], "raw", seed) == raw


# ------------------------------------------------------------------ feasibility edge cases


def test_no_placed_object_gives_only_empty():
    e = env()
    arrangements = [with_placed(e, 0, 0, n_unplaced=4), with_placed(e, 1, 3)]
    clean, errors = build_scenarios(arrangements, [e], "raw", SEED)
    assert modes_of(clean, f"{e.env_id}-a0") == {"empty"}
    s = next(s for s in clean if s.scenario_id == f"{e.env_id}-a0-empty")
    assert [a.instance_id for a in s.actionable] == [f"thing{j}" for j in range(4)]
    check_against_definitions(arrangements, [e], clean, errors)


def test_arrangement_without_objects_gives_no_scenario_as_nothing_is_actionable():
    e = env()
    arrangements = [arrangement(e, 0, []), with_placed(e, 1, 3)]
    clean, errors = build_scenarios(arrangements, [e], "raw", SEED)
    assert modes_of(clean + errors, f"{e.env_id}-a0") == set()
    assert modes_of(clean, f"{e.env_id}-a1") == {"empty", "missing1"}  # still the other's history
    assert all(len(s.actionable) >= 1 for s in clean + errors)
    check_against_definitions(arrangements, [e], clean, errors)


def test_all_unplaced_target_reduced_to_nothing_with_abstention_ratio_0():
    e = env()
    raw = [with_placed(e, 0, 0, n_unplaced=3), with_placed(e, 1, 7)]
    reduced = reduce_all(raw, 0, SEED)
    assert reduced[0].placements == []
    clean, errors = build_scenarios(reduced, [e], "reduced0", SEED)
    assert modes_of(clean + errors, f"{e.env_id}-a0") == set()
    assert modes_of(clean, f"{e.env_id}-a1") == {"empty", "missing1", "placed5_correct"}
    assert all(len(s.actionable) >= 1 for s in clean + errors)
    check_against_definitions(reduced, [e], clean, errors, "reduced0")
    raw_clean, _ = build_scenarios(raw, [e], "raw", SEED)
    assert modes_of(raw_clean, f"{e.env_id}-a0") == {"empty"}  # the raw target still has 3 objects


@pytest.mark.parametrize("k", [5, 10, 15])
def test_exactly_k_placed_is_infeasible_and_k_plus_one_feasible(k):
    e = env()
    exact, more = with_placed(e, 0, k), with_placed(e, 1, k + 1)
    clean, errors = build_scenarios([exact, more], [e], "raw", SEED)
    assert f"placed{k}_correct" not in modes_of(clean, exact.arrangement_id)
    assert f"placed{k}_err{KE[k]}" not in modes_of(errors, exact.arrangement_id)
    assert f"placed{k}_correct" in modes_of(clean, more.arrangement_id)
    assert f"placed{k}_err{KE[k]}" in modes_of(errors, more.arrangement_id)
    check_against_definitions([exact, more], [e], clean, errors)


def test_all_modes_of_a_rich_target():
    e = env()
    arrangements = [with_placed(e, 0, 18, n_unplaced=2), with_placed(e, 1, 4)]
    clean, errors = build_scenarios(arrangements, [e], "raw", SEED)
    assert modes_of(clean, f"{e.env_id}-a0") == set(CLEAN_MODES)
    assert modes_of(errors, f"{e.env_id}-a0") == set(ERROR_MODES)
    assert [s.mode for s in clean if s.target_arrangement_id.endswith("a0")] == list(CLEAN_MODES)
    check_against_definitions(arrangements, [e], clean, errors)


def test_all_unplaced_target():
    e = env()
    arrangements = [with_placed(e, 0, 0, n_unplaced=20), with_placed(e, 1, 0, n_unplaced=1)]
    clean, errors = build_scenarios(arrangements, [e], "raw", SEED)
    assert [s.mode for s in clean] == ["empty", "empty"] and errors == []
    assert all(len(s.actionable) == len(s.goal) for s in clean)


def test_duplicate_instances_are_distinct_objects_of_one_canonical_id():
    e = env()
    items = [("mug", e.surface_ids[0]), ("mug#2", e.surface_ids[1]), ("pen", UNPLACED), ("pen#2", e.surface_ids[2])]
    items += [(f"obj{j}", e.surface_ids[j % 6]) for j in range(5)]
    arrangements = [arrangement(e, 0, items), with_placed(e, 1, 2)]
    clean, errors = build_scenarios(arrangements, [e], "raw", SEED)
    check_against_definitions(arrangements, [e], clean, errors)
    s = next(s for s in clean if s.scenario_id == f"{e.env_id}-a0-placed5_correct")
    assert {p.object_id for p in s.goal if p.instance_id.startswith("mug")} == {"mug"}
    assert "pen" in {a.instance_id for a in s.actionable}  # UNPLACED target, always actionable


def test_errors_need_a_wrong_real_surface():
    e = env(n_surfaces=1)
    arrangements = [with_placed(e, 0, 7), with_placed(e, 1, 1)]
    clean, errors = build_scenarios(arrangements, [e], "raw", SEED)
    assert "placed5_correct" in modes_of(clean, f"{e.env_id}-a0") and errors == []


def test_single_arrangement_env_yields_none_and_short_envs_use_what_exists():
    solo, short = env("room-1-kitchen"), env("room-1-office")
    arrangements = [with_placed(solo, 2, 8), with_placed(short, 0, 8), with_placed(short, 3, 8), with_placed(short, 5, 6)]
    clean, errors = build_scenarios(arrangements, [solo, short, env("room-2-office")], "raw", SEED)
    assert not [s for s in clean + errors if s.env_id == solo.env_id]
    s = next(s for s in clean if s.scenario_id == "room-1-office-a3-empty")
    assert s.history_ids == ["room-1-office-a0", "room-1-office-a5"]
    assert scenario_coverage(arrangements, [solo, short, env("room-2-office")]) == {
        "environments": 3,
        "environments_with_scenarios": 1,
        "environments_with_one_arrangement": 1,
        "environments_without_arrangements": 1,
    }


def test_choices_depend_on_the_target_and_seed_only():
    e = env()
    a0, a1, a2 = with_placed(e, 0, 16), with_placed(e, 1, 16), with_placed(e, 2, 16)
    two = {s.scenario_id: s for s in build_scenarios([a0, a1], [e], "raw", SEED).clean}
    three = {s.scenario_id: s for s in build_scenarios([a0, a1, a2], [e], "raw", SEED).clean}
    for sid, s in two.items():
        assert three[sid].partial == s.partial  # adding an arrangement changes the history, not the choices
    other_seed = {s.scenario_id: s for s in build_scenarios([a0, a1], [e], "raw", SEED + 1).clean}
    assert any(other_seed[sid].partial != s.partial for sid, s in two.items())
    # a0 and a1 have the same placed objects, yet their choices are their own
    assert two[f"{e.env_id}-a0-placed5_correct"].partial != two[f"{e.env_id}-a1-placed5_correct"].partial or (
        two[f"{e.env_id}-a0-missing1"].partial != two[f"{e.env_id}-a1-missing1"].partial
    )


def test_bad_inputs_are_refused():
    e = env()
    good = with_placed(e, 0, 3)
    with pytest.raises(ValueError, match="unknown environment"):
        build_scenarios([good], [], "raw", SEED)
    stray = arrangement(e, 1, [("mug", "sofa_a.seat")])
    with pytest.raises(ValueError, match="not in"):
        build_scenarios([good, stray], [e], "raw", SEED)
    with pytest.raises(ValueError, match="twice"):
        build_scenarios([good, good], [e], "raw", SEED)


def test_the_cyclic_gc_pause_is_restored():
    import gc

    from apor.models import cyclic_gc_paused

    e = env()
    arrangements = [with_placed(e, 0, 6), with_placed(e, 1, 6)]
    assert gc.isenabled()
    build_scenarios(arrangements, [e], "raw", SEED)
    assert gc.isenabled()
    with cyclic_gc_paused():
        assert not gc.isenabled()
        build_scenarios(arrangements, [e], "raw", SEED)
        assert not gc.isenabled()  # nested: left as the caller set it
    assert gc.isenabled()
    with pytest.raises(ValueError):
        build_scenarios(arrangements, [], "raw", SEED)
    assert gc.isenabled()


# ------------------------------------------------------------------ the seed's effects


def choices(arrangements: list[Arrangement], e: Environment, seed: int, target: str) -> dict[str, object]:
    """What every random choice of `target` picked: the object missing1 removed, the objects
    placed{k} kept, and the (object, shown surface) pairs its _err twin corrupted."""
    clean, errors = build_scenarios(arrangements, [e], "raw", seed)
    by_mode = {s.mode: s for s in clean + errors if s.target_arrangement_id == target}
    placed = {p.instance_id for p in by_mode["empty"].goal if p.surface_id != UNPLACED}
    picked: dict[str, object] = {"missing1": placed - {p.instance_id for p in by_mode["missing1"].partial}}
    for mode, s in by_mode.items():
        if mode.endswith("_correct"):
            picked[mode] = [p.instance_id for p in s.partial]
        elif "_err" in mode:
            picked[mode] = [(x.instance_id, x.shown_surface_id) for x in s.injected_errors]
    return picked


def test_one_seed_always_gives_the_same_scenarios_and_another_seed_other_ones():
    e = env()
    arrangements = [with_placed(e, 0, 18), with_placed(e, 1, 18)]
    target = arrangements[0].arrangement_id
    again = choices(arrangements, e, SEED, target)
    assert choices(arrangements, e, SEED, target) == again
    # every choice follows the seed: over a few seeds, each mode picks something else at least once
    others = [choices(arrangements, e, seed, target) for seed in range(SEED + 1, SEED + 6)]
    assert sorted(again) == sorted(CLEAN_MODES[1:] + ERROR_MODES)
    for mode, picked in again.items():
        assert any(o[mode] != picked for o in others), mode


def test_two_targets_with_the_same_objects_get_choices_of_their_own():
    e = env()
    arrangements = [with_placed(e, 0, 18), with_placed(e, 1, 18), with_placed(e, 2, 18)]
    per_target = [choices(arrangements, e, SEED, a.arrangement_id) for a in arrangements]
    for mode in per_target[0]:
        assert len({repr(c[mode]) for c in per_target}) > 1, mode


def test_the_choices_for_a_seed_are_those_the_benchmark_was_published_with():
    # A regression pin: the released dataset was built with these choices; a change of the
    # seeding (the master seed, the arrangement id or the purpose of a draw) changes the benchmark.
    e = env()
    arrangements = [with_placed(e, 0, 16), with_placed(e, 1, 16)]
    picked = choices(arrangements, e, SEED, arrangements[0].arrangement_id)
    assert picked["missing1"] == {"obj10"}
    assert picked["placed5_correct"] == ["obj4", "obj6", "obj7", "obj11", "obj15"]
    assert picked["placed5_err1"] == [("obj6", "desk_b.s2")]
    assert picked["placed10_err2"] == [("obj4", "shelf_a.s3"), ("obj11", "desk_b.s2")]


def test_coverage_counts_environments_by_how_many_arrangements_they_have():
    envs = [env(f"room-{i}-kitchen") for i in range(1, 6)]
    arrangements = [with_placed(e, i, 6) for e, n in zip(envs, (0, 1, 2, 3, 2)) for i in range(n)]
    assert scenario_coverage(arrangements, envs) == {
        "environments": 5,
        "environments_with_scenarios": 3,  # two arrangements are enough
        "environments_with_one_arrangement": 1,
        "environments_without_arrangements": 1,
    }
