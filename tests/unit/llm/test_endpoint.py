"""Endpoints: URL handling, choosing remote vs embedded, the embedded models' names."""

from __future__ import annotations

import pytest

from apor.config import LLMSettings
from apor.llm import EMBEDDED_MODELS, EmbeddedServer, EndpointDown, LLMClient, RemoteEndpoint, endpoint_for
from apor.llm.endpoint import display_url, normalize_base_url

pytestmark = pytest.mark.usefixtures("no_llm_env")


@pytest.mark.parametrize(
    "given, expected",
    [
        ("http://gpu:8000", "http://gpu:8000/v1"),
        ("http://gpu:8000/", "http://gpu:8000/v1"),
        ("http://gpu:8000/v1/", "http://gpu:8000/v1"),
        ("https://proxy.example/openai/v1", "https://proxy.example/openai/v1"),
    ],
)
def test_base_urls_end_in_v1(given, expected):
    assert normalize_base_url(given) == expected


def test_a_base_url_must_be_http():
    with pytest.raises(EndpointDown, match="not an http"):
        normalize_base_url("gpu:8000")


def test_credentials_in_a_url_are_not_displayed():
    assert display_url("http://user:pw@gpu:8000/v1") == "http://gpu:8000/v1"
    assert "pw" not in repr(RemoteEndpoint(LLMSettings(base_urls=["http://user:pw@gpu:8000"])))


def test_embedded_when_no_url_is_given_remote_otherwise():
    embedded = endpoint_for(LLMSettings())
    assert isinstance(embedded, EmbeddedServer)
    assert (embedded.model, embedded.max_in_flight, embedded.base_urls) == (
        "gemma-3-270m-q4_k_m+xllamacpp-2026.10.11549", 1, []
    )
    assert endpoint_for(LLMSettings(embedded_model="smollm2-135m")).model == "smollm2-135m-instruct-q4_1+xllamacpp-2026.10.11549"
    remote = endpoint_for(LLMSettings(base_urls=["http://a:1", "http://b:2/v1"], concurrency=3, model="x"))
    assert isinstance(remote, RemoteEndpoint)
    assert (remote.base_urls, remote.max_in_flight, remote.model) == (["http://a:1/v1", "http://b:2/v1"], 3, "x")


def test_remote_limits_adapt_unless_pinned_and_each_embedded_instance_takes_one():
    adaptive = endpoint_for(LLMSettings(base_urls=["http://a:1"], max_concurrency=64))
    assert (adaptive.adaptive, adaptive.max_in_flight) == (True, 64)
    pinned = endpoint_for(LLMSettings(base_urls=["http://a:1"], concurrency=4))
    assert (pinned.adaptive, pinned.max_in_flight) == (False, 4)
    embedded = endpoint_for(LLMSettings(concurrency=8))
    assert (embedded.adaptive, embedded.max_in_flight) == (False, 1)  # llm.concurrency is for remote URLs


def test_the_embedded_servers_capacity_is_known_before_it_starts():
    """The generation stage sizes its pool of environments with it before any request (the
    instances, so their URLs, start with the first): one per instance, not one in all."""
    server = EmbeddedServer(EMBEDDED_MODELS["gemma3-270m"], instances=3)
    assert server.base_urls == [] and LLMClient(LLMSettings(), None, server).capacity == 3
    remote = LLMSettings(base_urls=["http://a:1", "http://b:2"], concurrency=2)
    assert LLMClient(remote, None).capacity == 4


def test_the_embedded_model_names_are_stable():
    """They are part of every cache key: renaming one invalidates every cached answer. They name
    the engine, so the answers of earlier engines (llama-cpp-python's server, under the bare model
    names; then a llama-server built from llama-cpp-python 0.3.36's sources, under
    `+llama-server-0.3.36`) are never taken for this engine's."""
    assert {k: (m.alias, m.chat_template) for k, m in EMBEDDED_MODELS.items()} == {
        "gemma3-270m": ("gemma-3-270m-q4_k_m+xllamacpp-2026.10.11549", "gemma"),
        "smollm2-135m": ("smollm2-135m-instruct-q4_1+xllamacpp-2026.10.11549", "chatml"),
    }


def test_the_api_key_goes_to_remote_endpoints_only(monkeypatch):
    monkeypatch.setenv("APOR_LLM_API_KEY", "sk-123")
    assert RemoteEndpoint(LLMSettings(base_urls=["http://a:1"])).auth_headers() == {"Authorization": "Bearer sk-123"}
    assert EmbeddedServer.from_settings(LLMSettings()).auth_headers() == {}
