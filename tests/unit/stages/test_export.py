"""Stage 6: the dataset folder (layout, determinism, manifest, card, atomic swap, stage runners)."""

from __future__ import annotations

import hashlib
import importlib.resources
import json
import random
import re
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml
from support.dataset_fixtures import COMPLEXITY_DOC, LLM, build_world, fixture_config, write_dataset

import apor.stages.export as export_module
from apor.checks.dataset import validate_dataset
from apor.dataset import DatasetLayout
from apor.errors import AporError
from apor.models import GenerationFailure
from apor.runner import run_reduce, run_scenarios
from apor.card import llm_record

EXPECTED_FILES = {
    "README.md", "manifest.json", "stats.json", "croissant.json", "fidelity.png",
    "catalog/objects.parquet", "catalog/furniture.parquet", "catalog/surfaces.parquet",
    "profiles.parquet", "users.parquet", "environments.parquet", "failures.parquet",
    "arrangements/raw.parquet", "arrangements/reduced40.parquet",
    "scenarios/reduced40/clean.parquet", "scenarios/reduced40/errors.parquet",
    "scenarios/raw/clean.parquet", "scenarios/raw/errors.parquet",
}


def snapshot(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def test_writes_the_contract_layout_and_a_valid_dataset(tmp_path):
    result = write_dataset(tmp_path)
    assert result.path == tmp_path / "datasets" / "fixture"
    assert set(snapshot(result.path)) == EXPECTED_FILES
    assert set(result.rows) == {f for f in EXPECTED_FILES if f.endswith(".parquet")}
    assert result.rows["arrangements/raw.parquet"] == len(build_world().arrangements)
    assert result.rows["scenarios/reduced40/errors.parquet"] > 0
    assert validate_dataset(result.path) == []
    assert leftovers(result.path.parent) == []


def test_same_inputs_give_byte_identical_files(tmp_path):
    first = snapshot(write_dataset(tmp_path / "a").path)
    again = snapshot(write_dataset(tmp_path / "a").path)  # over the existing folder
    elsewhere = snapshot(write_dataset(tmp_path / "somewhere" / "else").path)  # another absolute path
    world = build_world()
    random.Random(3).shuffle(world.arrangements)  # generation order must not matter
    shuffled = snapshot(write_dataset(tmp_path / "b", world=world).path)
    assert first == again == elsewhere == shuffled
    other_seed = snapshot(write_dataset(tmp_path / "c", seed=1).path)
    assert other_seed["scenarios/reduced40/clean.parquet"] != first["scenarios/reduced40/clean.parquet"]


def test_no_absolute_paths_or_timestamps(tmp_path):
    folder = write_dataset(tmp_path).path
    for rel in ("README.md", "manifest.json", "stats.json"):
        text = (folder / rel).read_text()
        assert str(tmp_path) not in text and "/tmp" not in text
        assert not re.search(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}", text), rel
    for path in folder.rglob("*.parquet"):
        metadata = pq.read_metadata(path).metadata or {}
        assert set(metadata) <= {b"ARROW:schema"}, path
        assert str(tmp_path).encode() not in path.read_bytes()


def test_manifest_lists_config_versions_llm_and_every_file(tmp_path):
    folder = write_dataset(tmp_path).path
    config = fixture_config(tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["config"] == json.loads(config.canonical_json())
    assert manifest["config_hash"] == config.config_hash()
    assert manifest["llm"] == LLM
    assert set(manifest["versions"]) == {"apor", "pyarrow", "pandas", "pydantic", "numpy", "python"}
    assert manifest["variants"] == ["reduced40", "raw"]
    assert manifest["complexity_formula"] == COMPLEXITY_DOC
    assert set(manifest["files"]) == EXPECTED_FILES - {"manifest.json", "README.md"}  # the card may be edited
    for rel, info in manifest["files"].items():
        path = folder / rel
        assert info["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
        assert info["bytes"] == path.stat().st_size
        assert info["rows"] == (pq.read_metadata(path).num_rows if rel.endswith(".parquet") else None)


def test_llm_record_keeps_neither_urls_nor_keys_nor_paths():
    llm = {"model": "/home/me/models/gemma-3-270m.Q4_K_M.gguf", "dialect": "json_object",
           "base_url": "http://user:secret@10.0.0.1:8000/v1", "api_key": "sk-secret"}
    assert llm_record(llm) == {"model": "gemma-3-270m.Q4_K_M.gguf", "dialect": "json_object"}
    assert llm_record({"model": "google/gemma-3-27b-it", "dialect": "json_schema"})["model"] == "google/gemma-3-27b-it"
    assert llm_record({"model": "C:\\models\\x.gguf"})["model"] == "x.gguf"
    assert llm_record(None) == {"model": "unknown", "dialect": "unknown"}
    with pytest.raises(ValueError):
        llm_record({"model": "http://host/v1", "dialect": "json_schema"})


def test_card_front_matter_and_contents(tmp_path):
    folder = write_dataset(tmp_path).path
    card = (folder / "README.md").read_text()
    assert card.startswith("---\n")
    meta = yaml.safe_load(card[4 : card.index("\n---\n", 4)])
    assert meta["license"] == "mit"
    configs = {c["config_name"]: c for c in meta["configs"]}
    assert list(configs) == ["reduced40", "raw", "arrangements"]
    assert configs["reduced40"].get("default") is True
    for name in ("reduced40", "raw"):
        assert {f["split"]: f["path"] for f in configs[name]["data_files"]} == {
            "clean": f"scenarios/{name}/clean.parquet", "errors": f"scenarios/{name}/errors.parquet"}
    for c in configs.values():
        assert all((folder / f["path"]).is_file() for f in c["data_files"])
    stats = json.loads((folder / "stats.json").read_text())
    red = stats["by_variant"]["reduced40"]
    fidelity = stats["fidelity"]  # stats.json keeps each figure once: the UNPLACED shares are the report's
    config = fixture_config(tmp_path)
    for needle in [
        f"`{LLM['model']}`", f"`{LLM['dialect']}`", str(config.seed), config.config_hash(), COMPLEXITY_DOC,
        f"| Total scenarios | {red['scenarios']['total']} | 5784 |",
        f"| Scenarios (w/out errors) | {red['scenarios']['clean']} | 3792 |",
        f"| Scenarios (w/ errors) | {red['scenarios']['errors']} | 1992 |",
        f"| Overall GT-unplaced ratio (share of all objects) | {fidelity['overall']['gt_unplaced_ratio_all_objects']:.2f} | 0.17 |",
        f"| GT-unplaced ratio (pooled actionable objects, clean) | {red['gt_unplaced_ratio']:.2f} | – |",
        "## Profile fidelity", "![Profile fidelity: signatures per profile](fidelity.png)",
        f"| Arrangements total | {stats['by_variant']['raw']['arrangements']} | 900 |",
        f"| Lowreach | `lowreach` | {red['profiles']['lowreach']['clean']} | {fidelity['profiles']['lowreach']['reduced40']['unp_ratio_actionable']:.2f} | 400 | 0.25 |",
        "Arrangements that failed generation: 8 (in 2 environment(s))",
        "Environments with a single arrangement (no history, so no scenario): 1.",
        "Tiny CPU\n  models", "**Synthetic.**",
    ]:
        assert needle in card, needle
    layout = DatasetLayout(folder)
    for path in layout.data_files():
        for field in pq.read_schema(path):
            assert f"| `{field.name}` |" in card
    assert "undocumented" not in card


def test_card_template_is_a_package_resource():
    template = importlib.resources.files("apor").joinpath("templates", "dataset_card.md.j2")
    assert template.is_file()


def test_failed_write_leaves_the_previous_dataset_intact(tmp_path, monkeypatch):
    folder = write_dataset(tmp_path).path
    before = snapshot(folder)
    real, calls = export_module.write_parquet, []

    def failing(table, path):
        calls.append(path)
        if len(calls) == 6:
            raise OSError("disk full")
        real(table, path)

    monkeypatch.setattr(export_module, "write_parquet", failing)
    with pytest.raises(OSError, match="disk full"):
        write_dataset(tmp_path, world=build_world(seed=8))
    assert len(calls) == 6
    assert snapshot(folder) == before
    assert leftovers(folder.parent) == []


def test_failure_after_the_files_are_written_leaves_the_previous_dataset(tmp_path, monkeypatch):
    folder = write_dataset(tmp_path).path
    (folder / "logs").mkdir()
    (folder / "logs" / "run.log").write_text("timing\n")
    before = snapshot(folder)

    def broken(*args, **kwargs):
        raise RuntimeError("manifest failed")

    monkeypatch.setattr(export_module, "build_manifest", broken)
    with pytest.raises(RuntimeError):
        write_dataset(tmp_path, world=build_world(seed=8))
    assert snapshot(folder) == before
    assert leftovers(folder.parent) == []


def test_an_invalid_new_dataset_is_not_swapped_in(tmp_path):
    folder = write_dataset(tmp_path).path
    before = snapshot(folder)
    world = build_world()
    a = world.arrangements[0]
    world.failures.append(GenerationFailure(arrangement_id=a.arrangement_id, env_id=a.env_id, user_id=a.user_id,
                                            profile_id=a.profile_id, room=a.room, index=a.index, attempts=1, reasons=["x"]))
    with pytest.raises(AporError, match="present in arrangements/raw.parquet"):
        write_dataset(tmp_path, world=world)
    assert snapshot(folder) == before
    assert leftovers(folder.parent) == []


def test_a_new_export_replaces_the_old_folder_and_keeps_logs_and_reviews(tmp_path):
    folder = write_dataset(tmp_path).path
    (folder / "logs").mkdir()
    (folder / "logs" / "run.log").write_text("timing\n")
    (folder / "reviews").mkdir()
    (folder / "reviews" / "reviews.sqlite").write_bytes(b"someone's reviews")
    (folder / "reviews" / "export.parquet").write_bytes(b"not listed, not data")
    (folder / "scenarios" / "reduced30").mkdir()
    (folder / "scenarios" / "reduced30" / "clean.parquet").write_bytes(b"stale")
    old = snapshot(folder)
    write_dataset(tmp_path, world=build_world(seed=9))
    new = snapshot(folder)
    assert new["logs/run.log"] == old["logs/run.log"]
    assert new["reviews/reviews.sqlite"] == old["reviews/reviews.sqlite"]
    assert "scenarios/reduced30/clean.parquet" not in new
    assert new["arrangements/raw.parquet"] != old["arrangements/raw.parquet"]
    assert validate_dataset(folder) == []
    assert leftovers(folder.parent) == []


def test_stage_runners_reproduce_the_export_byte_for_byte(tmp_path):
    """On an exported dataset `reduce` rebuilds everything after generation (the reduced variant and
    the scenarios derived from the arrangements), so it repairs a damaged folder at once."""
    folder = write_dataset(tmp_path).path
    before = snapshot(folder)
    config = fixture_config(tmp_path)
    layout = DatasetLayout.from_config(config)
    layout.arrangements("reduced40").unlink()
    for variant in layout.variants:
        for split in ("clean", "errors"):
            layout.scenarios(variant, split).write_bytes(b"stale")
    counts = run_reduce(config)
    assert counts["arrangements"] == len(build_world().arrangements)
    assert counts["unplaced_kept"] < counts["unplaced_raw"]
    assert counts["dataset"].startswith("rewrote arrangements/reduced40.parquet, scenarios/raw/clean.parquet")
    assert snapshot(folder) == before
    assert validate_dataset(folder) == []
    counts = run_scenarios(config)
    assert counts["reduced40_clean"] == json.loads((folder / "stats.json").read_text())["by_variant"]["reduced40"]["scenarios"]["clean"]
    assert counts["dataset"] == "unchanged"
    assert run_reduce(config)["dataset"] == "unchanged"
    assert snapshot(folder) == before
    assert leftovers(folder.parent) == [".fixture.lock"]  # the lock file stays (locking.py)


def test_stage_runners_need_the_previous_stage(tmp_path):
    config = fixture_config(tmp_path)
    with pytest.raises(AporError, match="raw.parquet not found"):
        run_reduce(config)
    write_dataset(tmp_path)
    DatasetLayout.from_config(config).arrangements("reduced40").unlink()
    with pytest.raises(AporError, match="apor reduce"):
        run_scenarios(config)


def test_reduce_at_another_ratio_gives_the_dataset_a_run_at_that_ratio_gives(tmp_path):
    """The reduced variant, its scenarios, card and manifest all change together; the old
    variant's files go; byte for byte what the export writes with that config."""
    expected = snapshot(write_dataset(tmp_path / "expected", abstention_ratio=0.5).path)
    write_dataset(tmp_path)
    counts = run_reduce(fixture_config(tmp_path, abstention_ratio=0.5))
    assert "arrangements/reduced50.parquet" in counts["dataset"] and counts["dataset"].startswith("rewrote ")
    assert snapshot(tmp_path / "datasets/fixture") == expected
    assert validate_dataset(tmp_path / "datasets/fixture") == []


def test_scenarios_at_another_ratio_than_the_datasets_is_refused(tmp_path):
    folder = write_dataset(tmp_path).path
    before = snapshot(folder)
    with pytest.raises(AporError, match="holds the reduced40 variant.*apor reduce"):
        run_scenarios(fixture_config(tmp_path, abstention_ratio=0.5))
    assert snapshot(folder) == before


@pytest.fixture
def without_matplotlib(monkeypatch):
    """As if the `report` extra were not installed: `import matplotlib` raises ImportError."""
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)


def test_without_matplotlib_the_export_writes_no_chart_and_nothing_names_one(tmp_path, without_matplotlib):
    folder = write_dataset(tmp_path).path
    assert snapshot(folder).keys() == EXPECTED_FILES - {"fidelity.png"}
    assert "fidelity.png" not in json.loads((folder / "manifest.json").read_text())["files"]
    assert "fidelity.png" not in (folder / "README.md").read_text()
    assert validate_dataset(folder) == []


def test_a_chart_left_from_an_export_with_matplotlib_goes_when_a_stage_refreshes_without_it(tmp_path, monkeypatch):
    """The old chart draws the old stats: a card refreshed without matplotlib must not show it."""
    folder = write_dataset(tmp_path).path
    assert (folder / "fidelity.png").exists()
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    run_reduce(fixture_config(tmp_path))
    assert not (folder / "fidelity.png").exists()
    assert "fidelity.png" not in json.loads((folder / "manifest.json").read_text())["files"]
    assert "fidelity.png" not in (folder / "README.md").read_text()
