"""`apor eval` on a PARSEC dataset as a user runs it: the synthetic PARSEC-format folder
(tests/support/parsec_fixtures.py) imported by a real `apor import parsec`, then a real `apor eval`
against the code-form user (tests/support/codeform_users.py). The report shows Table II (PARSEC's
placement accuracy per environment group, with a scene-weighted Average), tau is the paper's 0.15
unless --tau says otherwise, and an APOR dataset keeps tau 0.05 and its Tables V and VI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from support.codeform_users import codeform_server
from support.eval_fixtures import fixture_dataset
from support.parsec_fixtures import write_parsec_folder
from integration.test_eval_report import run_preset

from apor.eval.models.base import mean_std
from apor.eval.report.tables import fmt

MODELS = ["random", "majority", "pem", "apollo", "cslm"]
LABELS = {"random": "Random", "majority": "Majority", "pem": "PEM", "apollo": "APOLLO", "cslm": "CSLM"}
GROUPS = {"low": "U-1D", "mid": "U-2D", "high": "Non-Uniform"}
COLUMNS = [*GROUPS.values(), "Average"]
#: The eval endpoint of the machine running the tests must not leak into the subprocess.
EVAL_ENV = ("APOR_EVAL_LLM_URL", "APOR_EVAL_LLM_MODEL")


def apor(*args: str, cwd: Path, checkout=None) -> subprocess.CompletedProcess:
    """`apor args`; with `checkout` (fixture_parsec), trusting the fixture PARSEC checkout's digests."""
    env = {k: v for k, v in os.environ.items() if k not in EVAL_ENV}
    command = checkout.apor_command() if checkout else [sys.executable, "-m", "apor"]
    return subprocess.run([*command, *args], capture_output=True, text=True, cwd=cwd, timeout=900, env=env)


@pytest.fixture(scope="module")
def parsec_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The synthetic PARSEC folder imported by `apor import parsec`: datasets/parsec."""
    root = tmp_path_factory.mktemp("eval_parsec")
    folder = write_parsec_folder(root / "source")
    run = apor("import", "parsec", str(folder.users), "--labels", str(folder.labels), cwd=root)
    assert run.returncode == 0, run.stderr
    return root / "datasets" / "parsec"


def eval_config(tmp_path: Path, server) -> Path:
    """An eval config that leaves tau unset, its run preset pointing at `server`."""
    preset = run_preset(tmp_path, server)
    config = tmp_path / "configs" / "eval.yaml"
    config.write_text(f"models: [pem]\nseeds: [42]\ngeneration_config: {preset}\n")
    return config


def section(report: str, heading: str) -> str:
    start = report.index(heading)
    end = report.find("\n## ", start + len(heading))
    return report[start:] if end < 0 else report[start:end]


def table_rows(text: str) -> dict[str, list[str]]:
    """label -> cells of a Markdown table's body rows."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines() if line.startswith("| ")]
    return {cells[0]: cells[1:] for cells in rows[2:]}


def expected_cells(metrics: pd.DataFrame, model: str) -> list[str]:
    """Table II's row from metrics.parquet: per seed the mean placement accuracy over each group's
    clean scenarios and over all of them (scene-weighted), then mean ± std over seeds."""
    rows = metrics[(metrics["model"] == model) & (metrics["split"] == "clean")]
    per_seed = [{**{GROUPS[t]: g["placement_accuracy"].mean() for t, g in part.groupby("tercile")},
                 "Average": part["placement_accuracy"].mean()}
                for _, part in rows.groupby("seed")]
    return [fmt(*mean_std([figures[c] for figures in per_seed])) for c in COLUMNS]


def test_a_parsec_eval_prints_table_ii_at_the_papers_tau(parsec_dataset, tmp_path, no_llm_env, fixture_parsec):
    with codeform_server() as server:
        config = eval_config(tmp_path, server)
        out = tmp_path / "out"
        run = apor("eval", "--dataset", str(parsec_dataset), "--config", str(config), "--models", ",".join(MODELS),
                   "--seeds", "42-43", "--out", str(out), "--no-progress", cwd=tmp_path, checkout=fixture_parsec)
        assert run.returncode == 0, run.stderr
        assert server.stats.answered > 0, "CSLM asked the code-form user"

        report = (out / "report.md").read_text()
        table = section(report, "## Table II:")
        assert report.index("## Table III:") < report.index("## Table II:") < report.index("## Table IV:")
        assert "## Table V:" not in report and "## Table VI:" not in report and "Table VI (correct vs corrupted)" in report
        assert table.splitlines()[2].strip("| ").split(" | ")[1:] == COLUMNS
        metrics = pd.read_parquet(out / "metrics.parquet")
        assert set(metrics["split"]) == {"clean"} and set(metrics["tercile"]) == set(GROUPS)
        rows = table_rows(table)
        assert set(rows) == set(LABELS.values())
        for model in MODELS:
            assert rows[LABELS[model]] == expected_cells(metrics, model), model
        assert "APOLLO routes" in table and "of the objects and" in table and "of the scenes" in table
        assert "| PEM |" in section(report, "## PARSEC's metrics")  # SED, IPC, IGO as on APOR

        summary = json.loads((out / "eval.json").read_text())
        manifest = json.loads((out / "manifest.json").read_text())
        assert summary["tau"] == manifest["config"]["tau"] == 0.15
        weighted_differs = False
        for (model, seed), part in metrics.groupby(["model", "seed"]):
            figures = summary["table_ii"][model][str(seed)]
            assert figures["Average"] == pytest.approx(part["placement_accuracy"].mean())
            groups = [figures[g] for g in GROUPS.values()]
            weighted_differs |= abs(sum(groups) / 3 - figures["Average"]) > 1e-9
        assert weighted_differs, "the fixture tells a scene-weighted Average from the mean of the three groups"
        assert "| APOLLO |" in run.stdout and "U-1D" in run.stdout, "the command prints Table II"

        again = apor("eval", "--dataset", str(parsec_dataset), "--config", str(config), "--models", "pem,cslm,apollo",
                     "--seeds", "42", "--tau", "0.3", "--out", str(tmp_path / "tau"), "--no-progress", cwd=tmp_path,
                     checkout=fixture_parsec)
        assert again.returncode == 0, again.stderr
        assert json.loads((tmp_path / "tau" / "eval.json").read_text())["tau"] == 0.3
        assert json.loads((tmp_path / "tau" / "manifest.json").read_text())["config"]["tau"] == 0.3


def test_an_apor_dataset_keeps_tau_005_and_no_table_ii(tmp_path, no_llm_env):
    dataset = fixture_dataset(tmp_path / "apor")
    config = tmp_path / "eval.yaml"
    config.write_text("models: [random, majority, pem]\nseeds: [42]\nlimit: 2\n")
    out = tmp_path / "out"
    run = apor("eval", "--dataset", str(dataset), "--config", str(config), "--out", str(out), "--no-progress",
               cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    report = (out / "report.md").read_text()
    assert "## Table II:" not in report and "## Table V:" in report and "## Table VI:" in report
    summary = json.loads((out / "eval.json").read_text())
    assert summary["tau"] == json.loads((out / "manifest.json").read_text())["config"]["tau"] == 0.05
    assert "table_ii" not in summary
