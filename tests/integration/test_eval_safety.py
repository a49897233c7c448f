"""`apor eval`, `apor score` and `apor view --predictions` against hostile or careless input, as a
user runs them (real `apor` subprocesses on the fixture dataset): an output never lands on data
that is not an eval folder of ours, a small file never takes gigabytes, every bad value is one
line and never echoed at length, and the bundled eval config works outside a clone."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from support.dataset_fixtures import goal_predictions, write_dataset
from support.parquet_footer import claim_rows

from apor.errors import InputError
from apor.eval.config import EvalConfig, load_eval_config
from apor.eval.score import PredictionBounds, scenario_files
from apor.schema import DEFAULT_REDUCED

CHEAP = ("--models", "majority", "--seeds", "42", "--no-progress")  # no LLM, about a second


def apor(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def one_line(run: subprocess.CompletedProcess, code: int = 2) -> str:
    """The refusal: exit `code` (2: bad input or usage; 1: predictions refused), exactly one line
    on stderr, no traceback."""
    assert run.returncode == code, run.stderr[-3000:]
    lines = run.stderr.strip().splitlines()
    assert "Traceback" not in run.stderr and len(lines) == 1, run.stderr[-3000:]
    return lines[0]


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under `folder` (relative path -> sha256): what "nothing was touched" compares."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """The fixture dataset, read only (tests that must see it unchanged make their own)."""
    return write_dataset(tmp_path_factory.mktemp("project")).path


@pytest.fixture(scope="module")
def perfect(dataset) -> pa.Table:
    return pa.Table.from_pandas(goal_predictions(dataset), preserve_index=False)


# ---------------------------------------------------------------- item 3: where `apor eval` writes


def test_eval_out_onto_the_dataset_is_refused_and_the_dataset_kept(tmp_path):
    dataset = write_dataset(tmp_path).path
    before = snapshot(dataset)
    run = apor("eval", "--dataset", str(dataset), "--out", str(dataset), *CHEAP)
    assert str(dataset) in one_line(run)
    assert snapshot(dataset) == before
    assert apor("validate", str(dataset)).returncode == 0


def test_eval_out_inside_the_dataset_is_refused(tmp_path):
    dataset = write_dataset(tmp_path).path
    before = snapshot(dataset)
    run = apor("eval", "--dataset", str(dataset), "--out", str(dataset / "scores"), *CHEAP)
    assert str(dataset / "scores") in one_line(run)
    assert snapshot(dataset) == before and not (dataset / "scores").exists()


def test_the_default_out_onto_a_dataset_named_like_it_is_refused(tmp_path):
    """With no --out the eval folder is `<dataset>.eval`, itself a valid dataset name."""
    dataset = write_dataset(tmp_path).path
    neighbour = write_dataset(tmp_path, name=f"{dataset.name}.eval").path
    before = snapshot(neighbour)
    run = apor("eval", "--dataset", str(dataset), *CHEAP)
    assert str(neighbour) in one_line(run)
    assert snapshot(neighbour) == before


FOREIGN_FOLDERS = {
    "a foreign manifest.json": {"manifest.json": '{"name": "my-project", "version": 3}\n'},
    "a manifest that is not JSON": {"manifest.json": "not json\n"},
    "files and no manifest": {"notes.txt": "my notes\n", "report.md": "# mine\n"},
}


@pytest.mark.parametrize("case", sorted(FOREIGN_FOLDERS))
def test_eval_out_onto_a_folder_that_is_not_an_eval_folder_is_refused(dataset, tmp_path, case):
    out = tmp_path / "out"
    out.mkdir()
    for name, text in FOREIGN_FOLDERS[case].items():
        (out / name).write_text(text)
    before = snapshot(out)
    run = apor("eval", "--dataset", str(dataset), "--out", str(out), *CHEAP)
    assert str(out) in one_line(run)
    assert snapshot(out) == before


def test_eval_out_onto_a_file_is_refused(dataset, tmp_path):
    out = tmp_path / "results.txt"
    out.write_text("keep me\n")
    run = apor("eval", "--dataset", str(dataset), "--out", str(out), *CHEAP)
    assert str(out) in one_line(run)
    assert out.read_text() == "keep me\n"


def test_eval_reruns_into_its_own_folder_and_an_empty_one(dataset, tmp_path):
    out = tmp_path / "out"
    out.mkdir()  # made by the user beforehand
    assert apor("eval", "--dataset", str(dataset), "--out", str(out), *CHEAP).returncode == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["kind"] == "apor-eval"
    rerun = apor("eval", "--dataset", str(dataset), "--out", str(out), *CHEAP)
    assert rerun.returncode == 0, rerun.stderr
    del manifest["kind"]  # an eval folder written before the marker existed is still ours
    (out / "manifest.json").write_text(json.dumps(manifest))
    older = apor("eval", "--dataset", str(dataset), "--out", str(out), *CHEAP)
    assert older.returncode == 0, older.stderr


def test_the_sweep_refuses_a_folder_that_is_not_an_eval_folder(tmp_path):
    dataset = write_dataset(tmp_path).path
    before = snapshot(dataset)
    run = apor("eval", "--dataset", str(dataset), "--sweep", "--out", str(dataset))
    assert str(dataset) in one_line(run)
    assert snapshot(dataset) == before


# ---------------------------------------------------------------- item 7: bounded predictions


def repeated(table: pa.Table, rows: int) -> pa.Table:
    """`rows` copies of the table's first row (compresses to a few kilobytes)."""
    return pa.Table.from_pydict({c: [table.column(c)[0].as_py()] * rows for c in table.column_names})


