"""The dataset folder: where every file lives (one place), and reading records back from it.

    datasets/<name>/
      README.md  manifest.json  stats.json  fidelity.png (the card's profile-fidelity chart)
      catalog/{objects,furniture,surfaces}.parquet
      profiles.parquet  users.parquet  environments.parquet  failures.parquet
      arrangements/{raw,<reduced>}.parquet
      scenarios/{<reduced>,raw}/{clean,errors}.parquet
      logs/     run logs (wall-clock timing)          } not data: neither in the manifest nor
      reviews/  human reviews (reviews.sqlite, WAL)   } validated; a re-export carries them over

The exporter, the stage runners, the validator and the loader all go through `DatasetLayout`,
and every reader of the package reads Parquet through the readers at the end of this module
(`read_table`, `read_batches`, `read_records`, `read_scenario_tables`), which name
the file and field of bad input.
"""

from __future__ import annotations

import json
import os
from collections.abc import Collection, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, TypeVar

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from pydantic import BaseModel, ValidationError

from apor.errors import InputError, format_validation_error
from apor.io import arrow_schema
from apor.models import (
    ROOMS,
    ActionableObject,
    Arrangement,
    Environment,
    GenerationFailure,
    InjectedError,
    Placement,
    Scenario,
)
from apor.schema import DEFAULT_REDUCED, RAW, SPLITS, TERCILES

if TYPE_CHECKING:
    import pandas as pd

#: The catalog files every dataset holds (stage 1 writes exactly these). Fixed, not globbed from
#: the disk: a deleted catalog/ must be missing files, not a smaller dataset.
CATALOG_NAMES: tuple[str, ...] = ("furniture", "objects", "surfaces")
#: Top-level folders of a dataset that hold no data files: not checksummed, not validated, and
#: carried over when a re-export replaces the folder (a rerun must not lose anyone's reviews).
NON_DATA_DIRS: tuple[str, ...] = ("logs", "reviews")
#: What the Hugging Face Hub's tools leave in a published folder (the repository's .gitattributes,
#: `hf download --local-dir`'s metadata): not data, so a downloaded copy validates as it is.
HUB_TOOLING: tuple[str, ...] = (".gitattributes", ".cache/huggingface")

M = TypeVar("M", bound=BaseModel)


