"""`apor eval` (eval/run.py, eval/report/, eval/command.py) end to end on an exported fixture
dataset against the fault-injecting server (its code-form user answering the code-form
baselines, tests/support/codeform_users.py): files, Tables III-VI, one metrics row per (model,
seed, scenario), the manifest, a cached rerun without requests, the sweep from files without
requests, the command, and bad input refused with one line, exit 2 and nothing written."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import typer
from support.codeform_users import codeform_server
from support.eval_fixtures import fixture_dataset
from typer.testing import CliRunner

from apor.eval import apollo, command
from apor.eval.command import eval_command, parse_seeds
from apor.config import LLMSettings
from apor.errors import InputError
from apor.eval.config import EvalConfig, load_eval_config, system_turns
from apor.eval.layout import EvalLayout
from apor.eval.models import REGISTRY, UnknownModelError, check_models
from apor.eval.report.files import write_eval
from apor.eval.run import METRIC_COLUMNS, EvalError, run_eval, run_sweep
from apor.eval.score import load_scenarios, score_predictions
from apor.eval.stream import ScenarioSource
from apor.io import sha256_file

#: cslm and apollo send the fixture checkout's texts (tests/support/parsec_checkout.py).
pytestmark = pytest.mark.usefixtures("fixture_parsec")

SEEDS = [42, 43]
LIMIT = 4
#: The fixture world's first LIMIT targets in profile-interleaved order: the first (by id) of each
#: of its three profiles, then cluttercore's second.
FIRST_FOUR = {"cluttercore-1-kitchen-a0", "lowreach-1-kitchen-a0", "room-1-kitchen-a0", "cluttercore-1-kitchen-a1"}
ALL = ["random", "majority", "tidybot-random", "apricot-ni", "cslm", "cslm-json", "pem", "apollo", "apollo-live"]
FIXED = ("majority", "tidybot-random", "apricot-ni", "cslm", "cslm-json")  # answers that ignore the seed
ROUTING = ("apollo", "apollo-live")
FAULTS = dict(malformed_json=0.1, truncated=0.05, missing_object=0.05, http_500=0.05)
PNG = b"\x89PNG\r\n\x1a\n"
PROMPTS = Path(__file__).resolve().parents[2] / "prompts"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return fixture_dataset(tmp_path_factory.mktemp("eval_report"))


@pytest.fixture
def answering_server():
    """A factory of fault servers whose code-form user answers the code-form baselines (the
    JSON requests get the fault server's schema-random answers); all stopped at the end."""
    servers = []

    def start(**faults):
        servers.append(codeform_server(**faults).start())
        return servers[-1]

    yield start
    for server in servers:
        server.stop()


def run_preset(tmp_path: Path, server) -> Path:
    """A run preset pointing at the fault server, with quick retries, its own cache."""
    path = tmp_path / "configs" / "run.yaml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(
        "name: eval-test\n"
        f"paths:\n  cache: {tmp_path / 'cache.sqlite'}\n  prompts: {PROMPTS}\n"
        f"llm:\n  base_urls: [{server.url}]\n  model: {server.model}\n  dialect: json_schema\n"
        "  request_timeout_s: 5\n  backoff_base_s: 0.01\n  backoff_max_s: 0.05\n  max_attempts_per_request: 6\n"
    )
    return path


def eval_config(tmp_path: Path, server, **fields) -> EvalConfig:
    values = {"models": ALL, "seeds": SEEDS, "limit": LIMIT, "generation_config": run_preset(tmp_path, server), **fields}
    return EvalConfig(**values)


def _eval(dataset: Path, server, tmp_path: Path, out: str = "out", **fields):
    return run_eval(dataset, eval_config(tmp_path, server, **fields), tmp_path / out, progress=False, pem_workers=1)


