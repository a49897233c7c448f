"""The one set of readers (apor.dataset), the vocabulary's rules (apor.schema) and the one canonical
hash (apor.io), on a real exported dataset: every caller takes them from there (issue 20, item 1)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from apor.checks.arrangement import arrangement_problems
from apor.checks.dataset import Violation, validate_dataset
from apor.dataset import (
    DatasetLayout,
    check_scenario_table,
    read_records,
    read_scenario_tables,
    read_table,
    scenario_records,
    schema_diff,
)
from apor.errors import InputError
from apor.io import arrow_schema, canonical_hash
from apor.models import UNPLACED, Arrangement, Environment, Scenario
from apor.schema import CLEAN_MODES, ERROR_MODES, MODES, SPLITS, feasible_modes, profile_id_column, split_of
from apor.stages.scenarios import build_scenarios
from support.dataset_fixtures import fixture_config


@pytest.fixture(scope="module")
def dataset(synthetic_dataset: Path) -> Path:
    return synthetic_dataset


def test_scenario_records_name_the_row_and_field_of_a_bad_row(dataset: Path, tmp_path: Path):
    layout = DatasetLayout.discover(dataset)
    rows = read_table(layout.scenarios(layout.reduced_variant, "clean")).to_pylist()
    rows[3]["room"] = "garage"
    path = tmp_path / "clean.parquet"
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(Scenario)), path)
    with pytest.raises(InputError) as caught:
        [s for i, t in enumerate(read_scenario_tables(path, batch_rows=2)) for s in scenario_records(t, path, range(2 * i, 2 * i + 2))]
    assert (caught.value.field, caught.value.message.split(":")[0]) == ("room", "row 3")


def test_read_table_names_a_required_column_the_file_lacks(dataset: Path):
    layout = DatasetLayout.discover(dataset)
    with pytest.raises(InputError) as caught:
        read_table(layout.users, ["user_id", "room"], required=["user_id", "room"])
    assert (caught.value.path, caught.value.field) == (layout.users, "room")
    assert "column missing" in caught.value.message


def test_schema_diff_says_what_differs_once():
    want = pa.schema([("a", pa.string()), ("b", pa.int64())])
    assert schema_diff(want, want) is None
    have = pa.schema([("b", pa.string()), ("c", pa.int64())])
    assert schema_diff(have, want) == "schema differs from the contract: missing ['a'], extra ['c'], retyped ['b']"


def test_every_mode_has_one_split():
    assert [split_of(m) for m in MODES] == ["clean"] * len(CLEAN_MODES) + ["errors"] * len(ERROR_MODES)
    assert split_of("placed20_correct") is None


def test_the_stage_builds_exactly_the_feasible_modes_of_every_target(dataset: Path):
    """schema.feasible_modes is the rule the stage builds by and the validator checks by."""
    layout = DatasetLayout.discover(dataset)
    envs = {e.env_id: e for e in read_records(layout.environments, Environment)}
    for variant in layout.variants:
        built: dict[str, set[str]] = {}
        for split in SPLITS:
            for s in read_records(layout.scenarios(variant, split), Scenario):
                assert split_of(s.mode) == split
                built.setdefault(s.target_arrangement_id, set()).add(s.mode)
        arrangements = read_table(layout.arrangements(variant)).to_pylist()
        per_env: dict[str, int] = {}
        for a in arrangements:
            per_env[a["env_id"]] = per_env.get(a["env_id"], 0) + 1
        checked = 0
        for a in arrangements:
            if per_env[a["env_id"]] < 2:
                continue
            n_placed = sum(p["surface_id"] != UNPLACED for p in a["placements"])
            modes = feasible_modes(len(a["placements"]), n_placed, len(envs[a["env_id"]].surface_ids))
            assert built.get(a["arrangement_id"], set()) == set(modes), a["arrangement_id"]
            checked += 1
        assert checked > 10


def test_the_profile_id_column_is_found_by_one_rule(dataset: Path):
    layout = DatasetLayout.discover(dataset)
    assert profile_id_column(read_table(layout.profiles).column_names) == "id"
    assert profile_id_column(["profile_id", "name"]) == "profile_id"
    assert profile_id_column(["name"]) is None


def test_the_config_hash_is_the_one_canonical_hash(dataset: Path, tmp_path: Path):
    manifest = json.loads((dataset / "manifest.json").read_text())
    config = fixture_config(tmp_path)
    assert config.config_hash() == canonical_hash(json.loads(config.canonical_json()))
    assert manifest["config_hash"] == canonical_hash(manifest["config"])
    assert validate_dataset(dataset) == []


def test_the_stage_and_the_validator_refuse_an_arrangement_by_one_rule(dataset: Path, tmp_path: Path):
    """A placement on a surface its environment lacks: the scenario stage refuses it with the
    words the validator reports it with (checks.arrangement.arrangement_problems)."""
    copy = tmp_path / "dataset"
    shutil.copytree(dataset, copy)
    layout = DatasetLayout.discover(copy)
    path = layout.arrangements("raw")
    table = read_table(path)
    rows = table.to_pylist()
    rows[0]["placements"][0]["surface_id"] = "nowhere_a.top"
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), path)

    arrangements = read_records(path, Arrangement)
    envs = {e.env_id: e for e in read_records(layout.environments, Environment)}
    problems = list(arrangement_problems(arrangements, envs))
    aid, problem = problems[0]
    assert len(problems) == 1 and problem == f"{rows[0]['placements'][0]['instance_id']} is on nowhere_a.top, which is not in {rows[0]['env_id']}"
    with pytest.raises(ValueError) as caught:
        build_scenarios(arrangements, list(envs.values()), "raw", 1)
    assert str(caught.value) == f"arrangement {aid}: {problem}"
    assert Violation("arrangements/raw.parquet", aid, problem) in validate_dataset(copy)


def test_read_batches_names_the_file_and_column_before_any_batch(tmp_path):
    from apor.dataset import read_batches

    good = tmp_path / "ok.parquet"
    pq.write_table(pa.table({"a": [1, 2, 3], "b": [4, 5, 6]}), good)
    assert [t.num_rows for t in read_batches(good, ["a"], 2)] == [2, 1]
    with pytest.raises(InputError) as caught:
        read_batches(good, ["a", "x", "y"], 2)  # at the call, before any batch is asked for
    assert caught.value.field == "x" and "(and 1 more)" in caught.value.message
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"PAR1 not parquet")
    with pytest.raises(InputError, match="not a readable Parquet file") as caught:
        read_batches(bad, ["a"], 2)
    assert caught.value.path == bad


def test_check_scenario_table_names_the_row_of_a_null_nested_anywhere(dataset: Path, tmp_path: Path):
    """A null deep in the history, in a struct field of the goal, or a room out of range: the first
    bad row is named with the file; a good table passes."""
    layout = DatasetLayout.discover(dataset)
    table = next(read_scenario_tables(layout.scenarios(layout.reduced_variant, "clean")))
    path = tmp_path / "clean.parquet"
    check_scenario_table(table, path)

    def changed(name: str, row: int, edit) -> pa.Table:
        values = table[name].to_pylist()
        values[row] = edit(values[row])
        return table.set_column(table.schema.get_field_index(name), table.schema.field(name),
                                pa.array(values, table.schema.field(name).type))

    def null_object(history):
        history[0][0]["object_id"] = None
        return history

    def null_surface(goal):
        goal[0]["surface_id"] = None
        return goal

    for bad, message in ((changed("history", 2, null_object), "row 12: history holds a null"),
                         (changed("goal", 3, null_surface), "row 13: goal holds a null"),
                         (changed("room", 1, lambda _: "garage"), "row 11: room 'garage' is not one of")):
        with pytest.raises(InputError) as caught:
            check_scenario_table(bad, path, range(10, 10 + bad.num_rows))
        assert caught.value.path == path and caught.value.message.startswith(message)
