"""Shared helpers of the eval tests (CSLM, APOLLO, the report): a small exported dataset, LLM
settings for the fault server, and a look at the requests the client sent (from the cache)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from support.dataset_fixtures import write_dataset
from support.fault_server import FaultServer

from apor.config import LLMSettings
from apor.eval.score import load_scenarios
from apor.llm.cache import ResponseCache
from apor.models import Scenario


def fixture_dataset(root: Path) -> Path:
    """The synthetic world of dataset_fixtures exported with the real exporter (263 scenarios,
    3 profiles, 12 environments); returns the dataset folder."""
    return write_dataset(root).path


def scenarios_of(dataset: Path, env_id: str | None = None, targets: int | None = None) -> list[Scenario]:
    """Clean + corrupted scenarios, optionally of one environment and its first `targets` targets."""
    split = load_scenarios(dataset)
    rows = [s for r in split.values() for s in r if env_id is None or s.env_id == env_id]
    if targets is not None:
        keep = sorted({s.target_arrangement_id for s in rows})[:targets]
        rows = [s for s in rows if s.target_arrangement_id in keep]
    return rows


def fast_settings(server: FaultServer, **overrides: object) -> LLMSettings:
    """Settings for the fault server: short timeouts and backoff (a test never waits long), and the
    dialect configured rather than probed (a probe would meet the injected answer faults too)."""
    fields = {"base_urls": [server.url], "model": server.model, "request_timeout_s": 5.0, "backoff_base_s": 0.01,
              "backoff_max_s": 0.05, "max_attempts_per_request": 6, "dialect": "json_schema", **overrides}
    return LLMSettings(**fields)  # type: ignore[arg-type]


def sent_request(cache_path: Path, request_hash: str) -> dict:
    """The canonical request stored with an answer (model, messages, sampling, schema)."""
    with ResponseCache(cache_path) as cache:
        stored = cache.get(request_hash)
    assert stored is not None, f"no answer cached under {request_hash[:12]}"
    return json.loads(stored.request)


def demonstration_contents(scenarios: Sequence[Scenario]) -> set[tuple]:
    """Distinct demonstrations (by content) in the histories of `scenarios`, with their surfaces."""
    return {
        (tuple(s.surfaces), tuple((p.instance_id, p.surface_id) for p in demo))
        for s in scenarios
        for demo in s.history
    }
