"""One hostile LLM answer (issue 26) against the probe, a run and an eval, as a user runs them:
real `apor` subprocesses against tests/support/hostile_server.py ("bad_answer", "surrogates"),
then a rerun against a good server with the response cache left where it is."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from support.codeform_users import codeform_server
from support.eval_fixtures import fixture_dataset
from support.fault_server import FaultConfig
from support.project_copy import copy_project
from integration.test_eval_report import run_preset
from integration.test_llm_client import Run, complete_all, req, settings_for
from integration.test_llm_hostile import apor_cli, one_request
from integration.test_pipeline import with_fast_retries

from apor.config import load_config
from apor.llm import AnswerError, ChatResult, ResponseCache, TransportError

pytestmark = [pytest.mark.usefixtures("no_llm_env"), pytest.mark.timeout(300)]

CODEFORM = "cslm,apricot-ni,cslm-json,tidybot-random"  # every model that reads an LLM answer
#: What a run's failures.parquet says of each bad answer (its reader's message).
REASONS = {
    "nested": "the answer is not valid JSON (nested too deeply)",
    "digits": "the answer is not valid JSON (Exceeds the limit (4300 digits) for integer string conversion)",
}
UNSTORABLE = ("HTTP 200 with an answer the response cache cannot store: it holds a lone surrogate ('\\ud800'), "
              "which UTF-8 cannot encode")


def no_traceback(proc: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr[-3000:]


def last_line(proc: subprocess.CompletedProcess) -> str:
    return proc.stderr.strip().splitlines()[-1]


# ------------------------------------------------------------------ the LLM client


def test_an_answer_the_cache_cannot_store_is_a_failed_attempt_never_stored(hostile_server, tmp_path, caplog):
    server = hostile_server("bad_answer", answer="surrogate")
    error, run = one_request(server, tmp_path, max_attempts_per_request=2)
    assert isinstance(error, TransportError) and UNSTORABLE in str(error)
    assert run.stats.requests_sent == 2 and run.stats.answers == 0
    with ResponseCache(tmp_path / "c.sqlite") as cache:
        assert cache.counts().answers == 0
        failures = cache.failures(error.request_hash)
    assert len(failures) == 2 and all(f.error.endswith(UNSTORABLE) for f in failures)
    assert caplog.text.count(UNSTORABLE) == 2  # each attempt logged with its reason


def test_a_lone_surrogate_in_an_error_or_a_model_name_is_escaped_never_a_crash(hostile_server, tmp_path):
    # Attempt 1: an HTTP 500 whose message holds a lone surrogate; attempt 2: an answer whose model ends in one.
    server = hostile_server("surrogates")
    result, _ = one_request(server, tmp_path, max_attempts_per_request=2)
    assert isinstance(result, ChatResult) and result.served_model == "fault-model\\ud800"
    with ResponseCache(tmp_path / "c.sqlite") as cache:
        [failure] = cache.failures(result.request_hash)
        assert cache.get(result.request_hash).served_model == "fault-model\\ud800"
    assert failure.error.endswith("HTTP 500: upstream failed: \\ud800")


def test_a_cached_answer_no_reader_takes_is_read_again_as_a_bad_answer(hostile_server, fault_server, tmp_path):
    hostile = hostile_server("bad_answer", answer="nested")
    [stored] = Run(settings_for(hostile.url, dialect="json_schema"), tmp_path / "c.sqlite")(complete_all([req(1)]))
    good = fault_server()
    run = Run(settings_for(good.url, dialect="json_schema"), tmp_path / "c.sqlite")
    [again] = run(complete_all([req(1)]))
    assert again.cached and again.content == stored.content and good.stats.completions == 0
    with pytest.raises(AnswerError, match="too long to read: 100,000 characters"):
        again.parsed_json()


# ------------------------------------------------------------------ generation: apor llm probe, apor run


@pytest.mark.parametrize("answer", ["nested", "digits"])
def test_the_probe_takes_a_hostile_answer_for_a_format_ignored(hostile_server, tmp_path, answer):
    project = copy_project(tmp_path / "project")
    server = hostile_server("bad_answer", answer=answer)
    proc = apor_cli(project, "llm", "probe", APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
    no_traceback(proc)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line for line in proc.stdout.splitlines() if " ignored " in line]
    assert len(lines) == 3 and all("the answer is too long to read" in line for line in lines), proc.stdout
    assert "chosen: prompt (no dialect validated" in proc.stdout


def hostile_project(tmp_path: Path) -> Path:
    """The mini preset with 2 attempts per request; 32,768 tokens per answer, so the 100 kB and the
    10**6-digit answers are within the bound (1,048,576 characters) and reach the JSON parser."""
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, max_attempts_per_request=2, request_timeout_s=10.0)  # megabyte re-prompts
    mini = project / "configs/mini.yaml"
    mini.write_text(mini.read_text().replace("  max_tokens: 400\n", "  max_tokens: 32768\n"))
    return project


@pytest.mark.parametrize("answer", ["nested", "digits", "surrogate"])
def test_a_run_fails_hostile_answers_cleanly_and_a_rerun_against_a_good_server_succeeds(
    hostile_server, fault_server, tmp_path, answer
):
    project = hostile_project(tmp_path)
    dataset = load_config(project / "configs/mini.yaml").dataset_dir
    hostile = hostile_server("bad_answer", answer=answer)
    proc = apor_cli(project, "run", "--no-progress", APOR_LLM_URL=hostile.url, APOR_LLM_MODEL=hostile.model)
    no_traceback(proc)
    if answer == "surrogate":  # no answer is stored: every request fails, and the run stops
        assert proc.returncode == 3, proc.stderr[-2000:]
        assert last_line(proc).startswith("error: 8 requests in a row failed at ") and UNSTORABLE in last_line(proc)
    else:  # every answer is a bad one: each arrangement fails with the reader's reason
        assert proc.returncode == 0, proc.stderr[-2000:]
        failures = pq.read_table(dataset / "failures.parquet")
        reasons = {r.split(": ", 1)[1] for rs in failures.column("reasons").to_pylist() for r in rs}
        assert failures.num_rows == 30 and reasons == {REASONS[answer]}

    good = fault_server()
    again = apor_cli(project, "run", "--no-progress", APOR_LLM_URL=good.url, APOR_LLM_MODEL=good.model)
    no_traceback(again)
    assert again.returncode == 0, again.stderr[-2000:]
    arrangements = pq.read_metadata(dataset / "arrangements/raw.parquet").num_rows
    if answer == "surrogate":  # nothing was stored: the good server answers every request
        assert arrangements == 30 and pq.read_metadata(dataset / "failures.parquet").num_rows == 0
    else:  # the bad answers stored are read again from the cache, as bad answers: the same failures
        assert arrangements == 0 and good.stats.completions == 0
        assert pq.read_table(dataset / "failures.parquet").equals(failures)


# ------------------------------------------------------------------ eval: apor eval


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return fixture_dataset(tmp_path_factory.mktemp("hostile_answers"))


def apor_eval(dataset: Path, tmp_path: Path, server, checkout) -> tuple[subprocess.CompletedProcess, int]:
    """`apor eval` of the code-form models on 2 targets against `server` (its cache under tmp_path,
    kept between calls), reading PARSEC's texts from the stand-in `checkout`, and the peak
    resident memory of that process, in bytes."""
    config = tmp_path / "configs" / "eval.yaml"
    config.parent.mkdir(exist_ok=True)
    config.write_text(f"models: [random]\nseeds: [42]\nlimit: 2\ngeneration_config: {run_preset(tmp_path, server)}\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("APOR_")}
    args = [*checkout.apor_command(), "eval", "--dataset", str(dataset), "--config", str(config), "--models", CODEFORM,
            "--out", str(tmp_path / "out"), "--no-progress", "--parsec", str(checkout.tree)]
    with open(tmp_path / "stdout.txt", "w+") as out, open(tmp_path / "stderr.txt", "w+") as err:
        child = subprocess.Popen(args, stdout=out, stderr=err, env=env, cwd=tmp_path)
        _, status, usage = os.wait4(child.pid, 0)  # this child's own peak, not the test process's other children
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0), err.seek(0)
        proc = subprocess.CompletedProcess(args, child.returncode, out.read(), err.read())
    return proc, usage.ru_maxrss * 1024


@pytest.mark.parametrize("answer", ["nested", "surrogate", "literal"])
def test_an_eval_counts_hostile_answers_wrong_and_a_rerun_against_a_good_server_succeeds(
    dataset, hostile_server, tmp_path, answer, parsec_checkout
):
    # The model the good server below serves: a request's cache key names its model.
    hostile = hostile_server("bad_answer", FaultConfig(models=("codeform-user",)), answer=answer)
    proc, peak = apor_eval(dataset, tmp_path, hostile, parsec_checkout)
    no_traceback(proc)
    assert peak < 1_000_000_000  # about 0.3 GB; reading the 3.9 MB literal alone took 1.9 GB
    if answer == "surrogate":  # no answer is stored: every request fails, and the eval stops
        assert proc.returncode == 3, proc.stderr[-2000:]
        assert last_line(proc).startswith("error: 8 requests in a row failed at ") and UNSTORABLE in last_line(proc)
    else:  # every answer is unreadable (too long for its 2,048 tokens): every object counts wrong
        assert proc.returncode == 0, proc.stderr[-2000:]
        summary = (tmp_path / "out" / "eval.json").read_text()
        # one merge and one preference per scenario (temperature 1: PARSEC samples each), 4 here
        assert '"unreadable_preferences": 4' in summary and '"summary_fallbacks": 4' in summary
        assert "| CSLM | 0.00 | 0.00 | 0.00 \\| 0.00 \\| 0.00 |" in proc.stdout

    with codeform_server() as good:
        again, _ = apor_eval(dataset, tmp_path, good, parsec_checkout)
        answered = good.stats.answered
    no_traceback(again)
    assert again.returncode == 0, again.stderr[-2000:]
    assert (answered > 0) == (answer == "surrogate")  # the bad answers stored are read from the cache again
