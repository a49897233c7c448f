"""outputs.refuse_unsafe_output: the one check every output flag goes through (issue 17 item 3,
issue 26 item 1): never in a dataset, never on the response cache or another SQLite database,
never on an input of the same command."""

from __future__ import annotations

import os
import re
import sqlite3
from pathlib import Path

import pytest

from apor.dataset import enclosing_dataset, is_dataset_folder
from apor.errors import OutputError
from apor.outputs import default_cache, refuse_unsafe_output, sqlite_database_at
from support.dataset_fixtures import write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("guard")).path


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    """Where the run preset puts its response cache; not created."""
    return tmp_path / "cache" / "responses.sqlite"


def sqlite_file(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE t (x)")
    return path


def test_an_exported_dataset_and_everything_inside_it_is_refused(dataset: Path, cache: Path) -> None:
    for path in (dataset, dataset / "manifest.json", dataset / "reviews" / "reviews.sqlite",
                 dataset / "profiles.parquet", dataset / "new" / "deeper" / "out.parquet"):
        with pytest.raises(OutputError, match=r"--out .* is inside the dataset"):
            refuse_unsafe_output(path, "--out", cache=cache)
    assert enclosing_dataset(dataset / "scenarios" / "raw") == dataset.resolve()


def test_a_folder_the_stage_commands_left_counts_as_a_dataset(tmp_path: Path, cache: Path) -> None:
    (tmp_path / "staged" / "catalog").mkdir(parents=True)
    assert is_dataset_folder(tmp_path / "staged")
    with pytest.raises(OutputError):
        refuse_unsafe_output(tmp_path / "staged" / "x.parquet", "--out", cache=cache)


def test_a_symlink_into_a_dataset_is_refused(dataset: Path, tmp_path: Path, cache: Path) -> None:
    link = tmp_path / "innocent"
    os.symlink(dataset / "reviews", link, target_is_directory=True)
    with pytest.raises(OutputError, match="inside the dataset"):
        refuse_unsafe_output(link / "reviews.sqlite", "--out", cache=cache)


def test_paths_beside_a_dataset_are_allowed(dataset: Path, tmp_path: Path, cache: Path) -> None:
    for path in (dataset.parent / f"{dataset.name}.eval", dataset.parent / "reviews.parquet", tmp_path / "out"):
        refuse_unsafe_output(path, "--out", cache=cache)
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "manifest.json").write_text('{"config": {}, "files": {}}', encoding="utf-8")
    assert not is_dataset_folder(tmp_path / "plain")  # an eval folder's manifest names no variants


@pytest.mark.parametrize("suffix", ["", "-wal", "-shm"])
def test_the_response_cache_and_its_companions_are_refused_before_they_exist(cache: Path, suffix: str) -> None:
    target = cache.with_name(cache.name + suffix)
    what = f"the {suffix} file of the run preset's response cache" if suffix else "the run preset's response cache"
    with pytest.raises(OutputError, match=re.escape(f"--json {target} would replace {what} ({cache}); the next run")):
        refuse_unsafe_output(target, "--json", cache=cache)


def test_a_link_to_the_cache_is_the_cache(cache: Path, tmp_path: Path) -> None:
    sqlite_file(cache)
    cache.with_name(cache.name + "-wal").write_bytes(b"wal")
    os.link(cache.with_name(cache.name + "-wal"), tmp_path / "hard")  # a name SQLite knows nothing of
    os.symlink(cache.parent, tmp_path / "soft", target_is_directory=True)
    for path in (tmp_path / "hard", tmp_path / "soft" / "responses.sqlite-shm"):
        with pytest.raises(OutputError, match="would replace the .*run preset's response cache"):
            refuse_unsafe_output(path, "--out", cache=cache)


def test_any_sqlite_database_and_its_companions_are_refused(tmp_path: Path, cache: Path) -> None:
    copied = sqlite_file(tmp_path / "old" / "store.db")
    assert sqlite_database_at(copied) == copied
    with pytest.raises(OutputError, match=r"is an SQLite database \(a review store or a response cache"):
        refuse_unsafe_output(copied, "--out", cache=cache)
    with pytest.raises(OutputError, match=rf"is the -wal file of the SQLite database {copied}"):
        refuse_unsafe_output(tmp_path / "old" / "store.db-wal", "--out", cache=cache)
    (tmp_path / "notes.db").write_text("SQLite is mentioned, but this is text")
    refuse_unsafe_output(tmp_path / "notes.db", "--out", cache=cache)
    refuse_unsafe_output(tmp_path / "notes.db-wal", "--out", cache=cache)


def test_an_input_of_the_command_is_refused_whatever_name_reaches_it(tmp_path: Path, cache: Path) -> None:
    predictions = tmp_path / "predictions.csv"
    predictions.write_text("scenario_id,instance_id,surface_id\n")
    os.link(predictions, tmp_path / "hard.csv")
    os.symlink(predictions, tmp_path / "soft.csv")
    for path in (predictions, tmp_path / "hard.csv", tmp_path / "soft.csv"):
        with pytest.raises(OutputError, match=rf"^--json {path} is PREDICTIONS {predictions}, which this command reads"):
            refuse_unsafe_output(path, "--json", cache=cache, reads={"PREDICTIONS": predictions, "--user-log": None})
    refuse_unsafe_output(tmp_path / "summary.json", "--json", cache=cache, reads={"PREDICTIONS": predictions})


def test_a_folder_replaced_whole_may_be_a_dataset_but_hold_no_input(dataset: Path, tmp_path: Path, cache: Path) -> None:
    refuse_unsafe_output(dataset, "--name", cache=cache, replaces_folder=True)
    with pytest.raises(OutputError, match="inside the dataset"):
        refuse_unsafe_output(dataset / "nested", "--name", cache=cache, replaces_folder=True)
    users = dataset / "users"
    with pytest.raises(OutputError, match=rf"^--name {dataset} holds USERS_DIR {users}, which this command reads"):
        refuse_unsafe_output(dataset, "--name", cache=cache, replaces_folder=True, reads={"USERS_DIR": users})
    with pytest.raises(OutputError, match="would replace the .*run preset's response cache"):
        refuse_unsafe_output(cache.parent, "--name", cache=cache, replaces_folder=True)


def test_without_a_preset_the_default_one_names_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "apor.yaml").write_text("name: mine\npaths:\n  cache: elsewhere/answers.sqlite\n")
    assert default_cache("--json") == tmp_path / "elsewhere" / "answers.sqlite"
    with pytest.raises(OutputError, match="would replace the .*run preset's response cache"):
        refuse_unsafe_output(Path("elsewhere/answers.sqlite-wal"), "--json")
    (tmp_path / "configs" / "apor.yaml").write_text("name: [not, a, name]\n")
    with pytest.raises(OutputError, match=r"^--json: the run preset naming the response cache .* cannot be read \(.*apor.yaml: field 'name'"):
        refuse_unsafe_output(tmp_path / "out.json", "--json")


def test_a_symbolic_link_loop_is_one_refusal(tmp_path: Path, cache: Path) -> None:
    os.symlink(tmp_path / "loop", tmp_path / "loop")
    with pytest.raises(OutputError, match=r"^--json .*loop is a symbolic link that leads back to itself"):
        refuse_unsafe_output(tmp_path / "loop", "--json", cache=cache)
    refuse_unsafe_output(tmp_path / "out.json", "--json", cache=cache, reads={"PREDICTIONS": tmp_path / "loop"})
