"""`apor score` as a user runs it: a perfect predictions file scores 1, a bad one is refused."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest
from support.dataset_fixtures import goal_predictions
from support.dataset_fixtures import write_dataset

from apor.models import UNPLACED
from apor.schema import DEFAULT_REDUCED


def _score(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", "score", *args], capture_output=True, text=True, timeout=300)


def test_perfect_predictions_score_one(tmp_path):
    dataset = write_dataset(tmp_path).path
    predictions = tmp_path / "perfect.csv"
    goal_predictions(dataset).to_csv(predictions, index=False)
    run = _score(str(predictions), "--dataset", str(dataset), "--json", str(tmp_path / "summary.json"))
    assert run.returncode == 0, run.stderr
    assert "Table III" in run.stdout or "pa_mix" in run.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["overall"]["pa_mix"] == 1.0
    assert summary["parsec"]["overall"] == {"sed": 0.0, "ipc": 0.0, "igo": 0.0, "placement_accuracy": 1.0}
    assert set(summary["parsec"]["by_profile"]) == set(summary["by_profile"])
    for kind in ("seen", "unseen"):
        assert summary["history"][kind]["accuracy"] == 1.0 and summary["history"][kind]["objects"] > 0


def _profile_balanced(frame: pd.DataFrame, column: str) -> float:
    return float(frame.groupby("profile_id")[column].mean().mean())


def test_abstaining_everywhere_scores_as_parsec_defines_it(tmp_path):
    """Every actionable object predicted UNPLACED: the expected figures are worked out here from
    the scenario file itself. Each goal-placed actionable object is off its surface (SED) and
    missing from every predicted group, while the shown objects keep their goal groups (IGO, the
    same count); the seen / unseen split pools the goal-UNPLACED objects, the only right ones."""
    dataset = write_dataset(tmp_path).path
    frame = goal_predictions(dataset)
    frame["surface_id"] = UNPLACED
    predictions = tmp_path / "abstain.parquet"
    frame.to_parquet(predictions)
    run = _score(str(predictions), "--dataset", str(dataset), "--json", str(tmp_path / "summary.json"))
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())

    clean = pd.read_parquet(dataset / "scenarios" / DEFAULT_REDUCED / "clean.parquet",
                            columns=["profile_id", "actionable", "goal", "history"])
    rows, pooled = [], {"seen": [0, 0], "unseen": [0, 0]}  # kind -> [right, objects]
    for s in clean.itertuples():
        goal = {g["instance_id"]: (g["object_id"], g["surface_id"]) for g in s.goal}
        placed = [goal[a["instance_id"]][0] for a in s.actionable if goal[a["instance_id"]][1] != UNPLACED]
        n = len(s.actionable)
        rows.append({"profile_id": s.profile_id, "sed": len(placed), "ipc": len(set(placed)), "igo": len(placed),
                     "placement_accuracy": (n - len(placed)) / n})
        seen = {p["object_id"] for demonstration in s.history for p in demonstration}
        for a in s.actionable:
            object_id, target = goal[a["instance_id"]]
            counts = pooled["seen" if object_id in seen else "unseen"]
            counts[0] += target == UNPLACED
            counts[1] += 1
    expected = pd.DataFrame(rows)
    assert expected["sed"].sum() > 0 and expected["ipc"].lt(expected["sed"]).any()  # twins are among them
    got = summary["parsec"]["overall"]
    for metric in ("sed", "ipc", "igo", "placement_accuracy"):
        assert got[metric] == pytest.approx(_profile_balanced(expected, metric)), metric
    assert got["placement_accuracy"] == pytest.approx(summary["overall"]["pa_mix"])
    for profile, figures in summary["parsec"]["by_profile"].items():
        assert figures["sed"] == pytest.approx(expected.loc[expected["profile_id"] == profile, "sed"].mean())
    for kind, (right, objects) in pooled.items():
        assert summary["history"][kind] == {"accuracy": pytest.approx(right / objects), "objects": objects}


def test_a_surface_outside_the_scenario_is_refused(tmp_path):
    dataset = write_dataset(tmp_path).path
    frame = goal_predictions(dataset)
    frame.loc[0, "surface_id"] = "no_such_furniture.top"
    predictions = tmp_path / "bad.parquet"
    frame.to_parquet(predictions)
    run = _score(str(predictions), "--dataset", str(dataset))
    assert run.returncode == 1  # data invalid: predictions refused
    assert "bad.parquet" in run.stderr and "no_such_furniture.top" in run.stderr
    assert "Traceback" not in run.stderr


HOSTILE_PREDICTIONS = {
    # name: (file name, bytes builder from a good CSV's text)
    "latin-1 CSV": ("latin1.csv", lambda good: (good + "caf\u00e9,x,y\n").encode("latin-1")),
    "ragged CSV": ("ragged.csv", lambda good: (good + "a,b,c,d,e\n").encode()),
    "binary junk named .csv": ("junk.csv", lambda good: bytes(range(256)) * 4),
    "CSV named .parquet": ("fake.parquet", lambda good: good.encode()),
    "truncated Parquet": ("cut.parquet", None),
    "empty CSV": ("empty.csv", lambda good: b""),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_PREDICTIONS))
def test_a_hostile_predictions_file_is_one_line_naming_it(tmp_path, case):
    dataset = write_dataset(tmp_path).path
    name, build = HOSTILE_PREDICTIONS[case]
    good = goal_predictions(dataset)
    path = tmp_path / name
    if build is None:
        good.to_parquet(path)
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:
        path.write_bytes(build(good.to_csv(index=False)))
    run = _score(str(path), "--dataset", str(dataset))
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert name in run.stderr


def test_a_damaged_scenario_file_is_one_line_naming_it(tmp_path):
    dataset = write_dataset(tmp_path).path
    predictions = tmp_path / "perfect.csv"
    goal_predictions(dataset).to_csv(predictions, index=False)
    clean = dataset / "scenarios" / DEFAULT_REDUCED / "clean.parquet"
    clean.write_bytes(b"PAR1 not a footer")
    run = _score(str(predictions), "--dataset", str(dataset))
    assert run.returncode == 2, run.stderr
    assert "clean.parquet" in run.stderr
    assert "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1
