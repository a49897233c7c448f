"""The dataset card as the Hub reads it: metadata that huggingface_hub's DatasetCardData
round-trips, every config loadable with `datasets.load_dataset(folder, config)` offline, the
license and a `card_metadata` overlay from the run config, owned keys refused."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from support.dataset_fixtures import write_dataset
from huggingface_hub import DatasetCard, DatasetCardData

from apor.card import split_card
from apor.checks.dataset import validate_dataset
from apor.config import OWNED_CARD_KEYS, load_config
from apor.errors import InputError
from apor.paper import PAPER_BIBTEX


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("hub")).path


def front_matter(folder: Path) -> dict:
    return yaml.safe_load(split_card((folder / "README.md").read_text(encoding="utf-8"))[0])


def test_card_metadata_round_trips_through_dataset_card_data(folder):
    meta = front_matter(folder)
    card = DatasetCard.load(folder / "README.md")
    assert card.data.to_dict() == meta == DatasetCardData(**meta).to_dict()
    assert meta["task_categories"] == ["robotics"]
    assert meta["annotations_creators"] == meta["language_creators"] == ["machine-generated"]
    assert meta["multilinguality"] == ["monolingual"] and meta["source_datasets"] == ["original"]
    assert meta["license"] == "mit" and "license_link" not in meta
    assert meta["pretty_name"] == "APOR (fixture)" and meta["size_categories"] == ["n<1K"]
    assert PAPER_BIBTEX in card.text and "@misc{" in card.text


def test_every_config_loads_offline(folder, monkeypatch, tmp_path):
    from datasets import load_dataset

    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf_home"))
    configs = front_matter(folder)["configs"]
    assert [c["config_name"] for c in configs] == ["reduced40", "raw", "arrangements"]
    for config in configs:
        loaded = load_dataset(str(folder), config["config_name"], cache_dir=str(tmp_path / "cache"))
        assert sorted(loaded) == sorted(f["split"] for f in config["data_files"])
        assert all(split.num_rows > 0 for split in loaded.values())


def test_license_and_overlay_from_the_config(tmp_path):
    overlay = {"pretty_name": "APOR benchmark", "task_ids": ["task-planning"], "tags": ["robotics", "benchmark"]}
    folder = write_dataset(
        tmp_path, license="other", license_name="apor-research", license_link="https://example.org/apor-license",
        card_metadata=overlay,
    ).path
    meta = front_matter(folder)
    assert {k: meta[k] for k in overlay} == overlay
    assert (meta["license"], meta["license_name"], meta["license_link"]) == (
        "other", "apor-research", "https://example.org/apor-license"
    )
    assert list(meta)[-1] == "configs"
    assert "# APOR benchmark" in (folder / "README.md").read_text()
    assert DatasetCardData(**meta).to_dict() == meta
    assert validate_dataset(folder) == []


def _config_with(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "configs" / "run.yaml"
    path.parent.mkdir(exist_ok=True)
    path.write_text("name: run\n" + extra, encoding="utf-8")
    return path


@pytest.mark.parametrize("key", OWNED_CARD_KEYS)
def test_an_overlay_of_an_owned_key_is_refused_naming_it(tmp_path, key):
    with pytest.raises(InputError) as info:
        load_config(_config_with(tmp_path, f"card_metadata:\n  {key}: x\n"))
    message = str(info.value)
    assert "run.yaml" in message and "card_metadata" in message and f"'{key}' is owned by the pipeline" in message


def test_license_settings_are_checked_and_stay_out_of_the_hash(tmp_path):
    with pytest.raises(InputError, match="license_name and license_link"):
        load_config(_config_with(tmp_path, "license: other\n"))
    with pytest.raises(InputError, match="not a license id"):
        load_config(_config_with(tmp_path, "license: MIT License\n"))
    plain = load_config(_config_with(tmp_path, ""))
    published = load_config(_config_with(tmp_path, "license: cc-by-4.0\ncard_metadata:\n  task_ids: [task-planning]\n"))
    assert published.config_hash() == plain.config_hash()  # how it is published is not what it holds
