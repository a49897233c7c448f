"""The embedded server's pure parts: its settings from the environment, the environment its
instances run in, free ports, and the engine's one pin."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from apor.llm.embedded import _free_ports, default_instances, default_threads
from apor.llm.engine import PACKAGE, XLLAMACPP_VERSION, engine_environment
from apor.llm.errors import EmbeddedServerError


@pytest.mark.parametrize("value", ["0", "-3", "two", "1.5"])
def test_a_count_below_one_or_not_whole_is_refused_naming_the_variable(monkeypatch, value):
    monkeypatch.setenv("APOR_LLM_SERVERS", value)
    monkeypatch.setenv("APOR_LLM_THREADS", value)
    for read, name in ((default_instances, "APOR_LLM_SERVERS"), (default_threads, "APOR_LLM_THREADS")):
        with pytest.raises(EmbeddedServerError, match=f"{name} must be a whole number of at least 1, got '{value}'"):
            read()


def test_counts_from_the_environment(monkeypatch):
    monkeypatch.setenv("APOR_LLM_SERVERS", "3")
    monkeypatch.delenv("APOR_LLM_THREADS", raising=False)
    assert (default_instances(), default_threads()) == (3, 1)


def test_the_instances_get_no_ggml_settings():
    environment = engine_environment({"GGML_CPU_TILED_MM": "1", "GGML_CPU_DISABLE_FUSION": "1", "PATH": "/bin"})
    assert environment == {"PATH": "/bin"}


def test_the_local_extra_pins_the_engine_the_aliases_name():
    """pyproject.toml installs the engine, llm/engine.py names it in every alias: one version."""
    pyproject = tomllib.loads((Path(__file__).parents[3] / "pyproject.toml").read_text())
    pins = [d for d in pyproject["project"]["optional-dependencies"]["local"] if d.startswith(PACKAGE)]
    assert pins == [f"{PACKAGE}=={XLLAMACPP_VERSION}"]


def test_free_ports_are_distinct():
    ports = _free_ports("127.0.0.1", 8)
    assert len(set(ports)) == 8 and all(p > 0 for p in ports)