class DatasetLayout:
    """Paths of every file of one dataset folder."""

    def __init__(self, root: Path | str, reduced_variant: str = DEFAULT_REDUCED):
        if reduced_variant == RAW or not reduced_variant:
            raise ValueError(f"bad reduced variant name {reduced_variant!r}")
        self.root = Path(root)
        self.reduced_variant = reduced_variant

    @classmethod
    def from_config(cls, config) -> DatasetLayout:  # config: apor.config.RunConfig
        return cls(config.dataset_dir, config.reduced_variant)

    @classmethod
    def discover(cls, root: Path | str) -> DatasetLayout:
        """The layout of an existing folder: the reduced variant named by its manifest, else the one
        arrangements file other than raw.parquet, else the default."""
        root = Path(root)
        try:
            variants = json.loads((root / "manifest.json").read_text(encoding="utf-8"))["variants"]
            reduced = [v for v in variants if v != RAW]
            if len(reduced) == 1 and isinstance(reduced[0], str):
                return cls(root, reduced[0])
        except (OSError, ValueError, KeyError, TypeError):
            pass
        stems = sorted(p.stem for p in (root / "arrangements").glob("*.parquet") if p.stem != RAW)
        return cls(root, stems[0] if len(stems) == 1 else DEFAULT_REDUCED)

    def with_root(self, root: Path | str) -> DatasetLayout:
        return DatasetLayout(root, self.reduced_variant)

    # -------------------------------------------------------------- variants

    @property
    def variants(self) -> tuple[str, str]:
        """(reduced, raw): the evaluation variant first."""
        return (self.reduced_variant, RAW)

    # -------------------------------------------------------------- files

    @property
    def readme(self) -> Path:
        return self.root / "README.md"

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def stats(self) -> Path:
        return self.root / "stats.json"

    @property
    def croissant(self) -> Path:
        """The Croissant (JSON-LD) description of the folder, apor/croissant.py."""
        return self.root / "croissant.json"

    @property
    def fidelity_chart(self) -> Path:
        """The card's profile-fidelity chart (written when matplotlib, the `report` extra, is installed)."""
        return self.root / "fidelity.png"

    @property
    def catalog_dir(self) -> Path:
        return self.root / "catalog"

    def catalog(self, name: str) -> Path:
        return self.catalog_dir / f"{name}.parquet"

    @property
    def profiles(self) -> Path:
        return self.root / "profiles.parquet"

    @property
    def users(self) -> Path:
        return self.root / "users.parquet"

    @property
    def environments(self) -> Path:
        return self.root / "environments.parquet"

    @property
    def failures(self) -> Path:
        return self.root / "failures.parquet"

    @property
    def logs_dir(self) -> Path:
        """Run logs (wall-clock timing): not data, so neither in the manifest nor validated."""
        return self.root / "logs"

    @property
    def generation_log(self) -> Path:
        return self.logs_dir / "generation.parquet"

    @property
    def reviews_dir(self) -> Path:
        """Human reviews of the arrangements (`apor view`): not data, never checksummed."""
        return self.root / "reviews"

    @property
    def reviews_db(self) -> Path:
        return self.reviews_dir / "reviews.sqlite"

    def is_hub_tooling(self, path: Path) -> bool:
        rel = self.relative(path)
        return any(rel == name or rel.startswith(f"{name}/") for name in HUB_TOOLING)

    def is_non_data(self, path: Path) -> bool:
        """True for a file under one of the NON_DATA_DIRS (logs/, reviews/)."""
        return any(Path(path).is_relative_to(self.root / name) for name in NON_DATA_DIRS)

    def arrangements(self, variant: str) -> Path:
        self._check_variant(variant)
        return self.root / "arrangements" / f"{variant}.parquet"

    def scenarios(self, variant: str, split: str) -> Path:
        self._check_variant(variant)
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
        return self.root / "scenarios" / variant / f"{split}.parquet"

    def data_files(self) -> list[Path]:
        """Every Parquet file of the layout, in the order they are written and listed."""
        files = [self.catalog(n) for n in CATALOG_NAMES]
        files += [self.profiles, self.users, self.environments, self.failures]
        files += [self.arrangements(v) for v in (RAW, self.reduced_variant)]
        files += [self.scenarios(v, s) for v in self.variants for s in SPLITS]
        return files

    def holds_manifest(self) -> bool:
        """Whether the folder holds an APOR manifest (what every export writes last): the only kind
        of folder an export may replace."""
        try:
            manifest = json.loads(self.manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        return isinstance(manifest, dict) and "schema_version" in manifest and isinstance(manifest.get("files"), dict)

    def foreign_entries(self) -> list[str]:
        """Relative paths of the folder's entries that are not paths of this layout (data files,
        metadata files, the folders holding them), symlinks included: what a folder the stage
        commands left (no manifest yet) must not hold for an export to replace it. logs/ and
        reviews/ count as the layout's whatever they hold: a re-export carries them over."""
        metadata = (self.readme, self.manifest, self.stats, self.croissant, self.fidelity_chart)
        files = {self.relative(p) for p in (*self.data_files(), *metadata)}
        folders = {parent.as_posix() for rel in files for parent in Path(rel).parents} - {"."}
        foreign = []
        for here, dirnames, filenames in os.walk(self.root):  # never follows a symlink
            at_root = Path(here) == self.root
            for name in sorted(dirnames):
                rel = self.relative(Path(here) / name)
                if at_root and name in NON_DATA_DIRS:
                    dirnames.remove(name)
                elif rel not in folders or (Path(here) / name).is_symlink():
                    foreign.append(rel)
                    dirnames.remove(name)
            for name in sorted(filenames):
                rel = self.relative(Path(here) / name)
                if not (at_root and name in NON_DATA_DIRS) and (rel not in files or (Path(here) / name).is_symlink()):
                    foreign.append(rel)
        return sorted(foreign)

    def relative(self, path: Path) -> str:
        """`scenarios/reduced40/clean.parquet`: how files are named in the manifest and the card."""
        return Path(path).relative_to(self.root).as_posix()

    def _check_variant(self, variant: str) -> None:
        if variant not in (RAW, self.reduced_variant):
            raise ValueError(f"unknown variant {variant!r}; this dataset has {RAW} and {self.reduced_variant}")


# ------------------------------------------------------------------ which folder is a dataset (apor.outputs refuses writes there)


def is_dataset_folder(folder: Path) -> bool:
    """Whether `folder` is an APOR dataset: exported (its manifest lists `variants`) or as the stage
    commands leave it before any export (one of the layout's first files is there)."""
    folder = Path(folder)
    if not folder.is_dir():
        return False
    layout = DatasetLayout(folder)
    try:
        manifest = json.loads(layout.manifest.read_text(encoding="utf-8"))
        if isinstance(manifest, dict) and "variants" in manifest:
            return True
    except (OSError, ValueError):
        pass
    return any(p.exists() for p in (layout.catalog_dir, layout.profiles, layout.arrangements(RAW)))


def enclosing_dataset(path: Path) -> Path | None:
    """The dataset folder that `path` is, or lies anywhere inside (symbolic links resolved, so a
    link into a dataset counts), or None."""
    resolved = Path(path).resolve()
    return next((folder for folder in (resolved, *resolved.parents) if is_dataset_folder(folder)), None)


# ------------------------------------------------------------------ records <-> Parquet


#: What a bad file of a dataset needs (its messages say so); a file from elsewhere (a predictions
#: file) is read with `advice=None`.
REWRITE_ADVICE = "`apor run` rewrites it"


@contextmanager
def _parquet_read(path: Path, advice: str | None = REWRITE_ADVICE) -> Iterator[None]:
    """A file missing, unreadable or not Parquet (truncated, overwritten) as an InputError naming it."""
    try:
        yield
    except (OSError, pa.ArrowException) as exc:
        detail = " ".join(str(exc).split())
        raise InputError(path, None, f"not a readable Parquet file ({detail})" + (f"; {advice}" if advice else "")) from None


def _require_columns(path: Path, have: Collection[str], required: Collection[str]) -> None:
    """InputError naming `path` and the first of `required` absent from `have` (and how many more)."""
    missing = [c for c in required if c not in have]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise InputError(path, missing[0], f"column missing{more}: not a file of this dataset contract")


def read_table(path: Path, columns: Sequence[str] | None = None, required: Collection[str] = (), *,
               read_dictionary: Sequence[str] | None = None, advice: str | None = REWRITE_ADVICE) -> pa.Table:
    """The Parquet file at `path` (only `columns`, when given); InputError naming the file when it
    cannot be read, and naming the column when one of `required` is not in it (a file of another
    contract, rather than Arrow's "no match for FieldRef"). `read_dictionary`: columns kept
    dictionary-encoded (a value repeated on every row held once); `advice` ends the message of a
    bad file (None for a file no APOR command writes)."""
    if required:
        _require_columns(path, read_schema(path, advice=advice).names, required)
    with _parquet_read(path, advice):
        return pq.read_table(path, columns=list(columns) if columns is not None else None,
                             read_dictionary=read_dictionary)


def read_batches(path: Path, columns: Sequence[str], batch_rows: int, *,
                 read_dictionary: Sequence[str] | None = None,
                 advice: str | None = REWRITE_ADVICE) -> Iterator[pa.Table]:
    """The `columns` of the Parquet file at `path` as tables of at most `batch_rows` rows, so a
    reader holds one batch in memory. The file is opened and its columns checked when this is
    called, before the first batch is asked for (InputError naming the file, or the first absent
    column); a file that fails mid-read is an InputError naming it too. `read_dictionary` and
    `advice` as in read_table."""
    with _parquet_read(path, advice):
        parquet = pq.ParquetFile(path, read_dictionary=read_dictionary)
    _require_columns(path, parquet.schema_arrow.names, columns)

    def batches() -> Iterator[pa.Table]:
        with _parquet_read(path, advice), parquet:
            for batch in parquet.iter_batches(batch_size=batch_rows, columns=list(columns)):
                yield pa.Table.from_batches([batch])

    return batches()


def read_schema(path: Path, *, advice: str | None = REWRITE_ADVICE) -> pa.Schema:
    """The schema of the Parquet file at `path`; InputError naming the file when it cannot be read."""
    with _parquet_read(path, advice):
        return pq.read_schema(path)


def read_metadata(path: Path, *, advice: str | None = REWRITE_ADVICE) -> pq.FileMetaData:
    """The footer of the Parquet file at `path` (schema, row count, each column chunk's declared
    sizes), no row read; InputError naming the file when it cannot be read."""
    with _parquet_read(path, advice):
        return pq.read_metadata(path)


def read_row_count(path: Path) -> int:
    """The number of rows of the Parquet file at `path` (from its footer); InputError naming the
    file when it cannot be read."""
    return read_metadata(path).num_rows


def schema_diff(have: pa.Schema, want: pa.Schema) -> str | None:
    """None when a file's schema is the contract's; else what differs, in one line."""
    if have.equals(want):
        return None
    missing = [n for n in want.names if n not in have.names]
    extra = [n for n in have.names if n not in want.names]
    changed = [n for n in want.names if n in have.names and have.field(n).type != want.field(n).type]
    return f"schema differs from the contract: missing {missing}, extra {extra}, retyped {changed}"


def row_to_record(row: dict, model: type[M]) -> M:
    """A Parquet row back into its record (the one conversion); computed fields (n_objects,
    n_unplaced) are dropped."""
    data = {k: v for k, v in row.items() if k not in model.model_computed_fields}
    return model.model_validate(data)


def iter_records(table: pa.Table, model: type[M]) -> Iterator[tuple[int, dict, M | ValidationError]]:
    """(row number, row, its record or why it is none) for every row of `table`: for a reader that
    reports a bad row and goes on (the validator); `read_records` stops at the first."""
    for i, row in enumerate(table.to_pylist()):
        try:
            yield i, row, row_to_record(row, model)
        except ValidationError as exc:
            yield i, row, exc


def _invalid_row(path: Path, i: int, exc: ValidationError) -> InputError:
    where, message = format_validation_error(exc)
    return InputError(path, where, f"row {i}: {message}")


def frame_records(frame: pd.DataFrame, model: type[M]) -> list[M]:
    """The rows of a DataFrame holding a file's rows (`pd.read_parquet` of it; columns beyond the
    record's ignored) as records, through the one conversion (`row_to_record`): the frame goes back
    to Arrow in the record's contract schema, so pandas' forms (numpy arrays for lists, NaN for a
    missing integer) read as the file's own values. ValidationError for a row that is not a record."""
    schema = pa.schema([field for field in arrow_schema(model) if field.name in model.model_fields])
    table = pa.Table.from_pandas(frame[schema.names], schema=schema, preserve_index=False)
    return [row_to_record(row, model) for row in table.to_pylist()]


def read_records(path: Path, model: type[M]) -> list[M]:
    """The rows of `path` as records; a row that is not a valid record is an InputError naming
    the file, the field and the row."""
    records = []
    for i, _, record in iter_records(read_table(path), model):
        if isinstance(record, ValidationError):
            raise _invalid_row(path, i, record)
        records.append(record)
    return records


#: rows read at a time when a scenario file is streamed (its history makes rows heavy)
SCENARIO_BATCH_ROWS = 1024


def _scenario_records(rows: Iterable[dict], path: Path, row_numbers: Iterable[int]) -> list[Scenario]:
    records = []
    for i, row in zip(row_numbers, rows):
        try:
            records.append(row_to_record(row, Scenario))
        except ValidationError as exc:
            raise _invalid_row(path, i, exc) from None
    return records


def scenario_records(table: pa.Table, path: Path, row_numbers: Iterable[int] | None = None) -> list[Scenario]:
    """The rows of a table from `read_scenario_tables` as validated Scenario records (what a model
    holding every scenario at once reads); `row_numbers`: each row's number in the file (default 0, 1, ...).
    InputError naming the file, the field and the row for a row that is not a record."""
    return _scenario_records(table.to_pylist(), path, range(table.num_rows) if row_numbers is None else row_numbers)

# A scenario row as light tuples, for a reader that checks every row (the validator): rows are
# checked by the thousand, and a tuple is far cheaper to build than a validated pydantic model.


def _light(model: type[BaseModel]) -> type:
    """A NamedTuple with the fields of a record, in its order (derived from the record, so the
    two cannot drift apart)."""
    return NamedTuple(f"{model.__name__}Row", [(name, object) for name in model.model_fields])


PlacementRow = _light(Placement)
ActionableRow = _light(ActionableObject)
InjectedErrorRow = _light(InjectedError)
ScenarioRow = _light(Scenario)  # history kept as the dicts Arrow gives
_NESTED = {"partial": PlacementRow, "actionable": ActionableRow, "goal": PlacementRow, "injected_errors": InjectedErrorRow}


def light_scenario(row: dict) -> ScenarioRow:
    """A scenario row as a ScenarioRow of light tuples; ValueError naming the first null or
    out-of-range value (the Arrow schema, checked by the reader, gives the types; the history's
    placements are left as Arrow gives them)."""
    for name in ScenarioRow._fields:
        if name != "k" and row.get(name) is None:
            raise ValueError(f"{name} is null")
    if row["room"] not in ROOMS:
        raise ValueError(f"room {row['room']!r} is not one of {', '.join(ROOMS)}")
    if row["complexity_tercile"] not in TERCILES:
        raise ValueError(f"complexity_tercile {row['complexity_tercile']!r} is not low, mid or high")
    for name in ("surfaces", "history_ids"):
        if None in row[name]:
            raise ValueError(f"{name} holds a null")
    for name, kind in _NESTED.items():
        items = []
        for item in row[name]:
            if item is None or None in item.values():
                raise ValueError(f"{name} holds a null")
            items.append(kind(**item))
        row[name] = items
    return ScenarioRow(**row)


def read_scenario_tables(path: Path, batch_rows: int = SCENARIO_BATCH_ROWS) -> Iterator[pa.Table]:
    """The scenario file at `path` as Arrow tables of at most `batch_rows` rows holding the
    contract's columns (in its order; a column beyond them is ignored), for a reader that holds
    one batch at a time (`apor eval`). Before the first batch is asked for, the file is opened and
    each contract column checked present and (when the file has rows) of the contract's type
    (InputError naming the file and the column), so its columns can be read as Arrow arrays of
    the contract's types (check_scenario_table, a streamed model's answer_table)."""
    want = pa.schema([field for field in arrow_schema(Scenario) if field.name in Scenario.model_fields])
    with _parquet_read(path):
        parquet = pq.ParquetFile(path)
    have = parquet.schema_arrow
    _require_columns(path, have.names, want.names)
    for field in want if parquet.metadata.num_rows else ():  # an empty file holds no value of another type
        if have.field(field.name).type != field.type:
            raise InputError(path, field.name, f"column of type {have.field(field.name).type}, not the contract's {field.type}")

    def batches() -> Iterator[pa.Table]:
        with _parquet_read(path), parquet:
            for batch in parquet.iter_batches(batch_size=batch_rows, columns=want.names):
                yield pa.Table.from_batches([batch])

    return batches()


def check_scenario_table(table: pa.Table, path: Path, row_numbers: Iterable[int] | None = None) -> None:
    """Refuse a table from `read_scenario_tables` holding a row `light_scenario` refuses (a null
    anywhere but `k`, nested values included; a room or tercile out of range): InputError naming
    the file and the row (`row_numbers`: each row's number in the file, default 0, 1, ...).
    Checked column by column; only a table that fails is read row by row, to name its first bad
    row. For a reader of the columns themselves (the streamed models' `answer_table`)."""
    if not (any(_holds_null(table[name].combine_chunks()) for name in ScenarioRow._fields if name != "k")
            or not _all_in(table["room"], ROOMS) or not _all_in(table["complexity_tercile"], TERCILES)):
        return
    numbers = range(table.num_rows) if row_numbers is None else row_numbers
    for i, row in zip(numbers, table.to_pylist()):
        try:
            light_scenario(row)
            if any(d is None or any(p is None or None in p.values() for p in d) for d in row["history"]):
                raise ValueError("history holds a null")
        except ValueError as exc:
            raise InputError(path, None, f"row {i}: {exc}") from None


def _all_in(column: pa.ChunkedArray, values: Sequence[str]) -> bool:
    return bool(pc.all(pc.is_in(column, value_set=pa.array(values, pa.string()))).as_py() in (True, None))


def _holds_null(array: pa.Array) -> bool:
    """Whether `array` or any value nested in it (list items, struct fields) is null."""
    if array.null_count:
        return True
    if pa.types.is_list(array.type):
        return _holds_null(array.flatten())
    if pa.types.is_struct(array.type):
        return any(_holds_null(child) for child in array.flatten())
    return False


def read_arrangements(layout: DatasetLayout, variant: str) -> list[Arrangement]:
    return read_records(layout.arrangements(variant), Arrangement)


def read_environments(layout: DatasetLayout) -> list[Environment]:
    return read_records(layout.environments, Environment)


def read_failures(layout: DatasetLayout) -> list[GenerationFailure]:
    return read_records(layout.failures, GenerationFailure)
