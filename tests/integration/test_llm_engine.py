"""Which engine the embedded endpoint runs: only the pinned xllamacpp, else one clear error
naming the command that installs it; the engine program's own refusals; and what `apor` refuses
before any instance starts (a port out of range). No model is loaded: these need no real server."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from pathlib import Path

import pytest

from apor.config import LLMSettings
from apor.llm import EmbeddedServer, EmbeddedServerError
from apor.llm import engine
from apor.llm.engine import ENGINE, INSTALL_HINT, PACKAGE


@pytest.fixture
def other_version(tmp_path, monkeypatch, no_llm_env):
    """An xllamacpp 2025.1.1 found first on sys.path: its metadata is what pip would leave."""
    info = tmp_path / f"{PACKAGE}-2025.1.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {PACKAGE}\nVersion: 2025.1.1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return "2025.1.1"


def test_another_engine_version_is_refused_with_the_command_that_installs_ours(other_version):
    server = EmbeddedServer.from_settings(LLMSettings())
    with pytest.raises(EmbeddedServerError) as info:
        asyncio.run(server.start())
    message = str(info.value)
    assert f"{PACKAGE} {other_version} is installed" in message and ENGINE in message and INSTALL_HINT in message
    assert server.processes == []


def _engine(*args: str, env: dict[str, str], isolated: bool = True) -> subprocess.CompletedProcess:
    command = [sys.executable, *(["-I"] if isolated else []), engine.__file__, "--model", "m.gguf", "--alias", "a",
               "--chat-template", "gemma", "--port", "1", "--ctx-size", "512", *args]  # fmt: skip
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)


def test_the_engine_never_serves_without_a_key():
    done = _engine("--parent", str(os.getpid()), env={"PATH": "/usr/bin:/bin"})
    assert done.returncode != 0 and "APOR_ENGINE_API_KEY is not set" in done.stderr


def test_the_engine_exits_when_its_parent_is_already_gone():
    done = _engine("--parent", "1", env={"APOR_ENGINE_API_KEY": "k"})  # pid 1 is never our parent
    assert (done.returncode, done.stdout, done.stderr) == (1, "", "")  # before the key or the engine is looked at


def test_an_instance_refuses_another_xllamacpp_of_its_own_interpreter(tmp_path):
    """The instance runs under `python -I`, which may import another xllamacpp than the pipeline
    checked: it checks the one it finds. (Run here without -I, so that PYTHONPATH can put the
    metadata of a version 2025.1.1 first.)"""
    info = tmp_path / f"{PACKAGE}-2025.1.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {PACKAGE}\nVersion: 2025.1.1\n")
    done = _engine("--parent", str(os.getpid()), env={"PYTHONPATH": str(tmp_path), "APOR_ENGINE_API_KEY": "k"},
                   isolated=False)  # fmt: skip
    assert done.returncode == 1 and f"{PACKAGE} 2025.1.1 is installed, but the embedded model runs on {ENGINE} only" in done.stderr


def apor(*args: str, home: Path | None = None, servers: int = 1, timeout: float = 60) -> subprocess.CompletedProcess:
    """`apor ARGS` with the embedded endpoint (no LLM variable set), `servers` instances and,
    when given, `home` as HOME."""
    env = dict(os.environ, APOR_LLM_SERVERS=str(servers), **({"HOME": str(home)} if home else {}))
    return subprocess.run([sys.executable, "-m", "apor", *args], env=env, capture_output=True, text=True, timeout=timeout)


def assert_one_line(run: subprocess.CompletedProcess, code: int, *quoted: str) -> None:
    assert run.returncode == code and "Traceback" not in run.stderr, run.stderr[-3000:]
    assert len(run.stderr.strip().splitlines()) == 1 and run.stderr.startswith("error: "), run.stderr
    assert all(text in run.stderr for text in quoted), run.stderr


@pytest.mark.parametrize(
    ("port", "servers", "message"),
    [("70000", 1, "--port 70000: must be 0 to 65535"), ("-1", 1, "--port -1: must be 0 to 65535"),
     ("65535", 2, "--port 65535: 2 servers take ports 65535 to 65536, past 65535; give at most 65534")],
    ids=["above", "negative", "the second instance's above"],
)  # fmt: skip
def test_a_port_out_of_range_for_any_instance_is_one_line_and_exit_2(no_llm_env, port, servers, message):
    run = apor("llm", "serve", "--port", port, servers=servers)
    assert_one_line(run, 2, f"error: {message}")
    assert run.stdout == ""

