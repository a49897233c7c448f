"""pa_mix / pa_place / pa_abs on hand-computed cases, and the two-level macro mean."""

from __future__ import annotations

import doctest
import math

import pytest

from apor.eval import metrics
from apor.eval.metrics import (
    ScenarioScore,
    ScoringError,
    Triplet,
    aggregate,
    by_mode,
    by_tercile,
    matched_instances,
    profile_means,
    score_objects,
    score_scenario,
)
from apor.models import UNPLACED
from support.scenario_fixtures import make_scenario

U = UNPLACED


def _objs(targets: dict[str, str]) -> list[tuple[str, str, str]]:
    return [(i, i.split("#")[0], t) for i, t in targets.items()]


# (targets, predictions, expected (mix, place, abs)): the table in metrics.py's docstring and more.
CASES = [
    # duplicates swapped: interchangeable instances, both correct
    ({"mug": "shelf", "mug#2": "drawer"}, {"mug": "drawer", "mug#2": "shelf"}, (1.0, 1.0, None)),
    # both on shelf, one predicted drawer: min(2, 1) = 1 correct on shelf
    ({"mug": "shelf", "mug#2": "shelf"}, {"mug": "shelf", "mug#2": "drawer"}, (0.5, 0.5, None)),
    # twin split between a surface and UNPLACED, both predicted UNPLACED
    ({"mug": "shelf", "mug#2": U}, {"mug": U, "mug#2": U}, (0.5, 0.0, 1.0)),
    # all abstention: pa_place undefined
    ({"pen": U, "cup": U}, {"pen": U, "cup": "top"}, (0.5, None, 0.5)),
    ({"pen": U, "cup": U}, {"pen": U, "cup": U}, (1.0, None, 1.0)),
    # no abstention target: pa_abs undefined, and predicting UNPLACED is simply wrong
    ({"pen": "top", "cup": "shelf"}, {"pen": U, "cup": "shelf"}, (0.5, 0.5, None)),
    # mixed, one abstention missed
    ({"pen": "top", "cup": U, "key": "top"}, {"pen": "top", "cup": "top", "key": "top"}, (2 / 3, 1.0, 0.0)),
    # the same surface for two different objects does not make them interchangeable
    ({"pen": "top", "cup": "shelf"}, {"pen": "shelf", "cup": "top"}, (0.0, 0.0, None)),
    # a missing prediction counts as wrong
    ({"pen": "top", "cup": U}, {"pen": "top"}, (0.5, 1.0, 0.0)),
    ({"pen": "top", "cup": U}, {"pen": "top", "cup": None}, (0.5, 1.0, 0.0)),
]


@pytest.mark.parametrize(("targets", "predicted", "expected"), CASES)
def test_hand_computed_cases(targets, predicted, expected):
    s = score_objects(_objs(targets), predicted)
    got = (s.pa_mix, s.pa_place, s.pa_abs)
    for g, e in zip(got, expected):
        if e is None:
            assert g is None
        else:
            assert g == pytest.approx(e)


def test_counts_of_duplicates_three_ways():
    # mug on shelf twice, mug#3 on drawer... at most two instances in APOR, but the rule is general
    s = score_objects(
        [("mug", "mug", "shelf"), ("mug#2", "mug", "shelf"), ("mug#3", "mug", "drawer")],
        {"mug": "drawer", "mug#2": "drawer", "mug#3": "shelf"},
    )
    # shelf: min(2 targets, 1 predicted) = 1; drawer: min(1, 2) = 1
    assert (s.correct_place, s.n_place) == (2, 3)


# (targets, predictions, the instances coloured right): what the viewer shows must be what is counted.
MATCHES = [
    ({"mug": "shelf", "mug#2": "drawer"}, {"mug": "drawer", "mug#2": "shelf"}, {"mug", "mug#2"}),
    ({"mug": "shelf", "mug#2": "shelf"}, {"mug": "shelf", "mug#2": "drawer"}, {"mug"}),
    # one of two guesses on shelf can be right: the instance whose own target is shelf
    ({"mug": "drawer", "mug#2": "shelf"}, {"mug": "shelf", "mug#2": "shelf"}, {"mug#2"}),
    ({"mug": "shelf", "mug#2": U}, {"mug": U, "mug#2": U}, {"mug#2"}),
    ({"pen": "top", "cup": "shelf"}, {"pen": "shelf", "cup": "top"}, set()),
    ({"pen": "top", "cup": U}, {"pen": "top"}, {"pen"}),
]


@pytest.mark.parametrize(("targets", "predicted", "right"), MATCHES)
def test_matched_instances(targets, predicted, right):
    assert matched_instances(_objs(targets), predicted) == right


