"""A downstream group reads the files with no project code (pandas, pyarrow, DuckDB, Hugging Face
`datasets`, by file or by the card's configs), or with `apor.load`."""

from __future__ import annotations

import json
from pathlib import Path

import duckdb
import pandas as pd
import pyarrow.parquet as pq
import pytest
from support.dataset_fixtures import write_dataset

import apor
from apor.models import UNPLACED


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("loader")).path


@pytest.fixture(scope="module")
def stats(folder) -> dict:
    return json.loads((folder / "stats.json").read_text())


def test_pandas(folder, stats):
    df = pd.read_parquet(folder / "scenarios/reduced40/clean.parquet")
    assert len(df) == stats["by_variant"]["reduced40"]["scenarios"]["clean"]
    row = df.iloc[0]
    assert row["surfaces"][-1] == UNPLACED
    assert {g["instance_id"] for g in row["goal"]} >= {a["instance_id"] for a in row["actionable"]}


def test_pyarrow(folder, stats):
    table = pq.read_table(folder / "scenarios/raw/errors.parquet")
    assert table.num_rows == stats["by_variant"]["raw"]["scenarios"]["errors"]
    assert set(table.column("mode").to_pylist()) <= {"placed5_err1", "placed10_err2", "placed15_err3"}


def test_duckdb(folder, stats):
    path = (folder / "scenarios/reduced40/clean.parquet").as_posix()
    counts = dict(duckdb.sql(f"SELECT mode, count(*) FROM '{path}' GROUP BY mode").fetchall())
    expected = {m: n for m, n in stats["by_variant"]["reduced40"]["modes"].items() if n and "err" not in m}
    assert counts == expected
    n_actionable = duckdb.sql(f"SELECT sum(len(actionable)) FROM '{path}'").fetchall()[0][0]
    assert n_actionable > 0


@pytest.fixture
def hf_offline(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf_home"))
    return tmp_path / "hf_cache"


def test_hf_datasets_by_file(folder, stats, hf_offline):
    from datasets import load_dataset

    files = {s: str(folder / f"scenarios/reduced40/{s}.parquet") for s in ("clean", "errors")}
    ds = load_dataset("parquet", data_files=files, cache_dir=str(hf_offline))
    assert ds["clean"].num_rows == stats["by_variant"]["reduced40"]["scenarios"]["clean"]
    assert ds["errors"].num_rows == stats["by_variant"]["reduced40"]["scenarios"]["errors"]
    assert set(ds["clean"][0]["goal"][0]) == {"instance_id", "object_id", "surface_id"}


def test_hf_datasets_by_card_configs(folder, stats, hf_offline):
    from datasets import load_dataset

    default = load_dataset(str(folder), cache_dir=str(hf_offline))  # the card's default config
    assert set(default) == {"clean", "errors"}
    assert default["clean"].num_rows == stats["by_variant"]["reduced40"]["scenarios"]["clean"]
    assert set(default["clean"]["variant"]) == {"reduced40"}
    raw = load_dataset(str(folder), "raw", cache_dir=str(hf_offline))
    assert set(raw["errors"]["variant"]) == {"raw"}
    arrangements = load_dataset(str(folder), "arrangements", cache_dir=str(hf_offline))
    assert arrangements["raw"].num_rows == arrangements["reduced40"].num_rows == stats["by_variant"]["raw"]["arrangements"]


def test_apor_load(folder, stats):
    clean = apor.load(folder)
    assert len(clean) == stats["by_variant"]["reduced40"]["scenarios"]["clean"]
    assert set(clean["variant"]) == {"reduced40"}
    errors = apor.load(folder, split="errors")
    assert (errors["n_errors"] > 0).all()
    raw = apor.load(str(folder), variant="raw", split="arrangements")
    assert len(raw) == stats["by_variant"]["raw"]["arrangements"]
    assert raw["n_unplaced"].sum() == stats["by_variant"]["raw"]["unplaced"]


def test_apor_load_refuses_unknown_variant_and_split(folder, tmp_path):
    with pytest.raises(ValueError, match="unknown variant"):
        apor.load(folder, variant="reduced30")
    with pytest.raises(ValueError, match="unknown split"):
        apor.load(folder, split="train")
    with pytest.raises(FileNotFoundError):
        apor.load(tmp_path)


def test_apor_load_finds_a_non_default_reduced_variant(tmp_path):
    folder = write_dataset(tmp_path, abstention_ratio=0.5).path
    assert (folder / "scenarios/reduced50/clean.parquet").is_file()
    assert len(apor.load(folder, variant="reduced50")) > 0
    # No variant given: the dataset's own reduced one (its manifest's), not the presets' reduced40.
    pd.testing.assert_frame_equal(apor.load(folder), apor.load(folder, variant="reduced50"))
    with pytest.raises(ValueError, match="reduced50"):
        apor.load(folder, variant="reduced40")  # the error names the one present


def test_an_empty_split_loads_everywhere(tmp_path, hf_offline):
    from datasets import load_dataset

    from apor.checks.dataset import validate_dataset
    from support.dataset_fixtures import build_world

    folder = write_dataset(tmp_path, world=build_world(max_objects=5)).path  # never more than 5 placed: no errors
    errors = folder / "scenarios/reduced40/errors.parquet"
    assert pq.read_metadata(errors).num_rows == 0
    assert validate_dataset(folder) == []
    assert len(pd.read_parquet(errors)) == 0 and len(apor.load(folder, split="errors")) == 0
    assert duckdb.sql(f"SELECT count(*) FROM '{errors.as_posix()}'").fetchall() == [(0,)]
    assert pq.read_schema(errors).names == pq.read_schema(folder / "scenarios/reduced40/clean.parquet").names
    # Hugging Face `datasets` cannot hold an empty split: the card's configs leave it out
    ds = load_dataset(str(folder), cache_dir=str(hf_offline))
    assert set(ds) == {"clean"} and ds["clean"].num_rows > 0
    assert "`scenarios/reduced40/errors.parquet`" in (folder / "README.md").read_text()


def test_layout_discovery_without_a_manifest(tmp_path):
    from apor.dataset import DatasetLayout

    folder = write_dataset(tmp_path, abstention_ratio=0.3).path
    assert DatasetLayout.discover(folder).reduced_variant == "reduced30"
    (folder / "manifest.json").unlink()
    layout = DatasetLayout.discover(folder)  # falls back to the one non-raw arrangements file
    assert layout.reduced_variant == "reduced30"
    assert layout.scenarios("raw", "clean") == folder / "scenarios" / "raw" / "clean.parquet"
    errors = folder / "scenarios" / "reduced30" / "errors.parquet"
    assert len(apor.load(folder, variant="reduced30", split="errors")) == pq.read_metadata(errors).num_rows > 0
    with pytest.raises(ValueError, match="unknown split"):
        layout.scenarios("raw", "train")
    with pytest.raises(ValueError, match="unknown variant"):
        layout.arrangements("reduced40")
