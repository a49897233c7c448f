"""Which llama-server the embedded endpoint runs: only the pinned build, else one clear error
naming the command that builds it (no model is loaded: these need no real server)."""

from __future__ import annotations

import asyncio
import re

import pytest

from apor.config import LLMSettings
from apor.llm import EmbeddedServer, EmbeddedServerError
from apor.llm.engine import BUILD_COMMAND, BUILD_TAG


@pytest.fixture
def impostor(tmp_path, monkeypatch, no_llm_env):
    """APOR_LLAMA_SERVER pointing at a script that answers --version like another build."""
    path = tmp_path / "llama-server"
    path.write_text("#!/bin/sh\necho 'version: 6500 (abc1234)'\n")
    path.chmod(0o755)
    monkeypatch.setenv("APOR_LLAMA_SERVER", str(path))
    return path


def test_another_llama_server_build_is_refused_with_the_command_that_builds_ours(impostor):
    server = EmbeddedServer.from_settings(LLMSettings())
    with pytest.raises(EmbeddedServerError) as info:
        asyncio.run(server.start())
    message = str(info.value)
    assert "'version: 6500 (abc1234)'" in message and BUILD_TAG in message and BUILD_COMMAND in message
    assert server.processes == []


def test_a_server_path_that_is_not_executable_is_named(impostor):
    impostor.chmod(0o644)
    with pytest.raises(EmbeddedServerError, match=re.escape(f"APOR_LLAMA_SERVER={impostor}: not an executable file")):
        asyncio.run(EmbeddedServer.from_settings(LLMSettings()).start())