@pytest.mark.parametrize(("targets", "predicted", "expected"), CASES)
def test_matched_instances_are_what_the_scores_count(targets, predicted, expected):
    s = score_objects(_objs(targets), predicted)
    assert len(matched_instances(_objs(targets), predicted)) == s.correct_place + s.correct_abs


def test_empty_actionable_is_an_error():
    with pytest.raises(ScoringError, match="no actionable object"):
        score_objects([], {})


def test_score_scenario_reads_targets_from_goal_and_ignores_partial():
    sc = make_scenario(
        "room-1-kitchen-a0-placed1_err1",
        goal={"mug": "shelf", "mug#2": "drawer", "pen": U, "key": "top"},
        actionable=["mug#2", "pen"],
        surfaces=["shelf", "drawer", "top"],
        shown={"key": "shelf"},  # corrupted context, not scored
        mode="placed1_err1",
    )
    # mug#2 predicted shelf: its twin (on shelf) is in the partial scene, not actionable -> wrong
    s = score_scenario(sc, {"mug#2": "shelf", "pen": U}, split="errors")
    assert (s.n_place, s.n_abs, s.correct_place, s.correct_abs) == (1, 1, 0, 1)
    assert s.pa_mix == 0.5 and s.split == "errors" and s.mode == "placed1_err1"


def test_score_scenario_with_empty_actionable_names_the_scenario():
    sc = make_scenario("x-a0-empty", goal={"mug": "shelf"}, actionable=[], surfaces=["shelf"])
    with pytest.raises(ScoringError, match="x-a0-empty"):
        score_scenario(sc, {})


def _score(sid, profile, tercile, mode, n_place, n_abs, c_place, c_abs, split="clean"):
    return ScenarioScore(sid, profile, tercile, mode, split, n_place, n_abs, c_place, c_abs)


def test_macro_over_scenarios_then_over_profiles():
    scores = [
        # profile A: three scenarios, mix 1, 0, 0.5 -> 0.5; place 1, None, 0.5 -> 0.75; abs None, 0, 0.5 -> 0.25
        _score("a1", "A", "low", "empty", 2, 0, 2, 0),
        _score("a2", "A", "low", "missing1", 0, 3, 0, 0),
        _score("a3", "A", "mid", "empty", 2, 2, 1, 1),
        # profile B: one scenario with many objects; micro pooling would let it dominate
        _score("b1", "B", "high", "empty", 0, 10, 0, 10),
    ]
    per = profile_means(scores)
    assert per["A"] == Triplet(0.5, 0.75, 0.25)
    assert per["B"] == Triplet(1.0, None, 1.0)
    overall = aggregate(scores)
    assert overall.pa_mix == pytest.approx(0.75)
    assert overall.pa_place == pytest.approx(0.75)  # B has no placement target: skipped, not 0
    assert overall.pa_abs == pytest.approx(0.625)


def test_metric_undefined_everywhere_stays_none():
    scores = [_score("a", "A", "low", "empty", 3, 0, 1, 0), _score("b", "B", "low", "empty", 1, 0, 1, 0)]
    t = aggregate(scores)
    assert t.pa_abs is None
    assert t.pa_mix == pytest.approx((1 / 3 + 1) / 2)


def test_breakdowns_by_tercile_and_mode():
    scores = [
        _score("a1", "A", "high", "placed5_correct", 4, 0, 4, 0),
        _score("a1e", "A", "high", "placed5_err1", 4, 0, 2, 0, split="errors"),
        _score("a2", "A", "low", "empty", 2, 2, 0, 2),
        _score("b1", "B", "low", "empty", 1, 1, 1, 1),
    ]
    terc = by_tercile(scores)
    assert list(terc) == ["low", "high"]  # paper order, absent terciles left out
    assert terc["low"].pa_mix == pytest.approx((0.5 + 1.0) / 2)
    assert terc["high"].pa_mix == pytest.approx((1.0 + 0.5) / 2)
    modes = by_mode(scores)
    assert modes["placed5_correct"].pa_mix == 1.0
    assert modes["placed5_err1"].pa_mix == 0.5
    assert modes["empty"] == Triplet(0.75, 0.5, 1.0)


def test_nan_is_skipped_like_none():
    assert metrics._mean([0.5, math.nan, None, 1.0]) == 0.75
    assert metrics._mean([math.nan]) is None


def test_the_terciles_are_table_v():
    assert "Table V:" in by_tercile.__doc__ and "Table IV" not in by_tercile.__doc__


def test_docstring_examples_hold():
    result = doctest.testmod(metrics, raise_on_error=False)
    assert result.attempted >= 5
    assert result.failed == 0
