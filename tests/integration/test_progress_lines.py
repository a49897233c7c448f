"""Progress under make, nohup or a log file (issue 29 item 4): stderr is not a terminal, so a real
`apor generate` and `apor eval` print plain, whole progress lines, and each names its problem
items with its own word: `failed` arrangements in generation, `unanswered` scenarios in eval."""

from __future__ import annotations

import os
import subprocess
import sys

from integration.test_eval_report import run_preset
from integration.test_pipeline import with_fast_retries
from support.eval_fixtures import fixture_dataset
from support.project_copy import copy_project


def _progress_lines(stderr: str, description: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith(f"{description} ")]


def test_generation_prints_whole_lines_counting_failed_arrangements(tmp_path, fault_server):
    server = fault_server()
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, dialect="json_schema")
    env = dict(os.environ, APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
    env.pop("APOR_LLM_API_KEY", None)
    run = subprocess.run([sys.executable, "-m", "apor", "run", "--config", str(project / "configs/mini.yaml")],
                         env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = _progress_lines(run.stderr, "arrangements")
    assert lines[0].startswith("arrangements 0/30 · cache 0 · retries 0 · failed 0 · "), lines
    assert lines[-1].startswith("arrangements 30/30 · ") and lines[-1].endswith(" · ETA 0:00:00"), lines
    assert "\r" not in run.stderr and "\x1b" not in run.stderr


def test_eval_prints_whole_lines_counting_unanswered_scenarios(tmp_path, fault_server, no_llm_env, parsec_checkout):
    server = fault_server(missing_object=1.0)  # every placement answer leaves an object out
    dataset = fixture_dataset(tmp_path / "data")
    config = tmp_path / "eval.yaml"
    config.write_text(f"models: [tidybot-random]\nseeds: [42]\nlimit: 1\ngeneration_config: {run_preset(tmp_path, server)}\n")
    # TidyBot-Random sends PARSEC's texts: here the stand-in checkout's (tests/support/parsec_checkout.py)
    run = subprocess.run([*parsec_checkout.apor_command(), "eval", "--dataset", str(dataset), "--config", str(config),
                          "--out", str(tmp_path / "out"), "--parsec", str(parsec_checkout.tree)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = _progress_lines(run.stderr, "TidyBot-Random")
    assert lines and all(" · unanswered " in line and " failed " not in line for line in lines), lines
    assert lines[-1].endswith(" · ETA 0:00:00"), lines
