"""PARSEC's SED, IPC, IGO and placement accuracy: hand-computed scenes, a brute force, the scorer."""

from __future__ import annotations

import doctest
import itertools
from collections import Counter

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from apor.eval import parsec_metrics
from apor.eval.metrics import score_scenario
from apor.eval.parsec_metrics import (
    ParsecScore,
    count_scenes,
    grouping_costs,
    incorrectly_grouped,
    parsec_scenario,
    scene_metrics,
)
from apor.models import UNPLACED
from support.scenario_fixtures import make_scenario

U = UNPLACED


def _metrics(goal: dict[str, list[str]], predicted: dict[str | None, list[str]], n_removed: int) -> ParsecScore:
    """Scenes as {surface: [object ids]} (predicted surface None: no answer)."""
    g = [(o, s) for s, objects in goal.items() for o in objects]
    p = [(o, s) for s, objects in predicted.items() for o in objects]
    return scene_metrics([o for o, _ in g], [s for _, s in g], [o for o, _ in p], [s for _, s in p], n_removed=n_removed)


# (goal, predicted, n_removed, (SED, IPC, IGO)): the table of parsec_metrics' docstring, and more.
CASES = {
    "one twin off its surface": ({"a": ["mug", "mug"]}, {"a": ["mug"], "b": ["mug"]}, 2, (1, 1, 1)),
    "both twins moved together": ({"a": ["mug", "mug"]}, {"b": ["mug", "mug"]}, 2, (2, 1, 0)),
    "twins swapped with each other": ({"a": ["mug"], "b": ["mug"]}, {"b": ["mug"], "a": ["mug"]}, 2, (0, 0, 0)),
    "missed abstention: SED only": ({U: ["pen"], "a": ["cup"]}, {"a": ["pen", "cup"]}, 2, (1, 1, 0)),
    "abstention kept": ({U: ["pen"], "a": ["cup"]}, {U: ["pen"], "a": ["cup"]}, 2, (0, 0, 0)),
    "nothing placed: empty predicted clusters": ({"a": ["cup"], "b": ["pen"]}, {U: ["cup", "pen"]}, 2, (2, 2, 2)),
    "greedy a-a, b-b would cost 4": ({"a": ["x"], "b": ["v", "w", "y", "z"]}, {"a": ["v", "w", "x", "y", "z"]}, 5,
                                    (4, 4, 1)),
    "no answer for a placed object": ({"a": ["cup", "pen"]}, {"a": ["cup"], None: ["pen"]}, 2, (1, 1, 1)),
    "no answer for an UNPLACED goal": ({"a": ["cup"], U: ["pen"]}, {"a": ["cup"], None: ["pen"]}, 2, (1, 1, 0)),
    "groups kept, a goal group split": ({"a": ["x", "y"], "b": ["z"]}, {"a": ["x"], "b": ["y", "z"]}, 3, (1, 1, 1)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_hand_computed_scenes(case):
    goal, predicted, n_removed, expected = CASES[case]
    score = _metrics(goal, predicted, n_removed)
    assert (score.sed, score.ipc, score.igo) == expected
    assert score.placement_accuracy == pytest.approx((n_removed - expected[0]) / n_removed)


def test_the_optimal_assignment_is_not_the_greedy_one():
    """Goal a: x, b: v w y z; predicted a: v w x y z, b empty. Pairing each goal surface with its
    own (or greedily with its cheapest free cluster, a first) costs 0 + 4; IGO's assignment
    crosses them: goal a -> empty b (x missing: 1), goal b -> a (0)."""
    surfaces, g, p = count_scenes((list("xvwyz"), ["a", "b", "b", "b", "b"]), (list("vwxyz"), ["a"] * 5))
    costs = grouping_costs(g, p)
    assert surfaces == ["a", "b"]
    assert costs.tolist() == [[0, 1], [0, 4]]
    assert np.trace(costs) == 4  # the greedy / identity pairing
    assert incorrectly_grouped(g, p) == 1


def test_an_empty_predicted_cluster_costs_its_whole_goal_group():
    _, g, p = count_scenes((["cup", "cup", "pen"], ["a", "a", "b"]), (["cup", "cup", "pen"], [U, U, "b"]))
    real = [0, 1]  # a, b (first appearance); UNPLACED is row 2
    assert incorrectly_grouped(g[real], p[real]) == 2


def test_a_scene_with_no_real_surface_groups_nothing():
    assert _metrics({U: ["pen"]}, {U: ["pen"]}, 1) == ParsecScore(n_removed=1, sed=0, ipc=0, igo=0)


# ---------------------------------------------------------------- against a brute force

VOCAB = ["mug", "pen", "cup"]  # few ids, so twins are common
REAL = ["a", "b", "c"]


def _brute_force(goal: list[tuple[str, str]], predicted: list[tuple[str, str | None]]) -> tuple[int, int, int]:
    """PARSEC's definitions read literally: the unmatched list walks the predicted surfaces (an
    unanswered object sits on its own surface, matching no goal surface), removing each object
    found among the goal surface's remaining objects; IGO tries every permutation of the real
    surfaces (all of them, empty ones included)."""
    unmatched: list[str] = []
    for surface in [*REAL, U, None]:
        left = Counter(o for o, s in goal if s == surface)
        for o, s in predicted:
            if s != surface:
                continue
            if left[o]:
                left[o] -= 1
            else:
                unmatched.append(o)
    goal_clusters = [Counter(o for o, s in goal if s == r) for r in REAL]
    pred_clusters = [Counter(o for o, s in predicted if s == r) for r in REAL]
    igo = min(sum(sum((goal_clusters[i] - pred_clusters[j]).values()) for i, j in enumerate(perm))
              for perm in itertools.permutations(range(len(REAL))))
    return len(unmatched), len(set(unmatched)), igo


scenes = st.lists(st.tuples(st.sampled_from(VOCAB), st.sampled_from([*REAL, U]), st.sampled_from([*REAL, U, None])),
                  min_size=1, max_size=9)


@settings(max_examples=300, deadline=None)
@given(scenes)
def test_matches_a_brute_force_over_all_permutations(objects):
    goal = [(o, g) for o, g, _ in objects]
    predicted = [(o, p) for o, _, p in objects]
    score = scene_metrics([o for o, _ in goal], [s for _, s in goal], [o for o, _ in predicted],
                          [s for _, s in predicted], n_removed=len(objects))
    assert (score.sed, score.ipc, score.igo) == _brute_force(goal, predicted)


# ---------------------------------------------------------------- on scenarios

SURF = ["a", "b", "c"]
INSTANCES = ["mug", "mug#2", "pen", "cup", "cup#2", "key"]


def test_the_predicted_scene_is_the_partial_scene_plus_the_predictions():
    goal = {"mug": "a", "mug#2": "b", "pen": U, "cup": "a", "key": "c"}
    s = make_scenario("room-1-kitchen-a0-placed2_correct", goal, ["mug#2", "pen", "key"], surfaces=SURF,
                      mode="placed2_correct")
    # shown: mug, cup on a. mug#2 on a joins its twin (goal b), pen placed (goal U), key missing.
    score = parsec_scenario(s, {"mug#2": "a", "pen": "c"})
    assert score == ParsecScore(n_removed=3, sed=3, ipc=3, igo=2)  # b loses mug, c loses key
    assert score.placement_accuracy == 0
    assert parsec_scenario(s, {"mug#2": "b", "pen": U, "key": "c"}) == ParsecScore(n_removed=3, sed=0, ipc=0, igo=0)


def test_a_corrupted_partial_scene_counts_in_sed():
    goal = {"mug": "a", "pen": "b", "cup": "c"}
    s = make_scenario("room-1-kitchen-a0-placed2_err1", goal, ["cup"], surfaces=SURF, shown={"pen": "a"},
                      mode="placed2_err1")
    score = parsec_scenario(s, {"cup": "c"})
    assert (score.sed, score.igo, score.placement_accuracy) == (1, 1, 0.0)  # pen stays where it was shown


clean_scenarios = st.builds(
    lambda targets, chosen, answers: (targets, [i for i, c in zip(INSTANCES, chosen) if c or targets[i] == U], answers),
    st.fixed_dictionaries({i: st.sampled_from([*SURF, U]) for i in INSTANCES}),
    st.lists(st.booleans(), min_size=len(INSTANCES), max_size=len(INSTANCES)),
    st.fixed_dictionaries({i: st.sampled_from([*SURF, U, None]) for i in INSTANCES}),
)


@settings(max_examples=200, deadline=None)
@given(clean_scenarios)
def test_on_a_clean_scenario_placement_accuracy_is_pa_mix(case):
    targets, actionable, answers = case
    assume(actionable)
    s = make_scenario("room-1-kitchen-a0-placed2_correct", targets, actionable, surfaces=SURF, mode="placed2_correct")
    predicted = {i: answers[i] for i in actionable}
    score = parsec_scenario(s, predicted)
    assert score.placement_accuracy == pytest.approx(score_scenario(s, predicted).pa_mix)
    assert score.ipc <= score.sed <= score.n_removed


def test_docstring_examples_hold():
    result = doctest.testmod(parsec_metrics, raise_on_error=False)
    assert result.attempted >= 8
    assert result.failed == 0
