"""`apor eval` (eval/report.py, eval/command.py) end to end on an exported fixture dataset against
the fault-injecting server: files, tables, one metrics row per (model, seed, scenario), a
cached rerun without requests, the sweep from files without requests, the typer command."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import typer
from eval_fixtures import fast_settings, fixture_dataset
from typer.testing import CliRunner

from apor.eval import apollo, command
from apor.eval.command import eval_command
from apor.eval.pem import PEMConfig
from apor.eval.report import (
    METRIC_COLUMNS,
    EvalError,
    parse_models,
    parse_seeds,
    run_eval,
    run_sweep,
    select_targets,
)
from apor.eval.score import load_scenarios, score_predictions

SEEDS = (42, 43)
LIMIT = 4
FAULTS = dict(malformed_json=0.1, truncated=0.05, missing_object=0.05, http_500=0.05)
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return fixture_dataset(tmp_path_factory.mktemp("eval_report"))


def _eval(dataset: Path, server, tmp_path: Path, out: str = "out", **kw):
    return run_eval(
        dataset, models=("pem", "cslm", "apollo"), seeds=SEEDS, limit=LIMIT, tau=0.05,
        llm_settings=fast_settings(server), cache_path=tmp_path / "cache.sqlite", out_dir=tmp_path / out,
        progress=False, pem_config=PEMConfig(workers=1), **kw,
    )


def test_run_eval_writes_every_table_and_one_row_per_model_seed_scenario(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server(**FAULTS)
    result = _eval(dataset, server, tmp_path)
    assert server.stats.answered > 0
    chosen = select_targets(load_scenarios(dataset), LIMIT)
    ids = sorted(s.scenario_id for rows in chosen.values() for s in rows)

    metrics = pd.read_parquet(tmp_path / "out" / "metrics.parquet")
    assert list(metrics.columns) == list(METRIC_COLUMNS)
    assert len(metrics) == 3 * len(SEEDS) * len(ids)
    assert not metrics.duplicated(["model", "seed", "scenario_id"]).any()
    for (model, seed), group in metrics.groupby(["model", "seed"]):
        assert sorted(group["scenario_id"]) == ids, (model, seed)
    assert set(metrics["model"]) == {"pem", "cslm", "apollo"} and set(metrics["seed"]) == set(SEEDS)
    assert metrics["pa_mix"].between(0, 1).all()
    assert (metrics.loc[metrics["model"] != "apollo", "n_routed"] == 0).all()
    apollo = metrics[metrics["model"] == "apollo"]
    assert (apollo["n_routed"] <= apollo["n_actionable"]).all()
    for seed in SEEDS:  # the routed count per seed is APOLLO's rho_obj
        part = apollo[apollo["seed"] == seed]
        assert part["n_routed"].sum() / part["n_actionable"].sum() == pytest.approx(result.apollo[seed].rho_obj)
    cslm = metrics[metrics["model"] == "cslm"].pivot(index="scenario_id", columns="seed", values="pa_mix")
    assert (cslm[SEEDS[0]] == cslm[SEEDS[1]]).all()  # CSLM predictions are fixed across seeds

    report = (tmp_path / "out" / "report.md").read_text()
    for heading in ("## Table III", "## Table IV", "## Table V", "## Runtime per evaluated case", "## Offline tau sweep"):
        assert heading in report
    for label in ("| CSLM |", "| PEM |", "| APOLLO |", "APOLLO (estimated)", "APOLLO (measured)", "Cluttercore", "k=5 Δ"):
        assert label in report
    assert "APOLLO routes" in report and "LLM requests per scenario" in report
    for chart in ("pa_mix_by_profile.png", "tau_sweep.png"):
        assert (tmp_path / "out" / "charts" / chart).read_bytes().startswith(PNG)
        assert f"(charts/{chart})" in report

    # The prediction files are what `apor score` reads, and it agrees with metrics.parquet.
    for model, name in (("pem", "pem-seed42"), ("apollo", "apollo-seed42"), ("cslm", "cslm")):
        scored = score_predictions(dataset, tmp_path / "out" / "predictions" / f"{name}.parquet", allow_missing=True)
        mine = metrics[(metrics["model"] == model) & (metrics["seed"] == 42)].set_index("scenario_id")["pa_mix"]
        theirs = {s.scenario_id: s.pa_mix for s in scored.scenarios}
        assert theirs == pytest.approx(mine.to_dict())
    runtime = result.summary["runtime"]
    assert runtime["apollo_estimated_s"][0] == pytest.approx(
        runtime["pem_forward_s"] + runtime["rho_obj"][0] * runtime["cslm_s"])


def test_a_cached_rerun_makes_no_request_and_reports_the_same(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server(**FAULTS)
    first = _eval(dataset, server, tmp_path, "first")
    server.reset_stats()
    second = _eval(dataset, server, tmp_path, "second")
    assert server.stats.completions == 0
    key = ["model", "seed", "scenario_id"]
    a, b = first.metrics.set_index(key).sort_index(), second.metrics.set_index(key).sort_index()
    pd.testing.assert_frame_equal(a.drop(columns="t_s"), b.drop(columns="t_s"))
    llm_rows = a.index.get_level_values("model") == "cslm"
    assert (a.loc[llm_rows, "t_s"] == b.loc[llm_rows, "t_s"]).all()  # request latencies come from the cache
    assert first.summary["runtime"]["cslm_s"] == second.summary["runtime"]["cslm_s"]


def test_the_sweep_from_files_makes_no_request(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server()
    result = _eval(dataset, server, tmp_path)
    before = server.stats.completions
    swept = run_sweep(dataset, tmp_path / "out", taus=[0.0, 0.05, 0.5, 2.0])
    assert server.stats.completions == before
    assert len(swept.frame) == len(SEEDS) * 4
    at_zero = swept.frame[swept.frame["tau"] == 0.0].set_index("seed")["pa_mix"]
    for seed in SEEDS:  # tau = 0 routes nothing: PEM's own average
        assert at_zero[seed] == pytest.approx(result.reports["pem"][seed].overall.pa_mix)
    at_all = swept.frame[swept.frame["tau"] == 2.0]["pa_mix"]
    assert at_all.tolist() == pytest.approx([result.reports["cslm"][42].overall.pa_mix] * len(SEEDS))
    assert (tmp_path / "out" / "sweep.md").read_text().startswith("# APOLLO offline tau sweep")
    with pytest.raises(EvalError, match="no PEM and CSLM predictions"):
        run_sweep(dataset, tmp_path / "elsewhere")


def test_the_eval_command(dataset, fault_server, tmp_path, no_llm_env, monkeypatch):
    server = fault_server()
    config = tmp_path / "configs" / "eval.yaml"
    config.parent.mkdir()
    prompts = Path(__file__).resolve().parents[1] / "prompts"
    config.write_text(
        "name: eval-test\n"
        f"paths:\n  cache: {tmp_path / 'cache.sqlite'}\n  prompts: {prompts}\n"
        "llm:\n  dialect: json_schema\n  request_timeout_s: 5\n  backoff_base_s: 0.01\n  backoff_max_s: 0.05\n"
    )
    monkeypatch.setenv("APOR_LLM_URL", server.url)
    monkeypatch.setenv("APOR_LLM_MODEL", server.model)
    app = typer.Typer()
    app.command("eval")(eval_command)
    app.command("noop")(lambda: None)  # two commands: `eval` is invoked by name, as under `apor`
    runner = CliRunner()
    out = tmp_path / "cmd"
    args = ["eval", "--dataset", str(dataset), "--models", "pem,cslm,apollo", "--seeds", "42-43", "--limit", "2",
            "--out", str(out), "--config", str(config), "--no-progress"]
    done = runner.invoke(app, args)
    assert done.exit_code == 0, done.output
    assert "| APOLLO |" in done.output and str(out / "report.md") in done.output
    assert server.stats.answered > 0
    metrics = pd.read_parquet(out / "metrics.parquet")
    assert sorted(set(metrics["seed"])) == [42, 43]

    before = server.stats.completions
    swept = runner.invoke(app, ["eval", "--dataset", str(dataset), "--out", str(out), "--sweep"])
    assert swept.exit_code == 0, swept.output
    assert "best tau" in swept.output and server.stats.completions == before

    pem_only = runner.invoke(app, ["eval", "--dataset", str(dataset), "--models", "pem", "--seeds", "42", "--limit", "1",
                                   "--out", str(tmp_path / "pem"), "--config", str(tmp_path / "missing.yaml"), "--no-progress"])
    assert pem_only.exit_code == 0, pem_only.output  # PEM alone needs no config and no LLM
    assert not (tmp_path / "pem" / "predictions" / "cslm.parquet").exists()
    report = (tmp_path / "pem" / "report.md").read_text()
    assert "| PEM |" in report and "| CSLM |" not in report


def test_parse_options_and_select_targets(dataset):
    assert command.DEFAULT_TAU == apollo.DEFAULT_TAU == 0.05
    assert parse_seeds("42-46") == (42, 43, 44, 45, 46)
    assert parse_seeds("42, 44,44") == (42, 44)
    assert parse_models("apollo,PEM") == ("apollo", "pem")
    for bad in ("46-42", "x", ""):
        with pytest.raises(EvalError):
            parse_seeds(bad)
    with pytest.raises(EvalError, match="unknown model"):
        parse_models("pem,gpt")

    scenarios = load_scenarios(dataset)
    picked = select_targets(scenarios, 3)
    targets = {s.target_arrangement_id for rows in picked.values() for s in rows}
    assert len(targets) == 3
    assert len({s.profile_id for rows in picked.values() for s in rows}) == 3  # one target per profile first
    for split, rows in picked.items():  # every scenario of a chosen target, from both files
        assert rows == [s for s in scenarios[split] if s.target_arrangement_id in targets]
    assert select_targets(scenarios, 3) == picked
    assert select_targets(scenarios, None) == scenarios
