"""`apor run` end to end on the mini preset against the fault-injecting server (real HTTP on
127.0.0.1): faults lose nothing, a rerun makes no request, a SIGKILLed run resumes to the same
bytes, and an 11th profile generates only its own data."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from apor.card import UNPLACED_SHARE_OF_ACTIONABLE
from apor.checks.dataset import validate_dataset
from apor.config import load_config
from support.fault_server import FaultConfig, FaultServer
from support.project_copy import copy_project

FAULTY = FaultConfig(
    http_500=0.1, http_429=0.05, drop=0.05, hang=0.03, hang_s=1.5,
    malformed_json=0.08, schema_violation=0.05, truncated=0.05, unknown_surface=0.05, missing_object=0.05,
)


def apor_run(
    project: Path, server: FaultServer, *extra: str, timeout: float = 600, name_model: bool = True
) -> subprocess.CompletedProcess:
    """`apor run` on the mini preset against `server`; without `name_model`, APOR_LLM_MODEL is
    unset, so the client asks the server's GET /v1/models for it."""
    env = dict(os.environ, APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
    if not name_model:
        del env["APOR_LLM_MODEL"]
    env.pop("APOR_LLM_API_KEY", None)
    return subprocess.run(
        [sys.executable, "-m", "apor", "run", "--config", str(project / "configs/mini.yaml"), "--no-progress", *extra],
        env=env, capture_output=True, text=True, timeout=timeout,
    )


def with_fast_retries(project: Path, **llm: object) -> None:
    """Keep the test quick: short timeouts and backoff (hangs last 1.5 s); more `llm` settings."""
    mini = project / "configs/mini.yaml"
    settings = {"request_timeout_s": 1.0, "backoff_base_s": 0.01, "backoff_max_s": 0.05, "max_attempts_per_request": 10, **llm}
    lines = "".join(f"  {k}: {v}\n" for k, v in settings.items())
    mini.write_text(mini.read_text().replace("llm:\n", "llm:\n" + lines))


def data_files(dataset: Path) -> dict[str, bytes]:
    """Every file of the dataset but the timing log, which is wall-clock by nature."""
    return {
        p.relative_to(dataset).as_posix(): p.read_bytes()
        for p in sorted(dataset.rglob("*"))
        if p.is_file() and "logs" not in p.relative_to(dataset).parts
    }


@pytest.fixture
def project(tmp_path: Path) -> Path:
    project = copy_project(tmp_path / "project")
    with_fast_retries(project)
    return project


def test_faults_lose_nothing_and_rerun_is_free(project: Path):
    config = load_config(project / "configs/mini.yaml")
    with FaultServer(FAULTY) as server:
        first = apor_run(project, server)
        assert first.returncode == 0, first.stderr[-3000:]
        stats = server.stats
        assert sum(stats.faults.values()) > 0, "the server injected no fault at all"
        dataset = config.dataset_dir
        assert validate_dataset(dataset) == []

        arrangements = pq.read_table(dataset / "arrangements/raw.parquet")
        failures = pq.read_table(dataset / "failures.parquet")
        ids = arrangements.column("arrangement_id").to_pylist() + failures.column("arrangement_id").to_pylist()
        n_profiles = len(list((project / "profiles").glob("*.yaml")))
        expected = n_profiles * config.users_per_profile * len(config.rooms) * config.generation.arrangements_per_env
        assert len(ids) == len(set(ids)) == expected  # nothing lost, nothing duplicated
        for reasons in failures.column("reasons").to_pylist():
            assert reasons and all(r.startswith("attempt ") for r in reasons)
        # Retries are bounded: per request body at most max_attempts_per_request attempts.
        assert max(stats.per_body.values()) <= config.llm.max_attempts_per_request
        # Answer-level faults show up as re-prompts recorded in provenance.
        attempts = [p["attempts"] for p in arrangements.column("provenance").to_pylist()]
        assert max(attempts) > 1

        before = data_files(dataset)
        sent = server.stats.completions
        second = apor_run(project, server)
        assert second.returncode == 0, second.stderr[-3000:]
        assert server.stats.completions == sent, "a rerun must be served from the cache"
        assert data_files(dataset) == before


def test_a_model_learnt_from_the_server_is_the_one_recorded(tmp_path: Path):
    """Without APOR_LLM_MODEL the model comes from GET /v1/models when the endpoint starts; the
    manifest and the card name it (not the embedded default), a fully cached rerun too."""
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, dialect="json_schema")
    dataset = load_config(project / "configs/mini.yaml").dataset_dir
    with FaultServer(FaultConfig()) as server:
        for run in ("first", "cached rerun"):
            sent = server.stats.completions
            done = apor_run(project, server, name_model=False)
            assert done.returncode == 0, done.stderr[-3000:]
            manifest = json.loads((dataset / "manifest.json").read_text())
            assert manifest["llm"]["model"] == server.model, run
            assert "served_model" not in manifest["llm"], run
            card = (dataset / "README.md").read_text()
            assert f"`{server.model}`" in card and "gemma3-270m" not in card, run
        assert server.stats.completions == sent, "the rerun must be served from the cache"
        assert server.stats.models_requests >= 2  # each run asked the server for its model


