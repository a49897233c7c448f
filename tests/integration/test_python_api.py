"""The Python API for notebooks (docs/python.md, issue 29 item 7): each section's snippet is read
from the page and run as it stands, in a folder holding datasets/apor-mini (the fixture dataset),
so the page cannot drift from the code; then what it returned is checked."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest
from support.dataset_fixtures import write_dataset

from apor.eval.score import score_predictions

PAGE = Path(__file__).resolve().parents[2] / "docs" / "python.md"


def snippet(heading: str) -> str:
    """The Python block of the page's section `## heading`."""
    section = PAGE.read_text(encoding="utf-8").split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]
    found = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(found) == 1, f"{PAGE.name}: section {heading!r} has {len(found)} Python blocks"
    return found[0]


@pytest.fixture(scope="module")
def here(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("notebook")
    write_dataset(root, name="apor-mini")
    return root


def run(heading: str, here: Path, monkeypatch: pytest.MonkeyPatch) -> dict:
    monkeypatch.chdir(here)
    namespace: dict = {}
    exec(compile(snippet(heading), f"{PAGE.name}: {heading}", "exec"), namespace)
    return namespace


def test_loading_a_split(here, monkeypatch):
    done = run("Loading a split: `apor.load`", here, monkeypatch)
    counts = json.loads((here / "datasets/apor-mini/stats.json").read_text())["by_variant"]
    assert len(done["clean"]) == counts["reduced40"]["scenarios"]["clean"]
    assert len(done["errors"]) == counts["reduced40"]["scenarios"]["errors"]
    assert len(done["raw"]) == counts["raw"]["arrangements"]


def test_scoring_a_dataframe(here, monkeypatch, tmp_path):
    done = run("Scoring a DataFrame: `apor.score`", here, monkeypatch)
    scores = done["scores"]
    assert scores.overall["pa_place"] == 0.0 and scores.overall["pa_abs"] == 1.0  # everything abstains
    as_a_file = tmp_path / "unplaced.parquet"
    done["predictions"].to_parquet(as_a_file)
    by_command = score_predictions(here / "datasets/apor-mini", as_a_file)
    assert scores.overall.to_dict() == pytest.approx(by_command.overall.to_dict())
    assert scores.profiles["pa_mix"].mean() == pytest.approx(scores.overall["pa_mix"])  # unweighted over profiles
    assert list(scores.profiles.columns) == ["name", "scenarios", "pa_mix", "pa_place", "pa_abs"]
    assert scores.profiles["scenarios"].sum() == len(done["clean"]) == len(scores.scenarios)
    assert "Table III" in scores.markdown


def test_evaluating_models_in_memory_and_writing_only_when_asked(here, monkeypatch):
    done = run("Evaluating models: `apor.evaluate`", here, monkeypatch)
    result, written = done["result"], done["written"]
    assert result.files == [] and result.run.layout is None
    eval_folder = here / "datasets/apor-mini.eval"
    assert written.files[-1] == Path("datasets/apor-mini.eval/manifest.json")
    assert json.loads((eval_folder / "manifest.json").read_text())["models"] == ["majority"]  # the first call wrote nothing
    assert set(result.metrics["model"]) == {"majority", "random"} and set(result.metrics["seed"]) == {42, 43}
    assert result.overall.loc[("majority", 43), "pa_mix"] == result.scores["majority"][43].overall["pa_mix"]
    assert set(result.predictions["random"]) == {42, 43}


def test_table_iii_from_the_metrics_is_not_their_plain_mean(here, monkeypatch):
    done = run("Table III from metrics.parquet", here, monkeypatch)
    pd.testing.assert_frame_equal(done["table_iii"], done["result"].overall.sort_index(), check_names=False)
    assert not done["plain"].round(9).equals(done["table_iii"].round(9)), "the page's warning holds on this data"
