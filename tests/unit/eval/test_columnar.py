"""The columnar scorer (eval.columnar) against the pure-Python reference (eval.metrics,
eval.parsec_metrics, score.check_predictions): every figure of every report equal to 1e-12, and
the same refusals with the same messages, on each kind of predictions file the tests have."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pandas as pd
import pytest
from support.dataset_fixtures import goal_predictions
from unit.eval.test_score import PERFECT, _dataset

from apor.errors import InputError
from apor.eval import columnar
from apor.eval.models.base import by_object
from apor.eval.models.majority import majority_answers
from apor.eval.score import (
    InvalidPredictionsError,
    load_scenarios,
    score_answers,
    score_frame,
    score_predictions,
)
from apor.models import UNPLACED


def differences(a: object, b: object, path: str = "") -> list[str]:
    """Where two reports' dictionaries differ (floats to 1e-12)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if list(a) != list(b):
            return [f"{path}: keys {list(a)} != {list(b)}"]
        return [d for k in a for d in differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} != {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if math.isclose(a, b, rel_tol=0, abs_tol=1e-12) else [f"{path}: {a} != {b}"]
    return [] if (a == b and type(a) is type(b)) else [f"{path}: {a!r} != {b!r}"]


def assert_same(columnar_report, reference_report) -> None:
    found = differences(columnar_report.to_dict(per_scenario=True), reference_report.to_dict(per_scenario=True))
    assert found == [], found[:10]
    assert columnar_report.scenarios == reference_report.scenarios  # ScenarioScore, ParsecScore, HistoryCounts


@pytest.fixture(scope="module")
def dataset(synthetic_dataset: Path) -> Path:
    """The exported synthetic world (twins, both splits, three profiles)."""
    return synthetic_dataset


def _files(dataset, tmp_path):
    """name -> (frame, allow_missing): the prediction files the tests score."""
    goal = goal_predictions(dataset)
    rng = random.Random(21)
    scenarios = {s.scenario_id: s for rows in load_scenarios(dataset).values() for s in rows}
    abstain = goal.assign(surface_id=UNPLACED)
    shuffled = goal.assign(surface_id=[rng.choice(scenarios[sid].surfaces) for sid in goal["scenario_id"]])
    partial = shuffled[[rng.random() < 0.7 for _ in range(len(shuffled))]]  # objects left out, whole scenarios too
    partial = partial[partial["scenario_id"].isin(sorted(set(partial["scenario_id"]))[::2])]
    majority = by_object(majority_answers, list(scenarios.values()))
    return {"perfect": (goal, False), "all-UNPLACED": (abstain, False), "random": (shuffled, False),
            "partial, allow_missing": (partial, True), "majority (eval's model)": (majority, False)}


@pytest.mark.parametrize("name", ["perfect", "all-UNPLACED", "random", "partial, allow_missing", "majority (eval's model)"])
@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_a_file_scores_as_the_reference_scores_it(dataset, tmp_path, name, suffix):
    frame, allow_missing = _files(dataset, tmp_path)[name]
    path = tmp_path / f"predictions{suffix}"
    frame.to_parquet(path, index=False) if suffix == ".parquet" else frame.to_csv(path, index=False)
    got = score_predictions(dataset, path, allow_missing=allow_missing)
    want = score_predictions(dataset, path, allow_missing=allow_missing, reference=True)
    assert_same(got, want)
    assert got.n_scenarios > 0 and (got.n_missing_predictions > 0) == allow_missing


def test_in_memory_frames_and_model_answers_score_as_the_reference(dataset, tmp_path):
    """score_frame (records in memory) and score_answers (`apor eval`: the last answer wins, an
    answer without a surface or for nothing is ignored) on the eval model's and random answers."""
    scenarios = load_scenarios(dataset)
    for frame, allow_missing in _files(dataset, tmp_path).values():
        assert_same(score_frame(scenarios, frame, allow_missing=allow_missing),
                    score_frame(scenarios, frame, allow_missing=allow_missing, reference=True))
        answers = frame.reset_index(drop=True)
        noisy = pd.concat([answers, answers.iloc[::3].assign(surface_id=UNPLACED),  # later rows win
                           answers.iloc[1::5].assign(surface_id=None),  # no answer after all
                           pd.DataFrame([("nobody", "ghost", UNPLACED)], columns=answers.columns)], ignore_index=True)
        for rows in (answers, noisy):
            assert_same(score_answers(scenarios, rows, label="m"), score_answers(scenarios, rows, label="m", reference=True))


def test_the_hand_made_dataset_scores_as_the_reference(tmp_path):
    """Swapped twins, a twin on a surface another already fills, a corrupted pair (tests/unit/eval/test_score.py)."""
    ds = _dataset(tmp_path)
    path = tmp_path / "perfect.csv"
    pd.DataFrame(PERFECT, columns=["scenario_id", "instance_id", "surface_id"]).to_csv(path, index=False)
    assert_same(score_predictions(ds, path), score_predictions(ds, path, reference=True))


def _bad_files(dataset):
    goal = goal_predictions(dataset)
    sid, other = goal["scenario_id"].iloc[0], goal["scenario_id"].iloc[-1]
    shown = next(s for s in load_scenarios(dataset)["clean"] if s.partial)
    extra = pd.DataFrame(
        [("nobody\x1b[31m", "mug", "shelf"), (sid, "ghost", UNPLACED), (shown.scenario_id, shown.partial[0].instance_id, UNPLACED),
         (sid, goal["instance_id"].iloc[0], "roof"), (sid, goal["instance_id"].iloc[0], UNPLACED), ("", "x", "y"),
         *[(f"nobody-{i}", "x", "y") for i in range(7)]],
        columns=goal.columns)
    return {
        "every kind at once": pd.concat([extra.iloc[:3], goal.iloc[2:], extra.iloc[3:]], ignore_index=True),
        "duplicates that agree": pd.concat([goal, goal.iloc[:3]], ignore_index=True),
        "missing objects": goal[goal["scenario_id"] != other].iloc[1:],
        "surface outside S+ only": goal.assign(surface_id=["x" if i % 50 == 0 else s for i, s in enumerate(goal["surface_id"])]),
    }


@pytest.mark.parametrize("case", ["every kind at once", "duplicates that agree", "missing objects", "surface outside S+ only"])
def test_bad_predictions_are_refused_with_the_reference_message(dataset, tmp_path, case):
    path = tmp_path / "bad.parquet"
    _bad_files(dataset)[case].to_parquet(path, index=False)
    with pytest.raises(InvalidPredictionsError) as want:
        score_predictions(dataset, path, reference=True)
    with pytest.raises(InvalidPredictionsError) as got:
        score_predictions(dataset, path)
    assert str(got.value) == str(want.value)
    assert got.value.problems == want.value.problems


def test_a_scenario_id_twice_is_refused_as_the_reference_refuses_it(dataset):
    scenarios = load_scenarios(dataset)
    doubled = {"clean": scenarios["clean"], "errors": [*scenarios["errors"], scenarios["clean"][0]]}
    frame = goal_predictions(dataset)
    with pytest.raises(InputError) as want:
        score_frame(doubled, frame, dataset="ds", reference=True)
    with pytest.raises(InputError) as got:
        score_frame(doubled, frame, dataset="ds")
    assert str(got.value) == str(want.value)


def test_batches_split_scenarios_without_changing_a_figure(dataset, tmp_path, monkeypatch):
    """Several batches per file (problems and missing objects gathered across them) give the
    figures and the message of one batch."""
    frame, _ = _files(dataset, tmp_path)["partial, allow_missing"]
    path = tmp_path / "partial.parquet"
    frame.to_parquet(path, index=False)
    whole = score_predictions(dataset, path, allow_missing=True)
    with pytest.raises(InvalidPredictionsError) as one_batch:
        score_predictions(dataset, path)
    monkeypatch.setattr(columnar, "BATCH_SCENARIOS", 7)
    assert_same(score_predictions(dataset, path, allow_missing=True), whole)
    with pytest.raises(InvalidPredictionsError) as many_batches:
        score_predictions(dataset, path)
    assert str(many_batches.value) == str(one_batch.value)
