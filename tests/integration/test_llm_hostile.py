"""LLMClient against a hostile server (tests/support/hostile_server.py): every defect of issue 8 that a
server can cause, reproduced over real sockets, and what the client does instead."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tracemalloc
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from support.fault_server import FaultConfig
from support.hostile_server import WRONG_SHAPES, gzip_bomb
from support.project_copy import copy_project
from integration.test_llm_client import SECRET, Run, cache_bytes, complete_all, req, settings_for
from integration.test_pipeline import with_fast_retries

from apor.checks.dataset import validate_dataset
from apor.config import LLMSettings, load_config
from apor.errors import SettingError
from apor.llm import ChatResult, EndpointDown, ResponseCache, TransportError
from apor.llm.untrusted import escape_controls, secret_forms
from apor.visible import _CONTROLS as CONTROLS

pytestmark = [pytest.mark.usefixtures("no_llm_env"), pytest.mark.timeout(120)]


def one_request(server, tmp_path, **overrides):
    """(result or error, Run) of one request to `server` (dialect configured: no probe)."""
    settings = settings_for(server.url, dialect="json_schema", early_stop_failures=10, **overrides)
    run = Run(settings, tmp_path / "c.sqlite")
    [outcome] = run(complete_all([req(1)], exceptions=True))
    return outcome, run


def stored_answers(tmp_path) -> int:
    with ResponseCache(tmp_path / "c.sqlite") as cache:
        return cache.counts().answers


# ------------------------------------------------------------------ 3: a slow trickle


def test_a_trickling_server_is_bounded_for_the_whole_request_not_per_read(hostile_server, tmp_path):
    # One byte every 0.05 s: each read is far within the 0.5 s timeout, the whole body is not.
    server = hostile_server("trickle", trickle_s=0.05)
    error, run = one_request(server, tmp_path, request_timeout_s=0.5, max_attempts_per_request=2)
    assert isinstance(error, TransportError) and "timed out after 0.5 s" in str(error)
    stats = server.hostile
    assert 0 < stats.trickled < stats.trickle_total  # the client hung up mid-body, twice
    assert run.stats.requests_sent == 2 and stored_answers(tmp_path) == 0


# ------------------------------------------------------------------ 4, 8: size caps


def test_a_gzip_bomb_is_a_failed_attempt_and_never_inflates_in_memory(hostile_server, tmp_path):
    bomb = 2**28  # 256 MiB of zeros in about 260 kB of gzip
    server = hostile_server("gzip_bomb", bomb_bytes=bomb)
    gzip_bomb(bomb)  # compressed before measuring
    tracemalloc.start()
    try:
        error, _ = one_request(server, tmp_path, max_response_bytes=1_000_000, max_attempts_per_request=2)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert isinstance(error, TransportError)
    assert "inflates past the limit of 1,000,000 bytes" in str(error) and "llm.max_response_bytes" in str(error)
    assert peak < 16_000_000  # what was allocated while reading, all of it: the limit and some buffers
    assert stored_answers(tmp_path) == 0


@pytest.mark.parametrize("chunked", [False, True], ids=["content-length", "chunked"])
def test_an_answer_over_the_size_limit_is_a_failed_attempt_never_cached(hostile_server, tmp_path, chunked):
    server = hostile_server("huge", huge_bytes=3_000_000, chunked=chunked)
    error, run = one_request(server, tmp_path, max_response_bytes=1_000_000, max_attempts_per_request=2)
    assert isinstance(error, TransportError) and "the limit of 1,000,000 bytes" in str(error)
    assert run.stats.requests_sent == 2  # retried like any failed attempt, then given up
    assert stored_answers(tmp_path) == 0 and b"xxxxxxxxxxxxxxxx" not in cache_bytes(tmp_path / "c.sqlite")


def test_an_answer_within_the_size_limit_is_read_whole(hostile_server, tmp_path):
    server = hostile_server("huge", huge_bytes=900_000, chunked=True)
    result, _ = one_request(server, tmp_path, max_response_bytes=1_000_000)
    assert isinstance(result, ChatResult) and result.content == "x" * 900_000


# ------------------------------------------------------------------ 6: valid JSON of the wrong shape


@pytest.mark.parametrize("shape", sorted(WRONG_SHAPES))
def test_valid_json_of_the_wrong_shape_is_a_failed_attempt(hostile_server, tmp_path, shape):
    server = hostile_server("wrong_shape", shape=shape)
    error, run = one_request(server, tmp_path, max_attempts_per_request=2)
    assert isinstance(error, TransportError), error
    assert "HTTP 200 with an answer of the wrong shape" in str(error)
    assert run.stats.requests_sent == 2 and stored_answers(tmp_path) == 0


def test_a_server_answering_only_wrong_shapes_is_endpoint_down_at_the_probe(hostile_server, tmp_path):
    server = hostile_server("wrong_shape", shape="usage_a_list")
    with pytest.raises(EndpointDown) as info:
        Run(settings_for(server.url), tmp_path / "c.sqlite")(complete_all([req(1)]))
    message = str(info.value)
    assert "no structured-output dialect works" in message and "HTTP 200 with an answer of the wrong shape" in message


# ------------------------------------------------------------------ 5, 19: the API key


# A key whose repr, bytes repr, JSON and percent-encoded forms all differ from the key itself.
ODD_SECRET = "sk-it's-a\\secret\"key+/="


def key_forms_in(text: str) -> list[str]:
    return [form for form in secret_forms(ODD_SECRET) if form in text]


def test_the_key_is_stripped_of_surrounding_whitespace(fault_server, tmp_path, monkeypatch):
    monkeypatch.setenv("APOR_LLM_API_KEY", f"  {SECRET}\n")
    server = fault_server(api_key=SECRET)
    result, _ = one_request(server, tmp_path)
    assert isinstance(result, ChatResult)
    assert set(server.stats.auth_headers) == {f"Bearer {SECRET}"}


@pytest.mark.parametrize("key", ["sk-ключ", "sk- key", "sk-\x1bkey"], ids=["non-ascii", "inner-space", "control"])
def test_a_key_that_cannot_travel_in_a_header_is_a_setting_error_without_the_key(monkeypatch, key):
    monkeypatch.setenv("APOR_LLM_API_KEY", key)
    with pytest.raises(SettingError) as info:
        LLMSettings().api_key  # noqa: B018
    message = str(info.value)
    assert message.startswith("APOR_LLM_API_KEY: holds ") and "position 4" in message
    assert key not in message and key.strip("sk- \x1b") not in message


def test_a_key_echoed_in_every_form_is_never_shown_logged_or_cached(hostile_server, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("APOR_LLM_API_KEY", ODD_SECRET)
    server = hostile_server("echo_key", FaultConfig(api_key=ODD_SECRET))
    settings = settings_for(server.url, dialect="json_schema", max_attempts_per_request=1, early_stop_failures=5)
    cache = tmp_path / "c.sqlite"
    run = Run(settings, cache)
    [error] = run(complete_all([req(1)], exceptions=True))  # attempt 1: HTTP 500 quoting the header
    assert isinstance(error, TransportError) and "upstream failed for Bearer ***" in str(error)
    [answer] = Run(settings, cache)(complete_all([req(1)]))  # attempt 2: a 200 whose content and model quote it
    assert "Authorization: Bearer ***" in answer.content
    assert set(server.stats.auth_headers) == {f"Bearer {ODD_SECRET}"}  # it was sent all along
    with ResponseCache(cache) as c:
        stored = c.get(answer.request_hash)
        failures = c.failures(answer.request_hash)
    for text in (str(error), repr(error), answer.content, answer.model, repr(stored), failures[0].error, caplog.text):
        assert key_forms_in(text) == [], text
    raw = cache_bytes(cache)
    assert [form for form in secret_forms(ODD_SECRET) if form.encode() in raw] == []


def test_a_key_echoed_by_the_models_list_is_never_shown(hostile_server, tmp_path, monkeypatch):
    monkeypatch.setenv("APOR_LLM_API_KEY", ODD_SECRET)
    server = hostile_server("honest", FaultConfig(api_key=ODD_SECRET), models="echo_key")
    with pytest.raises(EndpointDown) as info:
        Run(settings_for(server.url, model=None), tmp_path / "c.sqlite")(complete_all([req(1)]))
    message = str(info.value)
    assert "HTTP 500 to GET /models" in message and "model list failed for Bearer ***" in message
    assert key_forms_in(message) == [] and key_forms_in(repr(info.value)) == []


# ------------------------------------------------------------------ 16: control characters


def test_control_characters_from_a_server_are_escaped_in_messages_and_logs(hostile_server, tmp_path, caplog):
    server = hostile_server("escapes")
    error, _ = one_request(server, tmp_path, max_attempts_per_request=1)
    assert isinstance(error, TransportError)
    with ResponseCache(tmp_path / "c.sqlite") as c:
        [failure] = c.failures(error.request_hash)
    for text in (str(error), failure.error, caplog.text):
        assert "\\x1b[31mred" in text and "\\x1b]0;owned-title\\x07" in text and "\\u202eevil\\x9b2J" in text
        assert not CONTROLS.search(text.replace("\n", "")), text  # log records end in a newline


@pytest.mark.parametrize("char", ["\x1b", "\x07", "\x00", "\x7f", "\x9b", "\u202e", "\u2066", "\u200b", "\u2028", "\ufeff"])
def test_escape_controls_makes_every_control_visible(char):
    escaped = escape_controls(f"a{char}b")
    assert escaped.startswith("a\\") and escaped.endswith("b") and char not in escaped
    assert escape_controls("tab\tand\nnewline", keep="\t\n") == "tab\tand\nnewline"
    assert escape_controls("plain ascii, ümlauts and 漢字") == "plain ascii, ümlauts and 漢字"


# ------------------------------------------------------------------ 7: a busy but healthy server


def test_a_server_busy_with_one_request_loses_nothing(hostile_server, tmp_path):
    # HTTP 429 + Retry-After whenever another request is in flight; 4 in flight, 2 attempts each.
    server = hostile_server("busy", FaultConfig(latency_s=0.02))
    settings = settings_for(server.url, dialect="json_schema", concurrency=4, max_attempts_per_request=2, backoff_base_s=0.02)
    run = Run(settings, tmp_path / "c.sqlite")
    results = run(complete_all([req(i) for i in range(12)], exceptions=True))
    assert all(isinstance(r, ChatResult) for r in results), results
    assert server.hostile.refused_busy > 0 and run.stats.rate_limited == server.hostile.refused_busy
    assert run.stats.transport_failures == 0
    with ResponseCache(tmp_path / "c.sqlite") as c:
        assert c.counts().failed_attempts == 0


def test_a_busy_server_costs_no_arrangement(hostile_server, tmp_path):
    project = copy_project(tmp_path / "project")
    mini = project / "configs/mini.yaml"
    mini.write_text(re.sub(r"(?m)^  concurrency: \d+$", "  concurrency: 4", mini.read_text()))
    with_fast_retries(project, max_attempts_per_request=2)
    server = hostile_server("busy", FaultConfig(latency_s=0.02))
    proc = apor_cli(project, "generate", "--no-progress", APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
    assert proc.returncode == 0, proc.stderr[-2000:]
    dataset = load_config(project / "configs/mini.yaml").dataset_dir
    assert server.hostile.refused_busy > 0
    assert pq.read_metadata(dataset / "failures.parquet").num_rows == 0
    assert pq.read_metadata(dataset / "arrangements/raw.parquet").num_rows == 30


# ------------------------------------------------------------------ 17: the model the server says answered


def test_the_model_a_server_says_answered_is_kept_and_replayed(hostile_server, tmp_path):
    server = hostile_server("other_model", served_model="other-model-v2")
    first, _ = one_request(server, tmp_path)
    again, run = one_request(server, tmp_path)
    for result in (first, again):
        assert (result.model, result.served_model, result.answered_by) == ("fault-model", "other-model-v2", "other-model-v2")
    assert again.cached and run.stats.requests_sent == 0


def test_a_run_records_the_model_asked_for_and_the_one_that_answered(hostile_server, tmp_path):
    project = copy_project(tmp_path / "project")
    with_fast_retries(project)
    server = hostile_server("other_model", served_model="other-model-v2")
    proc = apor_cli(project, "run", "--no-progress", APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
    assert proc.returncode == 0, proc.stderr[-2000:]
    dataset = load_config(project / "configs/mini.yaml").dataset_dir
    provenance = pq.read_table(dataset / "arrangements/raw.parquet").column("provenance").to_pylist()
    assert {p["model"] for p in provenance} == {"other-model-v2"}
    llm = json.loads((dataset / "manifest.json").read_text())["llm"]
    assert (llm["model"], llm["served_model"]) == ("fault-model", "other-model-v2")
    card = (dataset / "README.md").read_text()
    assert "`fault-model` asked for; the server said `other-model-v2` answered" in card
    assert validate_dataset(dataset) == []


# ------------------------------------------------------------------ 11: one line and exit 2, no traceback


def apor_cli(project: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("APOR_LLM_")} | env
    return subprocess.run(
        [sys.executable, "-m", "apor", *args, "--config", str(project / "configs/mini.yaml")],
        env=environment, capture_output=True, text=True, timeout=120,
    )


def assert_one_line_exit_2(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    return proc.stderr


@pytest.mark.parametrize(
    "url, says",
    [("http://[::1", "Invalid IPv6 URL"), ("http://host:99999", "out of range"), ("gpu-box:8000", "not an http(s) URL")],
)
def test_a_malformed_llm_url_is_one_line_and_exit_2(tmp_path, url, says):
    project = copy_project(tmp_path / "project")
    stderr = assert_one_line_exit_2(apor_cli(project, "llm", "probe", APOR_LLM_URL=url))
    assert "APOR_LLM_URL entry" in stderr and says in stderr


def test_a_non_ascii_key_is_one_line_and_exit_2_without_the_key(fault_server, tmp_path):
    project = copy_project(tmp_path / "project")
    server = fault_server()
    proc = apor_cli(project, "llm", "probe", APOR_LLM_URL=server.url, APOR_LLM_API_KEY="sk-ключ-секрет")
    stderr = assert_one_line_exit_2(proc)
    assert "APOR_LLM_API_KEY: holds a character that is not ASCII at position 4" in stderr
    assert "ключ" not in stderr + proc.stdout and server.stats.requests == 0


def test_control_characters_never_reach_the_terminal_or_failures_parquet(hostile_server, tmp_path):
    # Every request: an HTTP 500 whose message carries escapes, then answers naming an object made of escapes.
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, max_attempts_per_request=3)
    server = hostile_server("escapes")
    proc = apor_cli(project, "generate", "--no-progress", APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "\\x1b]0;owned-title\\x07" in proc.stderr  # the 500s were logged, escaped
    assert not CONTROLS.search((proc.stdout + proc.stderr).replace("\n", ""))
    failures = pq.read_table(load_config(project / "configs/mini.yaml").dataset_dir / "failures.parquet")
    reasons = [r for rs in failures.column("reasons").to_pylist() for r in rs]
    assert failures.num_rows > 0 and any("unknown objects in the answer: \\x1b[31mred" in r for r in reasons)
    assert not any(CONTROLS.search(r) for r in reasons)
