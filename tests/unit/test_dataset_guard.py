"""dataset.refuse_output_in_dataset: the one check every output flag goes through (issue 17, item 3)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from apor.dataset import enclosing_dataset, is_dataset_folder, refuse_output_in_dataset
from apor.errors import OutputError
from support.dataset_fixtures import write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("guard")).path


def test_an_exported_dataset_and_everything_inside_it_is_refused(dataset: Path) -> None:
    for path in (dataset, dataset / "manifest.json", dataset / "reviews" / "reviews.sqlite",
                 dataset / "profiles.parquet", dataset / "new" / "deeper" / "out.parquet"):
        with pytest.raises(OutputError, match=r"--out .* is inside the dataset"):
            refuse_output_in_dataset(path, "--out")
    assert enclosing_dataset(dataset / "scenarios" / "raw") == dataset.resolve()


def test_a_folder_the_stage_commands_left_counts_as_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "staged" / "catalog").mkdir(parents=True)
    assert is_dataset_folder(tmp_path / "staged")
    with pytest.raises(OutputError):
        refuse_output_in_dataset(tmp_path / "staged" / "x.parquet", "--out")


def test_a_symlink_into_a_dataset_is_refused(dataset: Path, tmp_path: Path) -> None:
    link = tmp_path / "innocent"
    os.symlink(dataset / "reviews", link, target_is_directory=True)
    with pytest.raises(OutputError, match="inside the dataset"):
        refuse_output_in_dataset(link / "reviews.sqlite", "--out")


def test_paths_beside_a_dataset_are_allowed(dataset: Path, tmp_path: Path) -> None:
    for path in (dataset.parent / f"{dataset.name}.eval", dataset.parent / "reviews.parquet", tmp_path / "out"):
        refuse_output_in_dataset(path, "--out")
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "manifest.json").write_text('{"config": {}, "files": {}}', encoding="utf-8")
    assert not is_dataset_folder(tmp_path / "plain")  # an eval folder's manifest names no variants