def test_a_small_parquet_of_millions_of_rows_is_refused_unread(dataset, perfect, tmp_path):
    path = tmp_path / "many.parquet"
    pq.write_table(repeated(perfect, 1_000_000), path)
    assert path.stat().st_size < 200_000
    run = apor("score", str(path), "--dataset", str(dataset))
    line = one_line(run, 1)
    assert "many.parquet" in line and "1,000,000 rows" in line


def test_a_csv_of_too_many_rows_is_refused(dataset, perfect, tmp_path):
    path = tmp_path / "many.csv"
    repeated(perfect, 100_000).to_pandas().to_csv(path, index=False)
    run = apor("score", str(path), "--dataset", str(dataset))
    assert "many.csv" in one_line(run, 1)


def test_a_parquet_of_huge_values_is_refused_unread(dataset, perfect, tmp_path):
    """Few rows, but their ids take megabytes: the columns' sizes in the metadata say so."""
    frame = goal_predictions(dataset).head(8)
    frame["surface_id"] = [f"{i}" + "x" * 1_000_000 for i in range(len(frame))]
    path = tmp_path / "wide.parquet"
    frame.to_parquet(path)
    run = apor("score", str(path), "--dataset", str(dataset))
    line = one_line(run, 1)
    assert "wide.parquet" in line and "bytes" in line


def test_the_viewer_refuses_a_small_parquet_of_millions_of_rows(dataset, perfect, tmp_path):
    path = tmp_path / "many.parquet"
    pq.write_table(repeated(perfect, 1_000_000), path)
    run = apor("view", str(dataset), "--predictions", str(path), "--port", "0")
    assert "many.parquet" in one_line(run, 1)


@pytest.mark.parametrize("command", ["score", "view"])
def test_a_parquet_footer_that_understates_its_rows_is_refused_at_the_bound(dataset, perfect, tmp_path, command):
    """A million rows under a footer that says one: `apor score` and `apor view --predictions`
    count the rows as they decode them and stop at the bound, naming the file and the bound."""
    path = tmp_path / "lying.parquet"
    pq.write_table(repeated(perfect, 1_000_000), path)
    claim_rows(path, 1)
    assert pq.read_metadata(path).num_rows == 1
    args = (["score", str(path), "--dataset", str(dataset)] if command == "score"
            else ["view", str(dataset), "--predictions", str(path), "--port", "0"])
    line = one_line(apor(*args))
    bound = PredictionBounds.of_files(scenario_files(dataset), DEFAULT_REDUCED).max_rows
    assert "lying.parquet" in line and "footer says 1 row" in line and f"more than {bound:,}" in line


def test_a_nested_id_column_is_refused_unread(dataset, tmp_path):
    """A list column can unfold far beyond its encoded size: only flat columns are read."""
    path = tmp_path / "nested.parquet"
    pq.write_table(pa.table({"scenario_id": [["a"] * 3], "instance_id": ["x"], "surface_id": ["y"]}), path)
    line = one_line(apor("score", str(path), "--dataset", str(dataset)))
    assert "nested.parquet" in line and "scenario_id" in line


# ---------------------------------------------------------------- item 9: one line, not a traceback


def with_pandas_metadata(table: pa.Table, metadata: bytes) -> pa.Table:
    return table.replace_schema_metadata({b"pandas": metadata})


PANDAS_METADATA = {
    "malformed JSON": b"{not json",
    "a missing index": json.dumps({"index_columns": ["__index_level_0__"], "columns": [], "column_indexes": [],
                                   "pandas_version": "2.2.0"}).encode(),
}


@pytest.mark.parametrize("case", sorted(PANDAS_METADATA))
def test_predictions_with_broken_pandas_metadata_are_scored_from_their_columns(dataset, perfect, tmp_path, case):
    """pandas' own metadata (how to rebuild a DataFrame index) is not part of the predictions:
    the three columns are read as they are, so a file written by a broken tool still scores."""
    path = tmp_path / "preds.parquet"
    pq.write_table(with_pandas_metadata(perfect, PANDAS_METADATA[case]), path)
    summary = tmp_path / "summary.json"
    run = apor("score", str(path), "--dataset", str(dataset), "--json", str(summary))
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads(summary.read_text())["overall"]["pa_mix"] == 1.0


