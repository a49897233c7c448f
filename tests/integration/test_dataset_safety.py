"""What a dataset name and a run may touch (issue 8, items 1, 2, 15, 18): a name never points the
export at anything but its own folder, the export replaces only an APOR dataset, one run holds a
dataset at a time, and the validator requires every file of the layout and nothing else."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support.dataset_fixtures import write_dataset

from apor.checks.dataset import validate_dataset
from apor.config import MAX_NAME_LENGTH, load_config
from apor.errors import InputError, OutputError
from apor.locking import dataset_lock, lock_path
from support.fault_server import FaultConfig, FaultServer
from support.project_copy import copy_project
from integration.test_pipeline import with_fast_retries


def _config_named(project: Path, name: str) -> Path:
    mini = project / "configs/mini.yaml"
    mini.write_text(re.sub(r"(?m)^name: .*$", lambda _: f"name: {json.dumps(name)}", mini.read_text()))
    return mini


def _apor(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, timeout=300,
                          env=env)


# ---------------------------------------------------------------- item 1: the name


@pytest.mark.parametrize("name", [".", "..", ".cache", ".hidden", "a/b", "../elsewhere", "-rf", "", "x" * (MAX_NAME_LENGTH + 1)])
def test_a_name_that_is_not_a_plain_folder_name_is_refused(tmp_path, name):
    project = copy_project(tmp_path)
    with pytest.raises(InputError) as err:
        load_config(_config_named(project, name))
    assert err.value.field == "name" and "mini.yaml" in str(err.value.path)


def test_names_that_are_plain_folder_names_pass(tmp_path):
    project = copy_project(tmp_path)
    for name in ("apor", "apor-mini", "APOR_2.1", "x" * MAX_NAME_LENGTH):
        assert load_config(_config_named(project, name)).name == name


def test_run_named_dot_leaves_the_datasets_folder_and_cache_alone(tmp_path, closed_port_url):
    project = copy_project(tmp_path)
    datasets = project / "datasets"
    (datasets / ".cache").mkdir(parents=True)
    (datasets / ".cache/responses.sqlite").write_bytes(b"cache")
    (datasets / "notes.txt").write_text("mine")
    before = sorted(p.relative_to(datasets).as_posix() for p in datasets.rglob("*"))
    for name in (".", ".cache", ".."):
        run = _apor("run", "--config", str(_config_named(copy_project(tmp_path / name.replace(".", "d")), name)),
                    "--no-progress")
        assert run.returncode == 2 and "field 'name'" in run.stderr and "Traceback" not in run.stderr, run.stderr
    run = _apor("run", "--config", str(_config_named(project, ".")), "--no-progress",
                env=dict(os.environ, APOR_LLM_URL=closed_port_url, APOR_LLM_MODEL="m"))
    assert run.returncode == 2, run.stderr
    assert sorted(p.relative_to(datasets).as_posix() for p in datasets.rglob("*")) == before
    assert (datasets / ".cache/responses.sqlite").read_bytes() == b"cache"


def test_a_cache_inside_the_dataset_folder_is_refused(tmp_path):
    project = copy_project(tmp_path)
    mini = project / "configs/mini.yaml"
    mini.write_text(mini.read_text() + "paths:\n  cache: datasets/apor-mini/responses.sqlite\n")
    with pytest.raises(InputError) as err:
        load_config(mini)
    assert err.value.field == "paths.cache"


def test_export_refuses_to_replace_a_folder_without_manifest(tmp_path):
    foreign = tmp_path / "datasets" / "fixture"
    foreign.mkdir(parents=True)
    (foreign / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputError, match="not an APOR dataset"):
        write_dataset(tmp_path)
    assert (foreign / "thesis.tex").read_text() == "years of work"
    assert sorted(p.name for p in foreign.parent.iterdir()) == ["fixture"]  # no half-built sibling left


def test_export_refuses_a_symlinked_dataset_folder(tmp_path):
    real = write_dataset(tmp_path / "real").path
    link = tmp_path / "datasets" / "fixture"
    link.parent.mkdir(parents=True)
    link.symlink_to(real)
    with pytest.raises(OutputError):
        write_dataset(tmp_path)
    assert validate_dataset(real) == []


def test_export_replaces_an_apor_dataset(tmp_path):
    first = write_dataset(tmp_path).path
    (first / "stray.txt").write_text("x")  # inside a dataset: the dataset's to replace
    assert write_dataset(tmp_path).path == first
    assert not (first / "stray.txt").exists()


def test_apor_run_into_a_foreign_folder_stops_before_generation(tmp_path, closed_port_url):
    """Refused before any request: against a closed port the endpoint error would come first otherwise."""
    project = copy_project(tmp_path)
    foreign = project / "datasets/apor-mini"
    foreign.mkdir(parents=True)
    (foreign / "keep.txt").write_text("mine")
    run = _apor("run", "--config", str(project / "configs/mini.yaml"), "--no-progress",
                env=dict(os.environ, APOR_LLM_URL=closed_port_url, APOR_LLM_MODEL="m"))
    assert run.returncode == 2 and "not an APOR dataset" in run.stderr, run.stderr
    assert (foreign / "keep.txt").read_text() == "mine"


def test_apor_run_replaces_the_folder_the_stage_commands_left(tmp_path):
    """`apor catalogs`, `environments` and `generate` write no manifest; every entry they leave is
    a path of the dataset layout, so `apor run` may replace their folder."""
    project = copy_project(tmp_path)
    with_fast_retries(project, dialect="json_schema")
    mini = str(project / "configs/mini.yaml")
    dataset = project / "datasets/apor-mini"
    with FaultServer(FaultConfig()) as server:
        env = dict(os.environ, APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
        for stage in ("catalogs", "environments", "generate"):
            assert _apor(stage, "--config", mini, env=env).returncode == 0
        assert not (dataset / "manifest.json").exists() and (dataset / "arrangements/raw.parquet").exists()
        run = _apor("run", "--config", mini, "--no-progress", env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    assert validate_dataset(dataset) == []


@pytest.mark.parametrize("foreign", ["notes.txt", "catalog/notes.txt", "scenarios/raw/clean.csv", "empty_folder/"])
def test_a_stage_folder_holding_anything_outside_the_layout_is_refused(tmp_path, closed_port_url, foreign):
    project = copy_project(tmp_path)
    mini = str(project / "configs/mini.yaml")
    assert _apor("catalogs", "--config", mini).returncode == 0
    dataset = project / "datasets/apor-mini"
    entry = dataset / foreign
    entry.parent.mkdir(parents=True, exist_ok=True)
    if foreign.endswith("/"):
        entry.mkdir()
    else:
        entry.write_text("mine")
    before = sorted(p.relative_to(dataset).as_posix() for p in dataset.rglob("*"))
    run = _apor("run", "--config", mini, "--no-progress",
                env=dict(os.environ, APOR_LLM_URL=closed_port_url, APOR_LLM_MODEL="m"))
    assert run.returncode == 2 and "not an APOR dataset" in run.stderr, run.stderr
    assert foreign.rstrip("/") in run.stderr, run.stderr
    assert sorted(p.relative_to(dataset).as_posix() for p in dataset.rglob("*")) == before
    if not foreign.endswith("/"):
        assert entry.read_text() == "mine"


def test_a_symlink_inside_a_stage_folder_is_refused(tmp_path, closed_port_url):
    project = copy_project(tmp_path)
    mini = str(project / "configs/mini.yaml")
    assert _apor("catalogs", "--config", mini).returncode == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("mine")
    (project / "datasets/apor-mini/profiles.parquet").symlink_to(elsewhere / "keep.txt")
    run = _apor("run", "--config", mini, "--no-progress",
                env=dict(os.environ, APOR_LLM_URL=closed_port_url, APOR_LLM_MODEL="m"))
    assert run.returncode == 2 and "not an APOR dataset" in run.stderr, run.stderr
    assert (elsewhere / "keep.txt").read_text() == "mine"


# ---------------------------------------------------------------- item 2: the lock and the layout


def test_a_held_lock_refuses_a_second_holder_with_the_pid(tmp_path):
    dataset = tmp_path / "datasets" / "apor-mini"
    with dataset_lock(dataset):
        probe = subprocess.run(
            [sys.executable, "-c", "from apor.locking import dataset_lock; import sys\n"
             "with dataset_lock(sys.argv[1]): pass", str(dataset)],
            capture_output=True, text=True, timeout=60,
        )
        assert probe.returncode != 0
        assert f"pid {os.getpid()}" in probe.stderr and "in use" in probe.stderr
    with dataset_lock(dataset):  # released at the end of the block
        pass
    assert lock_path(dataset) == tmp_path / "datasets" / ".apor-mini.lock"


def test_the_lock_goes_with_a_killed_holder(tmp_path):
    dataset = tmp_path / "datasets" / "apor-mini"
    holder = subprocess.Popen(
        [sys.executable, "-c", "from apor.locking import dataset_lock; import sys\n"
         "with dataset_lock(sys.argv[1]):\n print('held', flush=True); sys.stdin.read()", str(dataset)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(OutputError):
        with dataset_lock(dataset):
            pass
    holder.kill()
    holder.wait()
    with dataset_lock(dataset):
        pass


def test_a_deleted_catalog_is_a_missing_file_even_after_reduce(tmp_path):
    """`rm -r datasets/apor-mini/catalog; apor reduce; apor validate` must fail; the reduce refuses to
    swap in a dataset that does not validate (exit 1, nothing changed), it never says "done"."""
    config = tmp_path / "configs" / "fixture.yaml"
    config.parent.mkdir()
    dataset = write_dataset(tmp_path).path
    from support.dataset_fixtures import fixture_config

    fixture = fixture_config(tmp_path)
    config.write_text(json.dumps(fixture.model_dump(mode="json", exclude={"root", "paths"})))
    shutil.rmtree(dataset / "catalog")
    before = sorted(p.relative_to(dataset).as_posix() for p in dataset.rglob("*"))
    run = _apor("reduce", "--config", str(config))
    assert run.returncode == 1 and "left unchanged" in run.stderr and "catalog/objects.parquet" in run.stderr, run.stderr
    assert sorted(p.relative_to(dataset).as_posix() for p in dataset.rglob("*")) == before
    check = _apor("validate", str(dataset))
    assert check.returncode != 0
    assert "catalog/objects.parquet" in check.stdout and "missing" in check.stdout


# ---------------------------------------------------------------- item 18: the manifest names what is there


def test_an_edited_manifest_name_is_flagged(tmp_path):
    dataset = write_dataset(tmp_path).path
    manifest = json.loads((dataset / "manifest.json").read_text())
    manifest["name"] = "somebody-else"
    (dataset / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    assert any(v.file == "manifest.json" and v.row == "name" for v in validate_dataset(dataset))


@pytest.mark.parametrize("rel", ["notes.txt", "scenarios/raw/extra.json", ".DS_Store", "catalog/.objects.parquet.x1.tmp"])
def test_a_file_the_manifest_does_not_list_is_flagged(tmp_path, rel):
    dataset = write_dataset(tmp_path).path
    (dataset / rel).write_text("?")
    violations = validate_dataset(dataset)
    assert any(v.row == rel and "not listed" in v.message for v in violations), violations


def test_run_logs_and_reviews_are_not_data(tmp_path):
    dataset = write_dataset(tmp_path).path
    (dataset / "logs").mkdir()
    (dataset / "logs/generation.parquet").write_bytes(b"timing")
    (dataset / "reviews").mkdir()
    (dataset / "reviews/reviews.sqlite").write_bytes(b"reviews")
    assert validate_dataset(dataset) == []


def test_a_row_that_is_not_a_record_is_one_error_naming_file_row_and_field(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from apor.dataset import read_records
    from apor.models import Environment

    path = tmp_path / "environments.parquet"
    pq.write_table(pa.Table.from_pylist([{"env_id": "e1", "room": 7}]), path)
    with pytest.raises(InputError) as err:
        read_records(path, Environment)
    assert str(path) in str(err.value) and "row 0" in str(err.value)
