"""A password in the endpoint URL is never shown nor stored (issue 17, item 12): real `apor run`
subprocesses with APOR_LLM_URL=http://alice:<password>@host/v1 against the fault server, at -vv
(every library's debug lines included) and at the default verbosity, and against a closed port
(the error path); the password is in no line of stdout or stderr and in no file of the project
(dataset, failures, manifest, card, response cache, logs)."""

from __future__ import annotations

import base64
import os
import subprocess
import sys
from pathlib import Path

import pytest
from support.project_copy import copy_project
from integration.test_pipeline import with_fast_retries

PASSWORD = "SeKrEt-9f3b"
USER = "alice"
# The user-info goes to the server as this Authorization value, which a careless proxy may echo.
BASIC = base64.b64encode(f"{USER}:{PASSWORD}".encode()).decode()


@pytest.fixture
def project(tmp_path: Path) -> Path:
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, max_attempts_per_request=2)
    return project


def with_credentials(url: str) -> str:
    scheme, rest = url.split("://", 1)
    return f"{scheme}://{USER}:{PASSWORD}@{rest}"


def run_with(project: Path, url: str, *options: str, model: str = "m") -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("APOR_LLM_", "OPENAI_"))}
    # Wide lines: rich must not wrap a log line in the middle of the password.
    env |= {"APOR_LLM_URL": url, "APOR_LLM_MODEL": model, "COLUMNS": "10000"}
    return subprocess.run(
        [sys.executable, "-m", "apor", *options, "run", "--config", str(project / "configs/mini.yaml"), "--no-progress"],
        env=env, capture_output=True, text=True, timeout=600, cwd=project,
    )


def files_holding(folder: Path, text: str) -> list[str]:
    needle = text.encode()
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file() and needle in p.read_bytes())


def assert_never_shown(run: subprocess.CompletedProcess, project: Path) -> None:
    for form in (PASSWORD, BASIC):
        assert form not in run.stdout
        leaked = [line for line in run.stderr.splitlines() if form in line]
        assert leaked == [], f"{len(leaked)} line(s) of stderr show {form}, e.g. {leaked[0]!r}"
        assert files_holding(project, form) == [], f"files under the project hold {form}"
    assert "Traceback" not in run.stderr, run.stderr[-3000:]


@pytest.mark.parametrize("verbosity", [("-vv",), ()], ids=["-vv", "default"])
def test_a_run_never_shows_the_password_of_its_url(project, fault_server, verbosity):
    # Some failed attempts, their error bodies quoting the request's Authorization header: their
    # log lines, the failed attempts the cache records and the failures' reasons must not quote it.
    server = fault_server(http_500=0.2, transport_seed=3, echo_auth_in_errors=True)
    run = run_with(project, with_credentials(server.url), *verbosity, model=server.model)
    assert run.returncode == 0, run.stderr[-3000:]
    assert server.stats.completions > 0 and server.stats.auth_headers[f"Basic {BASIC}"] > 0
    assert_never_shown(run, project)
    if verbosity:
        assert "HTTP Request: POST http://" in run.stderr, "the HTTP library's request lines are shown at -vv"
        assert f"{USER}:" not in run.stderr  # the user-info goes as a whole


@pytest.mark.parametrize("verbosity", [("-vv",), ()], ids=["-vv", "default"])
def test_an_unreachable_url_never_shows_its_password(project, closed_port_url, verbosity):
    run = run_with(project, with_credentials(closed_port_url), *verbosity)
    assert run.returncode == 3, run.stderr[-3000:]
    assert "error:" in run.stderr
    assert_never_shown(run, project)
