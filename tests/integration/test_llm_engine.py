"""Which engine the embedded endpoint runs: only the pinned xllamacpp, else one clear error
naming the command that installs it; and the engine program's own refusals (no model is
loaded: these need no real server)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys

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
