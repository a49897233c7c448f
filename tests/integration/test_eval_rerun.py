"""A rerun of `apor eval` into an eval folder it wrote before (eval/kept.py, issue 29 item 3).

- Same dataset, variant, limit, seeds and config: the earlier run's other models are kept, never
  rewritten, and the report, metrics.parquet and eval.json cover every model the folder holds.
- Other settings, and the folder holds a model the run does not rerun: refused in one line
  naming the difference, before any request, nothing touched.
- Other settings, every model rerun: the earlier run is replaced and the files it listed that
  the new run does not write are removed and named (a 2-seed run's pem-seed43.parquet would
  otherwise stay, and `--sweep`, which reads every pem-seed*.parquet, would mix it in); a file
  apor did not list is never touched, and the sweep's files are listed in the manifest.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest
from integration.test_eval_report import LIMIT, eval_config
from integration.test_eval_safety import apor, one_line, snapshot
from support.eval_fixtures import fixture_dataset

from apor.eval.kept import KeptFilesError
from apor.eval.layout import EvalLayout
from apor.eval.run import run_eval, run_sweep
from apor.io import sha256_file

#: cslm and apollo send the fixture checkout's texts (tests/support/parsec_checkout.py).
pytestmark = pytest.mark.usefixtures("fixture_parsec")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return fixture_dataset(tmp_path_factory.mktemp("eval_rerun"))


def _eval(dataset, server, tmp_path, seeds, models=("pem", "cslm"), **fields):
    config = eval_config(tmp_path, server, models=list(models), seeds=seeds, **fields)
    return run_eval(dataset, config, tmp_path / "out", progress=False, pem_workers=1)


def _listed(layout: EvalLayout) -> dict[str, str]:
    return json.loads(layout.manifest.read_text())["files"]


def _rows(metrics: pd.DataFrame, models) -> pd.DataFrame:
    rows = metrics[metrics["model"].isin(models)].sort_values(["model", "seed", "scenario_id"])
    return rows.reset_index(drop=True).astype({c: float for c in ("pa_place", "pa_abs", "t_s")})


def test_a_run_of_other_models_keeps_the_earlier_ones_and_reports_them_all(dataset, fault_server, tmp_path,
                                                                           no_llm_env):
    server = fault_server(gemma_roles=False)  # a model with a system role: the eval keeps system turns
    layout = EvalLayout(tmp_path / "out")
    first = _eval(dataset, server, tmp_path, [42, 43], models=("random", "majority", "pem"))
    answers = {rel: digest for rel, digest in _listed(layout).items() if rel.startswith("predictions/")}
    assert len(answers) == 5  # random and PEM per seed, majority once

    second = _eval(dataset, server, tmp_path, [42, 43], models=("cslm",))
    assert second.kept == ("random", "majority", "pem") and second.removed == []
    listed = _listed(layout)
    assert answers.items() <= listed.items() and "predictions/cslm.parquet" in listed
    for rel, digest in answers.items():
        assert sha256_file(layout.root / rel) == digest, f"{rel} was rewritten"
    kept = ["random", "majority", "pem"]
    pd.testing.assert_frame_equal(_rows(pd.read_parquet(layout.metrics), kept), _rows(first.metrics, kept),
                                  check_dtype=False)
    assert set(pd.read_parquet(layout.metrics)["model"]) == {*kept, "cslm"}
    report = layout.report.read_text()
    for label in ("Random", "Majority", "CSLM", "PEM"):
        assert f"| {label} |" in report, label
    assert "kept from the earlier run in this folder" in report
    summary = json.loads(layout.summary.read_text())
    assert summary["models"] == ["random", "majority", "cslm", "pem"]  # table order
    assert set(summary["overall"]) == set(summary["models"])
    assert summary["runtime"]["pem_forward_s"] == first.summary["runtime"]["pem_forward_s"]  # as PEM's run measured
    assert layout.sweep.is_file()  # PEM (kept) and CSLM (new) are both there now
    for rel, digest in listed.items():
        assert sha256_file(layout.root / rel) == digest, rel


def test_other_settings_are_refused_rather_than_lose_the_earlier_models(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server()
    layout = EvalLayout(tmp_path / "out")
    _eval(dataset, server, tmp_path, [42], models=("majority", "pem"))
    before, sent = snapshot(layout.root), server.stats.completions
    with pytest.raises(KeptFilesError) as refused:
        _eval(dataset, server, tmp_path, [42], models=("cslm",), limit=LIMIT + 1)
    message = str(refused.value)
    assert f"limit: {LIMIT} there, {LIMIT + 1} now" in message and "Majority, PEM" in message, message
    assert server.stats.completions == sent, "refused before any request"
    assert snapshot(layout.root) == before


def test_a_kept_file_changed_since_is_refused_naming_it(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server()
    layout = EvalLayout(tmp_path / "out")
    _eval(dataset, server, tmp_path, [42], models=("majority", "pem"))
    changed = layout.predictions("majority", None)
    pd.read_parquet(changed).iloc[1:].to_parquet(changed)  # a row gone
    before = snapshot(layout.root)
    with pytest.raises(KeptFilesError, match=f"{changed}: changed or gone since apor eval wrote it"):
        _eval(dataset, server, tmp_path, [42], models=("pem",))
    assert snapshot(layout.root) == before


def test_the_command_keeps_or_refuses_in_one_line(dataset, tmp_path):
    out = str(tmp_path / "out")
    cheap = ("--dataset", str(dataset), "--out", out, "--no-progress")
    assert apor("eval", *cheap, "--models", "majority,random", "--seeds", "42").returncode == 0
    before = snapshot(tmp_path / "out")
    refused = one_line(apor("eval", *cheap, "--models", "random", "--seeds", "42,43"))
    assert "seeds: 42 there, 42, 43 now" in refused and "holds results of Majority" in refused, refused
    assert snapshot(tmp_path / "out") == before
    kept = apor("eval", *cheap, "--models", "random", "--seeds", "42")
    assert kept.returncode == 0, kept.stderr
    assert "kept from the earlier run" in kept.stdout and "Majority" in kept.stdout, kept.stdout


def test_a_rerun_of_every_model_with_other_seeds_replaces_the_run_and_names_what_it_removed(dataset, fault_server,
                                                                                          tmp_path, no_llm_env):
    server = fault_server(gemma_roles=False)  # a model with a system role: the eval keeps system turns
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

    rerun = _eval(dataset, server, tmp_path, [42])
    assert rerun.removed == ["predictions/pem-seed43.parquet"] and rerun.kept == ()
    assert rerun.replaced == "seeds: 42, 43 there, 42 now"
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
