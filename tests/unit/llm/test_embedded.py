"""The embedded server's pure parts: its settings from the environment, the environment llama-server
runs in, free ports, and the build's extraction of the sdist."""

from __future__ import annotations

import io
import os
import tarfile
from pathlib import Path

import pytest

from apor.llm.build_server import _extract_llama_cpp
from apor.llm.embedded import _free_ports, default_instances, default_threads, engine_environment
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


def test_llama_server_gets_no_llama_settings_and_no_user_config(monkeypatch):
    monkeypatch.setenv("LLAMA_API_KEY", "k")
    monkeypatch.setenv("LLAMA_ARG_TOP_K", "1")
    monkeypatch.setenv("XDG_CONFIG_HOME", "/home/someone/.config")
    environment = engine_environment()
    assert not [k for k in environment if k.startswith("LLAMA_")]
    assert environment["XDG_CONFIG_HOME"] == os.devnull
    assert not (Path(environment["XDG_CONFIG_HOME"]) / "llama.cpp" / "config.ini").exists()
    assert environment["PATH"] == os.environ["PATH"]


def test_free_ports_are_distinct():
    ports = _free_ports("127.0.0.1", 8)
    assert len(set(ports)) == 8 and all(p > 0 for p in ports)


def _member(archive: tarfile.TarFile, name: str, data: bytes = b"x", kind: bytes = tarfile.REGTYPE, link: str = "") -> None:
    info = tarfile.TarInfo(name)
    info.type, info.linkname, info.size = kind, link, len(data) if kind == tarfile.REGTYPE else 0
    archive.addfile(info, io.BytesIO(data) if kind == tarfile.REGTYPE else None)


def test_the_sdist_gives_only_plain_files_under_vendor_llama_cpp(tmp_path):
    sdist = tmp_path / "llama_cpp_python-0.3.36.tar.gz"
    with tarfile.open(sdist, "w:gz") as archive:
        _member(archive, "llama_cpp_python-0.3.36/vendor/llama.cpp/CMakeLists.txt", b"project(llama)")
        _member(archive, "llama_cpp_python-0.3.36/llama_cpp/__init__.py")
        _member(archive, "llama_cpp_python-0.3.36/vendor/llama.cpp/../../../escaped.txt")
        _member(archive, "llama_cpp_python-0.3.36/vendor/llama.cpp/passwd", kind=tarfile.SYMTYPE, link="/etc/passwd")
    source = _extract_llama_cpp(sdist, tmp_path / "src")
    assert (source / "CMakeLists.txt").read_bytes() == b"project(llama)"
    assert sorted(p.name for p in (tmp_path / "src").rglob("*") if p.is_file() or p.is_symlink()) == ["CMakeLists.txt"]
    assert not (tmp_path / "escaped.txt").exists()