def test_the_summary_names_each_unplaced_figure_as_the_card_does(project: Path):
    """The summary's pooled actionable share and the verdict's share of all objects are two
    different ratios: each line says which one it prints, in the card's words."""
    with FaultServer(FaultConfig()) as server:
        done = apor_run(project, server)
    assert done.returncode == 0, done.stderr[-3000:]
    stats = json.loads((load_config(project / "configs/mini.yaml").dataset_dir / "stats.json").read_text())
    evaluated = stats["by_variant"][stats["evaluation_variant"]]
    summary, verdict_line = done.stdout.splitlines()[1:3]
    assert summary.endswith(f", {UNPLACED_SHARE_OF_ACTIONABLE} {evaluated['gt_unplaced_ratio']}")
    assert f"GT-unplaced {stats['fidelity']['overall']['gt_unplaced_ratio_all_objects']:.2f} of all objects (paper 0.17)" in verdict_line


def test_killed_run_resumes_to_identical_bytes(tmp_path: Path):
    # A fixed dialect: no probe requests, so every request the server sees is an arrangement's.
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, dialect="json_schema")
    reference = copy_project(tmp_path / "reference")
    with_fast_retries(reference, dialect="json_schema")
    slow = FaultConfig(malformed_json=0.1, truncated=0.05, latency_s=0.05)
    with FaultServer(slow) as server:
        assert apor_run(reference, server).returncode == 0
        expected = data_files(load_config(reference / "configs/mini.yaml").dataset_dir)

    with FaultServer(slow) as server:
        env = dict(os.environ, APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
        proc = subprocess.Popen(
            [sys.executable, "-m", "apor", "run", "--config", str(project / "configs/mini.yaml"), "--no-progress"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 120
        while server.stats.answered < 12 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert proc.poll() is None, "the run finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        answered_before_kill = server.stats.answered_per_body.copy()

        resumed = apor_run(project, server)
        assert resumed.returncode == 0, resumed.stderr[-3000:]
        # Nothing answered before the kill was asked again, except those in flight when it died
        # (answered by the server, never received by the client): at most `concurrency` of them.
        repeated = [b for b, n in server.stats.answered_per_body.items() if n > 1]
        assert len(repeated) <= load_config(project / "configs/mini.yaml").llm.concurrency, repeated
        assert sum(answered_before_kill.values()) >= 12
    assert data_files(load_config(project / "configs/mini.yaml").dataset_dir) == expected


def test_an_eleventh_profile_generates_only_its_own_data(tmp_path: Path):
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, dialect="json_schema")  # no probe requests
    config = load_config(project / "configs/mini.yaml")
    with FaultServer(FaultConfig()) as server:
        assert apor_run(project, server).returncode == 0
        before = {
            name: pq.read_table(config.dataset_dir / name)
            for name in ("arrangements/raw.parquet", "arrangements/reduced40.parquet", "environments.parquet",
                         "scenarios/reduced40/clean.parquet", "scenarios/reduced40/errors.parquet")
        }
        sent = server.stats.completions

        new = project / "profiles/minimalist.yaml"
        shutil.copy(project / "profiles/room.yaml", new)  # profile_checks: report (default): no re-prompt for the profile
        new.write_text(new.read_text().replace("id: room", "id: minimalist", 1).replace("name: Room", "name: Minimalist", 1))
        again = apor_run(project, server)
        assert again.returncode == 0, again.stderr[-3000:]
        # Only the new profile's arrangements were asked for (one request each: no faults here).
        assert server.stats.completions - sent == config.generation.arrangements_per_env

        for name, old in before.items():
            table = pq.read_table(config.dataset_dir / name)
            assert "minimalist" in table.column("profile_id").to_pylist()
            kept = table.filter(pc.not_equal(table["profile_id"], "minimalist"))
            assert kept.equals(old), name


def test_a_refused_request_becomes_a_failure_record(tmp_path: Path):
    """A request the server refuses every time (here: HTTP 400 for prompts naming one object)
    is recorded in failures.parquet with its reasons; the rest of the run goes on."""
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, dialect="json_schema", early_stop_failures=100)
    config = load_config(project / "configs/mini.yaml")
    from apor.runner import build_world
    from apor.stages.environments import pool_for

    env = build_world(config).environments[0]
    marker = pool_for(f"{env.env_id}-a0", env.room, build_world(config).inputs.catalog.objects, config.seed,
                      max_objects=config.generation.max_objects)[0].instance_id
    with FaultServer(FaultConfig(reject_marker=f"- {marker}:")) as server:
        run = apor_run(project, server)
        assert run.returncode == 0, run.stderr[-3000:]
    failures = pq.read_table(config.dataset_dir / "failures.parquet").to_pylist()
    assert f"{env.env_id}-a0" in {f["arrangement_id"] for f in failures}
    for f in failures:
        assert all("request failed" in r for r in f["reasons"])
        assert f["attempts"] == config.generation.max_restarts + 1  # one request per restart
    arrangements = pq.read_table(config.dataset_dir / "arrangements/raw.parquet").num_rows
    assert arrangements + len(failures) == 30 and arrangements > 0
    assert validate_dataset(config.dataset_dir) == []


def test_unreachable_server_stops_with_one_clear_line(tmp_path: Path, closed_port_url: str):
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, early_stop_failures=2, max_attempts_per_request=2)
    env = dict(os.environ, APOR_LLM_URL=closed_port_url, APOR_LLM_MODEL="some-model")
    run = subprocess.run(
        [sys.executable, "-m", "apor", "run", "--config", str(project / "configs/mini.yaml"), "--no-progress"],
        env=env, capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 3, run.stderr[-3000:]
    assert "Traceback" not in run.stderr
    assert closed_port_url.split("/v1")[0] in run.stderr
    assert not load_config(project / "configs/mini.yaml").dataset_dir.exists()
