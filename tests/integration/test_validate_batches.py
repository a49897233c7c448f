"""The validator reads a dataset a batch at a time (apor.checks.scenarios, issue 21): what it finds
does not depend on where the batches fall, and a scenario file that fails mid-read is one
violation naming it while the rest of the dataset is still checked.

Each test corrupts a copy of a good dataset (real Parquet files, written with pyarrow); `apor
validate` runs as a subprocess where its exit code and output are the point."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from support.dataset_fixtures import write_dataset

from apor.checks import dataset as dataset_checks
from apor.checks import scenarios as scenario_checks
from apor.checks.dataset import Violation, validate_dataset
from apor.models import UNPLACED

RED_CLEAN = "scenarios/reduced40/clean.parquet"
RAW_ERRORS = "scenarios/raw/errors.parquet"
REDUCED_ARRANGEMENTS = "arrangements/reduced40.parquet"


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("good")).path


@pytest.fixture
def ds(good, tmp_path) -> Path:
    return Path(shutil.copytree(good, tmp_path / "fixture"))


def edit(folder: Path, rel: str, change) -> list[dict]:
    """Rewrite a file of `folder` with `change(rows)` applied (its manifest entry left stale)."""
    path = folder / rel
    rows = pq.read_table(path).to_pylist()
    change(rows)
    pq.write_table(pa.Table.from_pylist(rows, schema=pq.read_schema(path)), path)
    return rows


def found(violations: list[Violation], file: str, row: str, text: str) -> bool:
    return any(v.file == file and v.row == row and text in v.message for v in violations)


def test_the_violations_do_not_depend_on_the_batch_size(ds, monkeypatch):
    """Corruptions late in the files, a duplicate far from its first row and an invalid record
    are found with the same words, rows and order whether a file is one batch or many."""
    marks: dict[str, str] = {}

    def scenarios(rows: list[dict]) -> None:
        late = max(i for i, r in enumerate(rows) if r["history"] and r["history"][0])
        placement = rows[late]["history"][0][0]
        placement["surface_id"] = "UNPLACED" if placement["surface_id"] != UNPLACED else rows[late]["surfaces"][0]
        marks["history"] = rows[late]["scenario_id"]
        reordered = next(i for i in range(late - 1, 0, -1) if len(rows[i]["history_ids"]) >= 2)
        rows[reordered]["history_ids"].reverse()
        marks["order"] = rows[reordered]["scenario_id"]
        with_partial = next(i for i in range(len(rows) // 2, len(rows)) if rows[i]["partial"])
        rows[with_partial]["partial"].append(None)
        marks["null"] = rows[with_partial]["scenario_id"]
        rows.append(dict(rows[1]))  # the same id, one file-length away
        marks["duplicate"] = rows[1]["scenario_id"]

    def arrangements(rows: list[dict]) -> None:
        # late in the file, in an environment none of the edited scenarios is in
        i = next(i for i in range(len(rows) - 2, 0, -1) if rows[i]["env_id"] not in touched)
        marks["arrangement_row"] = f"row {i}"
        rows[i].update(arrangement_id="", index=-1)  # not a record, and no id to name it by

    touched = {r["env_id"] for r in edit(ds, RED_CLEAN, scenarios) if r["scenario_id"] in marks.values()}
    edit(ds, REDUCED_ARRANGEMENTS, arrangements)
    whole = validate_dataset(ds)
    monkeypatch.setattr(scenario_checks, "BATCH_ROWS", 3)
    monkeypatch.setattr(dataset_checks, "RECORD_BATCH_ROWS", 5)
    assert validate_dataset(ds) == whole
    assert found(whole, RED_CLEAN, marks["history"], "history placements differ from the history arrangements")
    assert found(whole, RED_CLEAN, marks["order"], "are not the other arrangements")
    assert found(whole, RED_CLEAN, marks["null"], "invalid row: partial holds a null")
    assert found(whole, RED_CLEAN, marks["duplicate"], "duplicate scenario_id in this variant")
    assert found(whole, REDUCED_ARRANGEMENTS, marks["arrangement_row"], "invalid row: index:")


def _zero_a_data_page(path: Path) -> None:
    """Overwrite the header of a column chunk's first data page: the footer still reads, the rows do not."""
    metadata = pq.read_metadata(path)
    start = metadata.row_group(0).column(metadata.num_columns // 2).data_page_offset
    data = bytearray(path.read_bytes())
    data[start:start + 64] = bytes(64)
    path.write_bytes(bytes(data))


def test_a_scenario_file_that_cannot_be_decoded_is_one_violation_and_the_rest_is_checked(ds):
    """A page that cannot be decoded (the footer intact) is a violation naming the file, not an
    abort: `apor validate` exits 1 listing it, with no traceback, and still names a fault in
    another file; the unreadable file's scenarios are not reported missing."""
    _zero_a_data_page(ds / RAW_ERRORS)
    rows = edit(ds, RED_CLEAN, lambda rows: rows[0]["surfaces"].remove(UNPLACED))
    run = subprocess.run([sys.executable, "-m", "apor", "validate", str(ds)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 1, run.stderr
    lines = run.stdout.splitlines()
    assert any(line.startswith(f"{RAW_ERRORS}: not a readable Parquet file (") for line in lines), run.stdout
    assert f"{RED_CLEAN} [{rows[0]['scenario_id']}]: surfaces are not the environment's surfaces followed by UNPLACED" in lines
    assert not any(line.startswith(f"{RAW_ERRORS} [") and "feasible scenario is missing" in line for line in lines)
    assert "Traceback" not in run.stderr