def test_run_eval_writes_every_table_and_one_row_per_model_seed_scenario(dataset, answering_server, tmp_path, no_llm_env):
    server = answering_server(**FAULTS)
    result = _eval(dataset, server, tmp_path)
    assert server.stats.answered > 0
    ids = sorted(s.scenario_id for rows in load_scenarios(dataset).values() for s in rows if s.target_arrangement_id in FIRST_FOUR)
    layout = EvalLayout(tmp_path / "out")

    metrics = pd.read_parquet(layout.metrics)
    assert list(metrics.columns) == list(METRIC_COLUMNS)
    assert len(metrics) == len(ALL) * len(SEEDS) * len(ids)
    assert not metrics.duplicated(["model", "seed", "scenario_id"]).any()
    for (model, seed), group in metrics.groupby(["model", "seed"]):
        assert sorted(group["scenario_id"]) == ids, (model, seed)
    assert set(metrics["model"]) == set(ALL) and set(metrics["seed"]) == set(SEEDS)
    assert metrics["pa_mix"].between(0, 1).all()
    assert (metrics.loc[~metrics["model"].isin(ROUTING), "n_routed"] == 0).all()
    routed = metrics[metrics["model"] == "apollo"]
    assert (routed["n_routed"] <= routed["n_actionable"]).all()
    for seed in SEEDS:  # the routed count per seed is APOLLO's rho_obj
        part = routed[routed["seed"] == seed]
        rho = result.summary["per_model"]["apollo"][str(seed)]["rho_obj"]
        assert part["n_routed"].sum() / part["n_actionable"].sum() == pytest.approx(rho)
    for fixed in FIXED:  # answers that ignore the seed serve every seed
        table = metrics[metrics["model"] == fixed].pivot(index="scenario_id", columns="seed", values="pa_mix")
        assert (table[SEEDS[0]] == table[SEEDS[1]]).all()
        assert layout.predictions(fixed, None).is_file() and not layout.seeded_predictions(fixed)
    for seeded in ("pem", *ROUTING, "random"):
        assert [p.name for p in layout.seeded_predictions(seeded)] == [f"{seeded}-seed{s}.parquet" for s in SEEDS]

    report = layout.report.read_text()
    headings = ["## Table III: by user profile", "## Table IV: runtime", "## Table V: by environment complexity",
                "## Table VI: clean vs corrupted", "## Offline tau sweep"]
    positions = [report.index(h) for h in headings]
    assert positions == sorted(positions), "the tables come in the paper's order"
    for label in ("| Random |", "| Majority |", "| TidyBot-Random |", "| APRICOT-NI |", "| CSLM |", "| CSLM-JSON |",
                  "| PEM |", "| APOLLO |", "| APOLLO-live |", "APOLLO (estimated)", "CSLM (amortised)", "Cluttercore",
                  "k=5 Δ"):
        assert label in report
    table_iii = report[positions[0]:positions[1]]
    rows = [line.split(" | ")[0].strip("| ") for line in table_iii.splitlines() if line.startswith("| ") and "--" not in line]
    assert rows[1:] == [REGISTRY[m].label for m in ALL], "rows in the registry's order, floors first"
    assert "APOLLO routes" in report and "LLM requests per scenario" in report
    assert "rules temperature 0, top-p 1, max tokens 2048" in report
    for chart in ("pa_mix_by_profile", "tau_sweep"):
        assert layout.chart(chart).read_bytes().startswith(PNG)
        assert f"(charts/{chart}.png)" in report

    # The prediction files are what `apor score` reads, and it agrees with metrics.parquet.
    for model in ALL:
        path = layout.predictions(model, None if not REGISTRY[model].seeded else 42)
        scored = score_predictions(dataset, path, allow_missing=True)
        mine = metrics[(metrics["model"] == model) & (metrics["seed"] == 42)].set_index("scenario_id")["pa_mix"]
        assert {s.scenario_id: s.pa_mix for s in scored.scenarios} == pytest.approx(mine.to_dict())
        # PARSEC's figures and the seen / unseen counts too, per scenario and in eval.json
        mine = metrics[(metrics["model"] == model) & (metrics["seed"] == 42)].set_index("scenario_id")
        for s in scored.scenarios:
            row = mine.loc[s.scenario_id]
            assert (row["sed"], row["igo"], row["n_unseen"], row["correct_seen"]) == (
                s.parsec.sed, s.parsec.igo, s.history.n_unseen, s.history.correct_seen), (model, s.scenario_id)
        assert result.summary["parsec"][model]["42"] == pytest.approx(scored.parsec_overall)
        assert result.summary["history"][model]["42"] == scored.history
    runtime = result.summary["runtime"]
    rho = sum(result.summary["per_model"]["apollo"][str(s)]["rho_obj"] for s in SEEDS) / len(SEEDS)
    assert runtime["apollo_estimated_s"][0] == pytest.approx(runtime["pem_forward_s"][0] + rho * runtime["cslm_s"][0])

    manifest = json.loads(layout.manifest.read_text())
    assert manifest["config_hash"] == result.config.config_hash() and len(manifest["config_hash"]) == 64
    assert manifest["models"] == ALL and manifest["llm_model"] == server.model
    assert manifest["config"]["cslm"]["summary"] == {"temperature": 1.0, "top_p": 1.0, "max_tokens": 2048}
    for rel, digest in manifest["files"].items():
        assert sha256_file(layout.root / rel) == digest, rel
    assert {"metrics.parquet", "report.md", "eval.json", "predictions/cslm.parquet"} <= set(manifest["files"])