@pytest.mark.parametrize("seeds", ["99999999999999999999999", "4294967296", "0-1000", "1-100000000", "9" * 5000])
def test_out_of_range_seeds_are_one_line_naming_the_flag(dataset, tmp_path, seeds):
    out = tmp_path / "out"
    run = apor("eval", "--dataset", str(dataset), "--models", "majority", "--seeds", seeds, "--no-progress",
               "--out", str(out))
    line = one_line(run)
    assert "--seeds" in line and len(line) < 300
    assert not out.exists()


def test_a_huge_hyper_parameter_is_one_line_naming_the_file_and_field(dataset, tmp_path):
    config = tmp_path / "eval.yaml"
    config.write_text("models: [pem]\nseeds: [42]\npem: {dim: 100000000}\n")
    out = tmp_path / "out"
    run = apor("eval", "--dataset", str(dataset), "--config", str(config), "--limit", "1", "--no-progress",
               "--out", str(out))
    line = one_line(run)
    assert "eval.yaml" in line and "pem.dim" in line
    assert not out.exists()


def numeric_fields(model: type, prefix: str = "") -> list[str]:
    """Dotted names of every int or float field of a settings model, nested models included."""
    out = []
    for name, info in model.model_fields.items():
        if info.exclude:
            continue
        kind = info.annotation
        if isinstance(kind, type) and hasattr(kind, "model_fields"):
            out += numeric_fields(kind, f"{prefix}{name}.")
        elif kind in (int, float, int | None, float | None):
            out.append(f"{prefix}{name}")
    return out


@pytest.mark.parametrize("field", numeric_fields(EvalConfig))
def test_every_numeric_setting_has_an_upper_bound(tmp_path, field):
    *sections, leaf = field.split(".")
    value: object = {leaf: 10**15}
    for section in reversed(sections):
        value = {section: value}
    config = tmp_path / "eval.yaml"
    config.write_text(json.dumps(value))
    with pytest.raises(InputError) as refused:
        load_eval_config(config)
    assert refused.value.field == field and "eval.yaml" in str(refused.value)


def test_a_seed_list_is_capped_in_the_config_too(tmp_path):
    config = tmp_path / "eval.yaml"
    config.write_text(json.dumps({"seeds": list(range(5000))}))
    with pytest.raises(InputError, match="seeds"):
        load_eval_config(config)


# ---------------------------------------------------------------- item 13: the bundled eval config


@pytest.mark.parametrize("flag", [(), ("--config", "eval"), ("--config", "eval.yaml")])
def test_eval_outside_a_clone_uses_the_bundled_eval_config(dataset, tmp_path, flag):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run = apor("eval", "--dataset", str(dataset), *flag, *CHEAP, "--out", "evaluated", cwd=elsewhere)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (elsewhere / "evaluated" / "report.md").is_file()


def test_the_bundled_eval_config_reads_the_bundled_preset_and_writes_under_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = load_eval_config(Path("eval"))
    run = config.run_config()
    assert run.path("cache").resolve().is_relative_to(tmp_path.resolve())
    assert run.path("prompts").is_dir()


def test_a_missing_eval_config_that_is_not_the_bundled_one_is_named(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="my-eval.yaml"):
        load_eval_config(Path("my-eval.yaml"))


# ---------------------------------------------------------------- item 14: echoed values are capped


def test_a_huge_surface_id_is_not_echoed(dataset, tmp_path):
    frame = goal_predictions(dataset)
    frame.loc[0, "surface_id"] = "x" * 50_000_000
    path = tmp_path / "huge.csv"
    frame.to_csv(path, index=False)
    run = apor("score", str(path), "--dataset", str(dataset))
    assert run.returncode == 1 and len(run.stderr) < 2_000, run.stderr[:2_000]
    assert "huge.csv" in run.stderr and "Traceback" not in run.stderr


@pytest.mark.parametrize("column", ["scenario_id", "instance_id", "surface_id"])
def test_a_long_value_with_terminal_escapes_is_capped_and_escaped(dataset, tmp_path, column):
    frame = goal_predictions(dataset)
    frame.loc[0, column] = "\x1b]52;c;aGk=\x07" + "y" * 20_000
    path = tmp_path / "long.parquet"
    frame.to_parquet(path)
    run = apor("score", str(path), "--dataset", str(dataset))
    assert run.returncode == 1 and "long.parquet" in run.stderr
    assert len(run.stderr) < 3_000, run.stderr[:3_000]
    assert "\x1b" not in run.stderr and "\x07" not in run.stderr
    assert "\\x1b]52" in run.stderr and "characters)" in run.stderr

