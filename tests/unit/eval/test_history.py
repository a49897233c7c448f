"""Accuracy on the actionable objects seen and unseen in the scenario's history (issue 18)."""

from __future__ import annotations

import pandas as pd
import pytest

from apor.eval.metrics import HistoryCounts, history_counts, pooled_history, score_scenario
from apor.eval.score import score_in_full, score_predictions
from apor.models import UNPLACED
from support.scenario_fixtures import make_scenario, write_dataset

U = UNPLACED
SURF = ["a", "b", "c"]


def _scenario(sid="room-1-kitchen-a0-empty", profile_id="room", history=({"mug": U, "pen": "a"}, {"box": "c"})):
    goal = {"mug": "a", "mug#2": "b", "pen": "a", "cup": U, "key": "c"}
    return make_scenario(sid, goal, list(goal), surfaces=SURF, history=history, profile_id=profile_id)


def test_seen_means_anywhere_in_the_history_and_twins_share_it():
    # mug seen (on UNPLACED: still seen, as PEM trains its embedding), so mug#2 is seen too; pen seen;
    # cup and key unseen. Right: mug on b (counts for the twin whose goal is b), pen, cup.
    counts = history_counts(_scenario(), {"mug": "b", "mug#2": "c", "pen": "a", "cup": U, "key": "a"})
    assert counts == HistoryCounts(n_seen=3, correct_seen=2, n_unseen=2, correct_unseen=1)


def test_counts_add_up_to_pa_mix():
    s = _scenario()
    predicted = {"mug": "b", "mug#2": "a", "pen": "c", "cup": "a", "key": "c"}
    counts, triplet = history_counts(s, predicted), score_scenario(s, predicted)
    assert counts.n_seen + counts.n_unseen == triplet.n_actionable
    assert (counts.correct_seen + counts.correct_unseen) / triplet.n_actionable == pytest.approx(triplet.pa_mix)


def test_no_history_leaves_everything_unseen():
    counts = history_counts(_scenario(history=()), {"mug": "a"})  # the others have no answer: wrong
    assert counts == HistoryCounts(n_seen=0, correct_seen=0, n_unseen=5, correct_unseen=1)


def test_pooled_over_objects_not_averaged_over_scenarios():
    one = score_in_full(_scenario(), {"mug": "a", "mug#2": "b", "pen": "a", "cup": U, "key": "c"})  # 3/3, 2/2
    two = score_in_full(_scenario("room-1-kitchen-a1-empty", history=({"key": "a"},)), {"key": "a"})  # 0/1 seen, 0/4
    pooled = pooled_history([one, two])
    assert pooled == {"seen": {"accuracy": 3 / 4, "objects": 4}, "unseen": {"accuracy": 2 / 6, "objects": 6}}
    assert pooled_history([]) == {"seen": {"accuracy": None, "objects": 0}, "unseen": {"accuracy": None, "objects": 0}}


def test_the_score_report_pools_the_clean_scenarios_only(tmp_path):
    clean = [_scenario(), _scenario("lowreach-1-kitchen-a0-empty", profile_id="lowreach", history=())]
    errors = [make_scenario("room-1-kitchen-a0-placed2_err1", {"mug": "a", "pen": "b", "key": "c"}, ["key"],
                            surfaces=SURF, shown={"pen": "a"}, history=({"key": "c"},), mode="placed2_err1")]
    ds = write_dataset(tmp_path / "ds", clean, errors)
    rows = [(s.scenario_id, a.instance_id, "a") for s in clean + errors for a in s.actionable]
    path = tmp_path / "all_a.csv"
    pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id"]).to_csv(path, index=False)
    report = score_predictions(ds, path)
    # Clean: the first scenario's seen mug, mug#2, pen: mug (goal a) and pen right; unseen cup, key wrong.
    # The second has no history: 5 unseen, mug and pen right. The corrupted scenario's key is not pooled.
    assert report.history == {"seen": {"accuracy": 2 / 3, "objects": 3}, "unseen": {"accuracy": 2 / 7, "objects": 7}}
    assert report.to_dict()["history"] == report.history
