"""A rerun of `apor eval` into an eval folder it wrote before: the files the old manifest lists
that the new run does not write are removed (a 5-seed run's pem-seed46.parquet would otherwise
stay, and `--sweep`, which reads every pem-seed*.parquet, would mix it in), nothing else is ever
touched, and the sweep's files are listed in the manifest."""

from __future__ import annotations

import json

import pytest
from support.eval_fixtures import fixture_dataset
from integration.test_eval_report import eval_config

from apor.eval.layout import EvalLayout
from apor.eval.run import run_eval, run_sweep
from apor.io import sha256_file

#: cslm and apollo send the fixture checkout's texts (tests/support/parsec_checkout.py).
pytestmark = pytest.mark.usefixtures("fixture_parsec")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return fixture_dataset(tmp_path_factory.mktemp("eval_rerun"))


def _eval(dataset, server, tmp_path, seeds, models=("pem", "cslm")):
    config = eval_config(tmp_path, server, models=list(models), seeds=seeds)
    return run_eval(dataset, config, tmp_path / "out", progress=False, pem_workers=1)


def _listed(layout: EvalLayout) -> dict[str, str]:
    return json.loads(layout.manifest.read_text())["files"]


def test_a_rerun_removes_the_earlier_runs_files_and_the_sweep_sees_only_its_seeds(dataset, fault_server, tmp_path,
                                                                                  no_llm_env):
    server = fault_server()
    layout = EvalLayout(tmp_path / "out")
    _eval(dataset, server, tmp_path, [42, 43])
    assert [p.name for p in layout.seeded_predictions("pem")] == ["pem-seed42.parquet", "pem-seed43.parquet"]
    mine = layout.root / "notes.md"  # not apor's: never touched
    mine.write_text("my notes\n")
    outside = tmp_path / "outside.parquet"  # a manifest entry that leaves the folder: never followed
    outside.write_text("keep\n")
    manifest = json.loads(layout.manifest.read_text())
    manifest["files"]["../outside.parquet"] = "0" * 64
    layout.manifest.write_text(json.dumps(manifest))

    _eval(dataset, server, tmp_path, [42])
    assert [p.name for p in layout.seeded_predictions("pem")] == ["pem-seed42.parquet"]
    assert mine.read_text() == "my notes\n" and outside.read_text() == "keep\n"
    listed = _listed(layout)
    assert "predictions/pem-seed43.parquet" not in listed and "../outside.parquet" not in listed
    for rel, digest in listed.items():
        assert sha256_file(layout.root / rel) == digest, rel

    swept = run_sweep(dataset, layout, taus=[0.0, 0.05, 2.0])
    assert set(swept.frame["seed"]) == {42}, "the sweep reads this run's PEM seeds only"
    listed = _listed(layout)
    for rel in ("sweep.parquet", "sweep.md"):
        assert sha256_file(layout.root / rel) == listed[rel], rel
    assert "metrics.parquet" in listed  # the run's own files stay listed


def test_a_rerun_with_fewer_models_removes_the_others_answers(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server()
    layout = EvalLayout(tmp_path / "out")
    _eval(dataset, server, tmp_path, [42], models=("random", "majority", "pem"))
    assert layout.predictions("majority", None).is_file()
    _eval(dataset, server, tmp_path, [42], models=("pem",))
    assert not layout.predictions("majority", None).exists() and not layout.seeded_predictions("random")
    assert sorted(p.name for p in layout.predictions_dir.iterdir()) == ["pem-seed42.parquet"]
