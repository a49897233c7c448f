"""`apor catalog expand` against the fault-injecting server: schema-validated, de-duplicated
objects appended to catalogs/objects_llm.yaml, which the next run's catalog includes."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from apor.cli import app
from apor.config import LLMSettings
from apor.inputs import LLM_OBJECTS_FILE, Catalog, load_catalog, load_profiles
from apor.llm.cache import ResponseCache
from apor.llm.client import LLMClient
from apor.llm.prompts import PromptLibrary
from apor.stages.catalogs import expand_catalog
from support.fault_server import FaultConfig, FaultServer
from support.project_copy import copy_project


@pytest.fixture
def server():
    with FaultServer(FaultConfig()) as s:
        yield s


def _expand(project: Path, server: FaultServer, catalog: Catalog, count: int):
    settings = LLMSettings(base_urls=[server.url], model=server.model, dialect="json_schema")
    profile = next(p for p in load_profiles(project / "profiles") if p.id == "taxonomic")

    async def go():
        async with LLMClient(settings, ResponseCache(project / "cache.sqlite")) as client:
            return await expand_catalog(client, PromptLibrary(project / "prompts"), catalog, profile, count, 7)

    return asyncio.run(go())


def test_expand_adds_valid_new_objects(tmp_path: Path, server: FaultServer, monkeypatch):
    project = copy_project(tmp_path)
    monkeypatch.setenv("APOR_LLM_URL", server.url)
    monkeypatch.setenv("APOR_LLM_MODEL", server.model)
    before = load_catalog(project / "catalogs")
    result = CliRunner().invoke(app, ["catalog", "expand", "--profile", "taxonomic", "--count", "4",
                                      "--config", str(project / "configs/mini.yaml")])
    assert result.exit_code == 0, result.output
    written = yaml.safe_load((project / "catalogs" / LLM_OBJECTS_FILE).read_text())["objects"]
    assert 1 <= len(written) <= 4
    after = load_catalog(project / "catalogs")
    new = [o for o in after.objects if o.source == "llm"]
    assert len(after.objects) == len(before.objects) + len(new) == len(before.objects) + len(written)
    categories = {o.category for o in before.objects}
    for obj in new:
        assert obj.profiles == ["taxonomic"]
        assert obj.category in categories
        assert obj.provenance.startswith("model=fault-model; request=")
    assert f"{len(new)} of 4 added" in result.output

    # A second expansion appends, never rewriting or duplicating what is there.
    again = CliRunner().invoke(app, ["catalog", "expand", "--profile", "taxonomic", "--count", "2",
                                     "--config", str(project / "configs/mini.yaml")])
    assert again.exit_code == 0, again.output
    final = load_catalog(project / "catalogs")
    ids = [o.object_id for o in final.objects]
    assert len(ids) == len(set(ids))
    rewritten = yaml.safe_load((project / "catalogs" / LLM_OBJECTS_FILE).read_text())["objects"]
    assert rewritten[: len(written)] == written, "earlier entries must stay as they were"
    assert len(rewritten) > len(written), "the second expansion added nothing"
    assert {o.object_id for o in new} <= set(ids)


def test_expand_rejects_names_already_in_the_catalog(tmp_path: Path, server: FaultServer):
    project = copy_project(tmp_path)
    catalog = load_catalog(project / "catalogs")
    first = _expand(project, server, catalog, 3)
    assert first.added
    # The same request again (same prompt, same seed) against a catalog that already holds those
    # names: the cached answer proposes them again and every one is refused as a duplicate.
    known = [o.model_copy(update={"profiles": []}) for o in first.added]  # keeps the prompt's avoid-list unchanged
    grown = Catalog(furniture=catalog.furniture, rooms=catalog.rooms, objects=tuple(sorted(
        [*catalog.objects, *known], key=lambda o: o.object_id)))
    second = _expand(project, server, grown, 3)
    assert all(o.object_id not in {k.object_id for k in known} for o in second.added)
    assert sum("already in the catalog" in r for r in second.rejected) >= len(first.added)


def test_expand_unknown_profile_is_an_input_error(tmp_path: Path, server: FaultServer, monkeypatch):
    project = copy_project(tmp_path)
    monkeypatch.setenv("APOR_LLM_URL", server.url)
    result = CliRunner().invoke(app, ["catalog", "expand", "--profile", "nobody", "--config",
                                      str(project / "configs/mini.yaml")])
    assert result.exit_code != 0
    assert "nobody" in str(result.exception)
    assert not (project / "catalogs" / LLM_OBJECTS_FILE).exists()
