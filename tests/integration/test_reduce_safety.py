"""`apor reduce` on an exported dataset leaves it as it was or replaces it with a consistent one,
and says which (issue 17, item 4). Real `apor run` / `apor reduce` / `apor validate` subprocesses
against the fault server; the kills come at chosen points (tests/support/paused_apor.py), not by timing."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from apor.config import load_config
from apor.reviews import ReviewStore
from integration.test_review_survival import kill_at, write_reviews
from integration.test_run_faults import _apor, _env, _leftovers, project, server  # noqa: F401 (fixtures)

#: Inside the staged build (a Parquet file half-written) and right after each rename of the swap.
KILL_POINTS = {
    "writing the new reduced arrangements": "reduced50.parquet",
    "writing the scenarios": "clean.parquet",
    "reviews moved into the new folder": "rename:*/.apor-mini.new-*/reviews",
    "folders exchanged, old one not yet deleted": "exchange",
}


def _set_ratio(project: Path, ratio: float) -> None:
    mini = project / "configs/mini.yaml"
    mini.write_text(re.sub(r"(?m)^abstention_ratio: .*$", f"abstention_ratio: {ratio}", mini.read_text()))


def _validate(dataset: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", "validate", str(dataset)], capture_output=True, text=True,
                          timeout=300)


def _manifest(dataset: Path) -> dict:
    return json.loads((dataset / "manifest.json").read_text())


@pytest.fixture
def dataset(project, server) -> Path:
    """A mini dataset from a real `apor run` (abstention_ratio 0.4, the model named by APOR_LLM_MODEL)."""
    run = _apor(project, server)
    assert run.returncode == 0, run.stderr[-3000:]
    return load_config(project / "configs/mini.yaml").dataset_dir


def test_reduce_at_another_ratio_rewrites_the_whole_dataset_consistently(project, server, dataset):
    before = _manifest(dataset)
    _set_ratio(project, 0.5)
    reduce = _apor(project, server, command="reduce")
    assert reduce.returncode == 0, reduce.stderr[-3000:]
    check = _validate(dataset)
    assert check.returncode == 0, check.stdout[-3000:]
    assert "dataset: rewrote " in reduce.stdout and "arrangements/reduced50.parquet" in reduce.stdout, reduce.stdout
    after = _manifest(dataset)
    assert after["config"]["abstention_ratio"] == 0.5 and after["evaluation_variant"] == "reduced50"
    assert not (dataset / "arrangements/reduced40.parquet").exists() and not (dataset / "scenarios/reduced40").exists()
    assert after["llm"] == before["llm"]
    assert {k: v for k, v in after["config"].items() if k != "abstention_ratio"} == \
        {k: v for k, v in before["config"].items() if k != "abstention_ratio"}
    assert _leftovers(dataset.parent) == []

    again = _apor(project, server)  # what `apor run` at that ratio builds, file for file
    assert again.returncode == 0, again.stderr[-3000:]
    assert _manifest(dataset)["files"] == after["files"] and _manifest(dataset)["config_hash"] == after["config_hash"]


def test_reduce_without_the_llm_model_in_the_shell_changes_nothing(project, server, dataset):
    before = {p.relative_to(dataset).as_posix(): p.read_bytes() for p in dataset.rglob("*") if p.is_file()}
    env = {k: v for k, v in _env(server).items() if k != "APOR_LLM_MODEL"}
    reduce = subprocess.run([sys.executable, "-m", "apor", "reduce", "--config", str(project / "configs/mini.yaml")],
                            env=env, capture_output=True, text=True, timeout=300)
    assert reduce.returncode == 0, reduce.stderr[-3000:]
    after = {p.relative_to(dataset).as_posix(): p.read_bytes() for p in dataset.rglob("*") if p.is_file()}
    assert after == before  # the manifest's llm record and config hash included
    assert "dataset: unchanged" in reduce.stdout, reduce.stdout


def test_reduce_with_another_seed_is_refused_in_one_line(project, server, dataset):
    before = _manifest(dataset)
    mini = project / "configs/mini.yaml"
    mini.write_text(re.sub(r"(?m)^seed: .*$", "seed: 7", mini.read_text()))
    reduce = _apor(project, server, command="reduce")
    assert reduce.returncode == 2 and "Traceback" not in reduce.stderr, reduce.stderr
    assert len(reduce.stderr.strip().splitlines()) == 1 and "seed" in reduce.stderr and "apor run" in reduce.stderr
    assert _manifest(dataset) == before


@pytest.mark.parametrize("stop", list(KILL_POINTS.values()), ids=list(KILL_POINTS))
def test_a_reduce_killed_at_any_point_leaves_the_old_or_the_new_dataset(project, server, dataset, tmp_path, stop):
    reviews = write_reviews(dataset, "ann", 20)
    _set_ratio(project, 0.5)
    kill_at(project, server, tmp_path, stop, command="reduce")

    # As the kill left it (before any recovery): one complete dataset, README facts and manifest agreeing.
    check = _validate(dataset)
    assert check.returncode == 0, check.stdout[-3000:]
    assert _manifest(dataset)["evaluation_variant"] in ("reduced40", "reduced50")

    rerun = _apor(project, server, command="reduce")
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert re.search(r"dataset: (unchanged|rewrote )", rerun.stdout), rerun.stdout
    assert _validate(dataset).returncode == 0
    assert _manifest(dataset)["evaluation_variant"] == "reduced50"
    assert ReviewStore(dataset / "reviews/reviews.sqlite").reviews() == reviews
    assert _leftovers(dataset.parent) == []
    assert not (dataset / "arrangements/reduced40.parquet").exists()
