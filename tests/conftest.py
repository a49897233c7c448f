"""Fixtures shared by the tests: a real fault-injecting OpenAI-compatible server, a mini dataset
generated against it once per session, and a stand-in PARSEC checkout (support/parsec_checkout.py)."""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from support.fault_server import FaultConfig, FaultServer
from support.hostile_server import HostileServer, Hostility

#: parsec_checkout, parsec_texts, fixture_parsec: a stand-in PARSEC checkout of our own texts.
pytest_plugins = ["support.parsec_checkout"]


@pytest.fixture(scope="session", autouse=True)
def no_parsec_download(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """No test clones PARSEC from the network (git may use local folders only) or writes into the
    user's cache folder (XDG_CACHE_HOME is the session's own); subprocesses inherit both."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("GIT_ALLOW_PROTOCOL", "file")
        patch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg_cache")))
        patch.delenv("APOR_PARSEC_DIR", raising=False)
        yield


@pytest.fixture
def fault_server() -> Iterator[Callable[..., FaultServer]]:
    """A factory: `fault_server(http_500=0.5)` or `fault_server(FaultConfig(...))` starts a
    server on 127.0.0.1; every server started is stopped at the end of the test."""
    servers: list[FaultServer] = []

    def start(config: FaultConfig | None = None, **overrides: object) -> FaultServer:
        if config is None:
            config = FaultConfig(**overrides)  # type: ignore[arg-type]
        server = FaultServer(config).start()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.stop()


@pytest.fixture
def hostile_server() -> Iterator[Callable[..., HostileServer]]:
    """A factory: `hostile_server("trickle", trickle_s=0.05)` (Hostility fields) or
    `hostile_server(Hostility(...), FaultConfig(...))`; every server is stopped at the end."""
    servers: list[HostileServer] = []

    def start(hostility: Hostility | str, config: FaultConfig | None = None, **fields: object) -> HostileServer:
        if isinstance(hostility, str):
            hostility = Hostility(hostility, **fields)  # type: ignore[arg-type]
        server = HostileServer(hostility, config).start()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.stop()


@pytest.fixture
def closed_port_url() -> str:
    """A base URL on 127.0.0.1 where nothing listens."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}/v1"


@pytest.fixture
def no_llm_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """The LLM environment variables of the machine running the tests must not leak in."""
    for name in ("APOR_LLM_API_KEY", "APOR_LLM_URL", "APOR_LLM_MODEL", "OPENAI_BASE_URL", "OPENAI_API_KEY"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def embedded_engine(no_llm_env: None) -> None:
    """Skips the test unless the pinned engine of the embedded server is installed (fails under CI)."""
    from apor.llm.embedded import EmbeddedServerError, check_engine

    try:
        check_engine()
    except EmbeddedServerError as exc:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"CI is set but {exc}")
        pytest.skip(str(exc))


@pytest.fixture(scope="module", params=["shipped", "readme-profile-added"])
def checkout(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's inputs: the checkout as shipped, and a copy with the profile that
    profiles/README.md shows added, so each test of the shipped profiles runs on both."""
    from support.project_copy import ROOT, with_readme_profile

    return ROOT if request.param == "shipped" else with_readme_profile(tmp_path_factory.mktemp("readme_profile"))


@pytest.fixture(scope="session")
def mini_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A mini dataset generated once per session against the test server. Read-only: tests that
    write (reviews) copy it first."""
    from support.view_fixtures import build_mini_dataset

    return build_mini_dataset(tmp_path_factory.mktemp("mini") / "project")


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The synthetic world of support/dataset_fixtures.py exported once per session with the real
    exporter. Read-only: a test that changes a file writes its own copy (`write_dataset`)."""
    from support.dataset_fixtures import write_dataset

    return write_dataset(tmp_path_factory.mktemp("synthetic")).path