def test_a_cached_rerun_makes_no_request_and_reports_the_same(dataset, answering_server, tmp_path, no_llm_env):
    server = answering_server(**FAULTS)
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


def test_write_eval_returns_what_it_wrote_and_leaves_the_run_as_it_was(dataset, fault_server, tmp_path, no_llm_env):
    """The result is built from what write_eval returns (the report's text, the files, the
    manifest last); write_eval never sets anything on the run it renders."""
    result = _eval(dataset, fault_server(), tmp_path, models=["random", "majority"])
    layout = result.layout
    assert result.markdown == layout.report.read_text() and result.files[-1] == layout.manifest
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.markdown = ""  # type: ignore[misc]
    markdown, files, removed = write_eval(result)  # once more, into the same folder
    assert markdown == layout.report.read_text() and files == result.files and removed == []
    assert set(json.loads(layout.manifest.read_text())["files"]) == {layout.relative(f) for f in files[:-1]}


def test_the_sweep_from_files_makes_no_request(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server(gemma_roles=False)  # a model with a system role: the eval keeps system turns
    result = _eval(dataset, server, tmp_path, models=["pem", "cslm"])
    before = server.stats.completions
    swept = run_sweep(dataset, EvalLayout(tmp_path / "out"), taus=[0.0, 0.05, 0.5, 2.0])
    assert server.stats.completions == before
    assert len(swept.frame) == len(SEEDS) * 4
    at_zero = swept.frame[swept.frame["tau"] == 0.0].set_index("seed")["pa_mix"]
    for seed in SEEDS:  # tau = 0 routes nothing: PEM's own average
        assert at_zero[seed] == pytest.approx(result.reports["pem"][seed].overall.pa_mix)
    at_all = swept.frame[swept.frame["tau"] == 2.0]["pa_mix"]
    assert at_all.tolist() == pytest.approx([result.reports["cslm"][42].overall.pa_mix] * len(SEEDS))
    assert (tmp_path / "out" / "sweep.md").read_text().startswith("# APOLLO offline tau sweep")
    with pytest.raises(EvalError, match="no PEM and CSLM predictions"):
        run_sweep(dataset, EvalLayout(tmp_path / "elsewhere"))


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command("eval")(eval_command)
    app.command("noop")(lambda: None)  # two commands: `eval` is invoked by name, as under `apor`
    return app


def test_the_eval_command(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server()
    config = tmp_path / "configs" / "eval.yaml"
    run_preset(tmp_path, server)
    config.write_text(f"models: [pem, cslm]\nseeds: [42]\ngeneration_config: {tmp_path / 'configs' / 'run.yaml'}\n")
    runner, out = CliRunner(), tmp_path / "cmd"
    args = ["eval", "--dataset", str(dataset), "--config", str(config), "--models", "majority,pem,apollo",
            "--seeds", "42-43", "--limit", "2", "--out", str(out), "--no-progress"]
    done = runner.invoke(_app(), args)
    assert done.exit_code == 0, done.output
    assert "| APOLLO |" in done.output and "| Majority |" in done.output and str(out / "report.md") in done.output
    assert server.stats.answered > 0
    metrics = pd.read_parquet(out / "metrics.parquet")
    assert sorted(set(metrics["seed"])) == [42, 43] and set(metrics["model"]) == {"majority", "pem", "apollo"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["seeds"] == [42, 43] and manifest["config"]["limit"] == 2  # the flags are in the hash

    before = server.stats.completions
    swept = runner.invoke(_app(), ["eval", "--dataset", str(dataset), "--config", str(config), "--out", str(out), "--sweep"])
    assert swept.exit_code != 0  # no CSLM answers were written: nothing to sweep
    assert "no PEM and CSLM predictions" in str(swept.exception) and server.stats.completions == before

    listed = runner.invoke(_app(), ["eval", "--list-models"])
    assert listed.exit_code == 0 and [line.split()[0] for line in listed.output.splitlines()] == list(REGISTRY)

    floors = tmp_path / "floors.yaml"
    floors.write_text(f"models: [random, majority, pem]\nseeds: [42]\nlimit: 1\ngeneration_config: {tmp_path / 'missing.yaml'}\n")
    done = runner.invoke(_app(), ["eval", "--dataset", str(dataset), "--config", str(floors), "--out",
                                  str(tmp_path / "floors"), "--no-progress"])
    assert done.exit_code == 0, done.output  # no LLM model: no run preset, no endpoint
    report = (tmp_path / "floors" / "report.md").read_text()
    assert "| PEM |" in report and "| Random |" in report and "| CSLM |" not in report


def _apor(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", "eval", *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def test_bad_input_is_one_line_exit_2_and_nothing_written(dataset, tmp_path):
    out = tmp_path / "out"
    config = tmp_path / "eval.yaml"
    config.write_text("models: [pem]\nseeds: [42]\n")

    unknown = _apor("--dataset", str(dataset), "--config", str(config), "--models", "pem,gpt", "--out", str(out))
    assert unknown.returncode == 2 and "--models" in unknown.stderr and "gpt" in unknown.stderr

    config.write_text("models: [pem]\nseeds: [42]\ntemprature: 1\n")
    typo = _apor("--dataset", str(dataset), "--config", str(config), "--out", str(out))
    assert typo.returncode == 2 and str(config) in typo.stderr and "temprature" in typo.stderr

    config.write_text("models: [pem, gpt]\n")
    in_file = _apor("--dataset", str(dataset), "--config", str(config), "--out", str(out))
    assert in_file.returncode == 2 and str(config) in in_file.stderr and "models" in in_file.stderr

    empty = tmp_path / "empty"
    (empty / "scenarios" / "reduced40").mkdir(parents=True)
    for split in ("clean", "errors"):
        pd.read_parquet(dataset / f"scenarios/reduced40/{split}.parquet").iloc[:0].to_parquet(
            empty / f"scenarios/reduced40/{split}.parquet")
    config.write_text("models: [pem]\nseeds: [42]\n")
    none = _apor("--dataset", str(empty), "--config", str(config), "--out", str(out))
    assert none.returncode == 2 and "clean.parquet" in none.stderr and "no scenario" in none.stderr

    missing = _apor("--dataset", str(tmp_path / "nowhere"), "--config", str(config), "--out", str(out))
    assert missing.returncode == 2 and "clean.parquet" in missing.stderr

    for run in (unknown, typo, in_file, none, missing):
        assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr, run.stderr
    assert not out.exists(), "bad input must not write anything"


def test_the_eval_endpoint_falls_back_to_the_generation_one(tmp_path, monkeypatch, no_llm_env):
    for name in ("APOR_EVAL_LLM_URL", "APOR_EVAL_LLM_MODEL"):
        monkeypatch.delenv(name, raising=False)
    preset = tmp_path / "configs" / "run.yaml"
    preset.parent.mkdir()
    preset.write_text("name: x\nllm:\n  base_urls: [http://gen:1]\n  model: gen-model\n  temperature: 0.7\n")
    config = tmp_path / "configs" / "eval.yaml"
    config.write_text("generation_config: configs/run.yaml\n")
    cfg = load_eval_config(config)
    assert cfg.root == tmp_path and cfg.path(cfg.generation_config) == preset
    generation = cfg.run_config().llm
    # nothing set: the generation endpoint, system turns kept (not the generation default merge)
    assert generation.system_role == "merge"
    assert cfg.llm_settings(generation) == generation.model_copy(update={"system_role": "keep"})

    monkeypatch.setenv("APOR_EVAL_LLM_URL", "http://eval:2/")
    settings = cfg.llm_settings(generation)
    assert settings.base_urls == ["http://eval:2"] and settings.model is None  # another server: its own model
    monkeypatch.setenv("APOR_EVAL_LLM_MODEL", "llama-3.3-70b")
    assert cfg.llm_settings(generation).model == "llama-3.3-70b"

    monkeypatch.delenv("APOR_EVAL_LLM_URL")
    monkeypatch.delenv("APOR_EVAL_LLM_MODEL")
    config.write_text("generation_config: configs/run.yaml\nllm:\n  model: file-model\n")
    assert load_eval_config(config).llm_settings(generation).model == "file-model"
    assert load_eval_config(config).config_hash() == cfg.config_hash(), "the endpoint is not what is evaluated"
    assert load_eval_config(config, {"tau": 0.1}).config_hash() != cfg.config_hash()


def test_the_eval_keeps_system_turns_unless_its_model_has_no_system_role(tmp_path, no_llm_env):
    remote = LLMSettings(base_urls=["http://eval:2"])
    assert EvalConfig().llm_settings(remote).system_role == "keep"
    assert system_turns(EvalConfig().llm_settings(remote)) == "system turns sent as system turns (llm.system_role: keep)"
    gemma_api = EvalConfig(llm={"system_role": "merge"}).llm_settings(remote)  # a remote Gemma, said so
    assert system_turns(gemma_api) == "system turns merged into the user turn (llm.system_role: merge)"
    embedded = EvalConfig().llm_settings(LLMSettings())  # the embedded server, Gemma by default
    assert embedded.system_role == "merge"
    assert system_turns(embedded) == "system turns merged into the user turn (the embedded gemma3-270m has no system role)"
    assert EvalConfig().llm_settings(LLMSettings(embedded_model="smollm2-135m")).system_role == "keep"  # chatml has one
    bad = tmp_path / "eval.yaml"
    bad.write_text("llm:\n  system_role: drop\n")
    with pytest.raises(InputError, match="llm.system_role"):
        load_eval_config(bad)


def test_parse_options_and_the_kept_targets(dataset):
    assert EvalConfig().tau == apollo.DEFAULT_TAU == 0.05
    assert EvalConfig().explicit_tau is None and EvalConfig().for_dataset("apor", "manifest.json").tau == 0.05
    assert EvalConfig().for_dataset("parsec", "manifest.json").tau == 0.15  # unset: the dataset's
    for explicit in (0.3, 0.05):  # set, even to APOR's default: it holds on PARSEC too
        assert EvalConfig(tau=explicit).for_dataset("parsec", "manifest.json").tau == explicit
    assert parse_seeds("42-46") == [42, 43, 44, 45, 46]
    assert parse_seeds("42, 44,44") == [42, 44]
    assert check_models(["apollo", "pem"], "--models") == ["pem", "apollo"]  # table order
    for bad in ("46-42", "x", ""):
        with pytest.raises(command.OptionError, match="--seeds"):
            parse_seeds(bad)
    with pytest.raises(UnknownModelError, match="--models: unknown model"):
        check_models(["pem", "gpt"], "--models")

    scenarios = load_scenarios(dataset)
    source = ScenarioSource.open(dataset, "reduced40", LIMIT)
    assert source.keep == FIRST_FOUR and source.n_targets == LIMIT  # one target per profile first
    picked = {split: [] for split in source.files}
    for split, table, _rows in source.tables():
        picked[split] += table["scenario_id"].to_pylist()
    for split, rows in scenarios.items():  # every scenario of a kept target, from both files
        assert picked[split] == [s.scenario_id for s in rows if s.target_arrangement_id in FIRST_FOUR]
        assert source.counts[split] == len(picked[split]) > 0
    assert ScenarioSource.open(dataset, "reduced40", None).keep is None


def test_the_bundled_eval_config_is_the_papers_evaluation():
    """configs/eval.yaml spells out EvalConfig's defaults (the paper's models, seeds and sampling)."""
    from apor.eval.config import EvalConfig, load_eval_config

    bundled, defaults = load_eval_config(Path(__file__).resolve().parents[2] / "configs" / "eval.yaml"), EvalConfig()
    for field in ("models", "seeds", "tau", "pem", "cslm", "tidybot", "apricot"):
        assert getattr(bundled, field) == getattr(defaults, field), field
    assert bundled.explicit_tau is None, "the bundled config leaves tau to the dataset (0.15 on PARSEC)"
