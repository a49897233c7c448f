"""`apor score PREDICTIONS`: score anyone's predictions on an exported APOR dataset.

Predictions are a Parquet or CSV file with one row per actionable object:

    scenario_id                              instance_id    surface_id
    lowreach-2-kitchen-a0-placed5_correct    coffee_mug#2   cupboard_a.shelf_1
    lowreach-2-kitchen-a0-placed5_correct    banana         UNPLACED

Other columns (margin, probs, ...) are ignored. Predictions may cover a subset of the scenarios:
only the scenarios they name are scored, and the report says so. Within a named scenario every
actionable object needs exactly one row whose surface is in the scenario's `surfaces` (S+),
unless `allow_missing`, which counts a missing object as wrong. Anything else is refused with
an `InvalidPredictionsError` naming the file, the first offending rows and how many there are,
each value capped and its control characters escaped (eval.echo).

Bounded: before any row is read, the file's size (CSV) or its metadata (Parquet: the row count,
the id columns' declared bytes, flat columns only) is checked against the dataset variant's
actionable objects (PredictionBounds), so a small file of millions of rows is refused at once
(`PredictionsTooLarge`) instead of filling memory. A Parquet footer can lie about its rows (the
file's count and its row groups' alike), so its rows are also counted as they are decoded, a
batch at a time, and reading stops as soon as they pass the bound. pandas' own metadata in a
Parquet file (how to rebuild a DataFrame index) is ignored: the three columns are all that is read.

Each scenario gets the paper's triplet (eval.metrics), PARSEC's SED, IPC, IGO and placement
accuracy (eval.parsec_metrics) and its actionable objects split by whether the history has seen
them (metrics.history_counts). They are computed column by column, a batch of scenarios at a
time, by eval.columnar (DuckDB over Arrow), so memory follows a batch and the predictions' three
id columns, not the dataset: the scenario files are never turned into records. The pure-Python
path (`check_predictions`, `score_in_full` per scenario; `reference=True`) is the reference the
tests compare with to 1e-12, refusals and messages included, and bench/bench_score.py times.

Scope: overall, per profile (Table III), per tercile (Table V) and PARSEC's metrics are computed
on the clean scenarios (scenarios/<variant>/clean.parquet), PARSEC's as the triplet (per
scenario, mean per profile, unweighted mean over profiles); the seen / unseen accuracy pools the
clean scenarios' actionable objects. The corrupted scenarios (errors.parquet) appear in the
per-mode breakdown and in Table VI next to their clean pairs, and in `by_split`. This is the only
scorer (`apor score`, `apor eval` and the viewer alike); eval.report renders its results.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from apor.dataset import read_batches, read_metadata, read_table, scenario_records
from apor.errors import DataInvalid, InputError
from apor.eval.columnar import (
    BATCH_SCENARIOS,
    SCENARIO_COLUMNS,
    DUPLICATED,
    EMPTY,
    IN_PARTIAL,
    MAX_EXAMPLES,
    MISSING,
    OUTSIDE_S_PLUS,
    UNKNOWN_INSTANCE,
    UNKNOWN_SCENARIO,
    ColumnarScores,
    Problem,
    prediction_table,
    record_batches,
    score_batches,
)
from apor.eval.echo import quoted, reason, shown
from apor.eval.metrics import (
    ScenarioScore,
    Triplet,
    Value,
    aggregate,
    by_mode,
    by_tercile,
    history_counts,
    over_profiles,
    pooled_history,
    profile_means,
    profile_table,
    score_scenario,
)
from apor.eval.parsec_metrics import PARSEC_METRICS, parsec_scenario
from apor.models import Scenario
from apor.schema import DEFAULT_REDUCED, SPLITS

PREDICTION_COLUMNS: tuple[str, ...] = ("scenario_id", "instance_id", "surface_id")
#: Rows read beyond one per (scenario, actionable object) pair, so that a few extra rows are
#: reported row by row rather than refused unread.
ROW_SLACK = 1_000
#: Bytes a row may take: in a Parquet file, its three id columns (uncompressed, as the metadata
#: declares them; ids are tens of characters); in a CSV file, the whole line, which may carry
#: other columns (margin, probs).
PARQUET_ROW_BYTES = 1_024
CSV_ROW_BYTES = 4_096
#: Rows decoded at a time from a Parquet predictions file; the rows are counted after each batch.
PARQUET_BATCH_ROWS = 65_536


class InvalidPredictionsError(DataInvalid):
    """A predictions file that cannot be scored; lists every kind of problem found."""

    def __init__(self, path: Path | str, problems: Sequence[Problem]):
        self.path, self.problems = Path(path), list(problems)
        lines = [f"{self.path}: predictions refused ({len(self.problems)} kind(s) of problem; rows count from 1 = first data row)"]
        for p in self.problems:
            more = f", ... ({p.count - len(p.examples)} more)" if p.count > len(p.examples) else ""
            lines.append(f"  - {p.kind}: {p.count}; first: {'; '.join(p.examples)}{more}")
        super().__init__("\n".join(lines))


# ---------------------------------------------------------------- loading


def scenario_files(dataset_dir: Path | str, variant: str = DEFAULT_REDUCED) -> dict[str, Path]:
    """{"clean": path, "errors": path} of `dataset_dir/scenarios/<variant>/`; InputError when one is absent."""
    folder = Path(dataset_dir) / "scenarios" / variant
    files = {split: folder / f"{split}.parquet" for split in SPLITS}
    for path in files.values():
        if not path.is_file():
            raise InputError(path, None, f"missing scenario file (is {Path(dataset_dir)} an APOR dataset with variant '{variant}'?)")
    return files


def load_scenarios(dataset_dir: Path | str, variant: str = DEFAULT_REDUCED) -> dict[str, list[Scenario]]:
    """{"clean": [...], "errors": [...]} from `dataset_dir/scenarios/<variant>/`, as records (the
    models' input; scoring a file reads the Parquet files column by column instead)."""
    return {split: read_scenario_file(path) for split, path in scenario_files(dataset_dir, variant).items()}


def read_scenario_file(path: Path) -> list[Scenario]:
    """The rows of one scenario Parquet file as Scenario records (extra columns are ignored),
    through the dataset's one conversion: InputError naming the file and the first absent column,
    or the file, the row and the field of a row that is not a record."""
    fields = list(Scenario.model_fields)
    return scenario_records(read_table(path, fields, required=fields), path)


class PredictionsTooLarge(DataInvalid):
    """A predictions file larger than its dataset variant allows, refused before its rows are read."""

    def __init__(self, path: Path, why: str):
        self.path = path
        super().__init__(f"{path}: predictions refused unread: {why}")


@dataclass(frozen=True)
class PredictionBounds:
    """How large a predictions file for one dataset variant may be, checked from the file's size
    (CSV) or metadata (Parquet) before any row is read: a valid file has one row per (scenario,
    actionable object) pair of the variant, so a few extra rows (a duplicate, a stray scenario) are
    still read and reported row by row, and anything far larger is refused at once."""

    pairs: int  # (scenario, actionable object) pairs of the variant's clean and errors files
    variant: str

    @classmethod
    def of(cls, scenarios: Mapping[str, Sequence[Scenario]], variant: str) -> PredictionBounds:
        return cls(sum(len(s.actionable) for rows in scenarios.values() for s in rows), variant)

    @classmethod
    def of_files(cls, files: Mapping[str, Path], variant: str) -> PredictionBounds:
        """From the scenario files' `actionable` column alone (the lists' lengths)."""
        return cls(sum(pc.sum(pc.list_value_length(read_table(path, ["actionable"])["actionable"])).as_py() or 0
                       for path in files.values()), variant)

    @property
    def max_rows(self) -> int:
        return self.pairs + ROW_SLACK

    def check_rows(self, path: Path, rows: int, *, counted_all: bool) -> None:
        """`counted_all`: `rows` is the file's row count (Parquet metadata), not where reading stopped (CSV)."""
        if rows > self.max_rows:
            count = f"{rows:,} rows" if counted_all else f"more than {self.max_rows:,} rows"
            raise PredictionsTooLarge(path, f"{count}, but variant {self.variant}'s scenarios have {self.pairs:,} "
                                            f"actionable objects (at most {self.max_rows:,} rows are read)")

    def check_decoded(self, path: Path, rows: int, claimed: int) -> None:
        """`rows` decoded so far from a Parquet file whose footer claimed `claimed` rows (within
        the bound, or it would not be read): past the bound, the footer lied and reading stops."""
        if rows > self.max_rows:
            said = f"{claimed:,} row" + ("" if claimed == 1 else "s")
            raise InputError(path, None, f"its footer says {said}, but it holds more than {self.max_rows:,}, "
                                         f"the most variant {self.variant}'s scenarios allow ({self.pairs:,} actionable "
                                         f"objects); reading stopped there (a damaged or crafted Parquet file)")

    def check_bytes(self, path: Path, nbytes: int, per_row: int, what: str) -> None:
        limit = self.max_rows * per_row
        if nbytes > limit:
            raise PredictionsTooLarge(path, f"{what} {nbytes:,} bytes, more than the {limit:,} allowed "
                                            f"({per_row:,} bytes for each of at most {self.max_rows:,} rows)")


def read_predictions(path: Path | str, bounds: PredictionBounds | None = None) -> pd.DataFrame:
    """scenario_id, instance_id, surface_id from a .parquet/.pq or .csv file (no other column is read).

    With `bounds` (the dataset's), a file larger than they allow is refused (PredictionsTooLarge)
    before its rows are read, so a small file of millions of rows never takes gigabytes; a Parquet
    file whose footer understates its rows is an InputError once the rows decoded pass them. Any
    other unreadable file is an InputError naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "predictions file not found")
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".pq", ".csv"):
        raise InputError(path, None, f"unknown predictions format '{shown(suffix)}' (use .parquet or .csv)")
    try:
        frame = _read_csv(path, bounds) if suffix == ".csv" else _read_parquet(path, bounds)
    except UnicodeDecodeError as exc:
        raise InputError.not_utf8(path, exc) from None
    except pd.errors.EmptyDataError:
        raise InputError(path, None, "the file is empty") from None
    except pd.errors.ParserError as exc:
        raise InputError(path, None, f"not a well-formed CSV file ({reason(exc)})") from None
    except (OSError, pa.ArrowException) as exc:
        raise InputError(path, None, f"not a readable Parquet file ({reason(exc)})") from None
    if frame.empty:
        raise InputError(path, None, "no prediction rows")
    return frame


def _require_columns(path: Path, columns: Sequence[str]) -> None:
    absent = [c for c in PREDICTION_COLUMNS if c not in columns]
    if absent:
        raise InputError(path, absent[0], f"column missing; predictions need columns {list(PREDICTION_COLUMNS)}")


def _read_csv(path: Path, bounds: PredictionBounds | None) -> pd.DataFrame:
    if bounds is not None:
        bounds.check_bytes(path, path.stat().st_size, CSV_ROW_BYTES, "the file has")
    # Every column is parsed (a ragged line is an error), within the size checked above.
    frame = pd.read_csv(path, dtype=str, keep_default_na=False, encoding="utf-8",
                        nrows=None if bounds is None else bounds.max_rows + 1)  # one more: "too many" shows
    _require_columns(path, list(frame.columns))
    if bounds is not None:
        bounds.check_rows(path, len(frame), counted_all=False)
    return frame[list(PREDICTION_COLUMNS)]


def _read_parquet(path: Path, bounds: PredictionBounds | None) -> pd.DataFrame:
    meta = read_metadata(path, advice=None)  # the footer only: the schema and the sizes it declares
    schema = meta.schema.to_arrow_schema()
    _require_columns(path, schema.names)
    for name in PREDICTION_COLUMNS:
        if schema.names.count(name) > 1:
            raise InputError(path, name, "the column appears more than once")
        kind = schema.field(name).type
        if pa.types.is_dictionary(kind):
            kind = kind.value_type
        if not any(test(kind) for test in (pa.types.is_string, pa.types.is_large_string, pa.types.is_integer, pa.types.is_null)):
            # Only flat columns: a nested one (a list, a struct) can unfold far beyond its encoded size.
            raise InputError(path, name, f"a column of text, not {shown(kind)}")
    if bounds is not None:
        bounds.check_rows(path, meta.num_rows, counted_all=True)
        declared = sum(
            chunk.total_uncompressed_size
            for group in (meta.row_group(i) for i in range(meta.num_row_groups))
            for chunk in (group.column(j) for j in range(group.num_columns))
            if chunk.path_in_schema in PREDICTION_COLUMNS
        )
        bounds.check_bytes(path, declared, PARQUET_ROW_BYTES, "its columns scenario_id, instance_id and surface_id take")
    # The footer's row counts (the file's and each row group's) are the writer's word: the rows are
    # counted as they are decoded, and reading stops as soon as they pass the bound. Text columns
    # stay dictionary-encoded (pandas categories): a value repeated on every row is held once.
    tables, rows = [], 0
    for table in read_batches(path, PREDICTION_COLUMNS, PARQUET_BATCH_ROWS, read_dictionary=PREDICTION_COLUMNS,
                              advice=None):
        rows += table.num_rows
        if bounds is not None:
            bounds.check_decoded(path, rows, meta.num_rows)
        tables.append(table)
    if not tables:
        return pd.DataFrame(columns=list(PREDICTION_COLUMNS))
    # pandas' own metadata says how to rebuild a DataFrame index: no part of the predictions, and a
    # malformed one (bad JSON, a missing index column) would stop the conversion.
    return pa.concat_tables(tables).replace_schema_metadata(None).to_pandas()


# ---------------------------------------------------------------- checking


def _cell(value: object) -> str | None:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    text = str(value)
    return text if text else None


def check_predictions(
    scenarios: Mapping[str, Scenario],
    frame: pd.DataFrame,
    path: Path | str,
    allow_missing: bool = False,
) -> tuple[dict[str, dict[str, str]], int]:
    """Validate prediction rows against the scenarios they name.

    Returns ({scenario_id: {instance_id: surface_id}}, number of actionable objects of the named
    scenarios without a prediction). Raises InvalidPredictionsError listing every problem.
    """
    found: dict[str, list[str]] = defaultdict(list)
    counts: Counter[str] = Counter()

    def bad(kind: str, text: str) -> None:
        counts[kind] += 1
        if len(found[kind]) < MAX_EXAMPLES:
            found[kind].append(text)

    actionable = {sid: {a.instance_id for a in s.actionable} for sid, s in scenarios.items()}
    in_goal = {sid: {p.instance_id for p in s.goal} for sid, s in scenarios.items()}
    surfaces = {sid: set(s.surfaces) for sid, s in scenarios.items()}
    chosen: dict[str, dict[str, str]] = defaultdict(dict)
    first_row: dict[tuple[str, str], int] = {}
    answered: set[tuple[str, str]] = set()
    columns = [frame[c].tolist() for c in PREDICTION_COLUMNS]
    for n, (sid, iid, surface) in enumerate(zip(*columns), start=1):
        sid, iid, surface = _cell(sid), _cell(iid), _cell(surface)
        if sid is None or iid is None or surface is None:
            bad(EMPTY, f"row {n}")
            continue
        if sid not in scenarios:
            bad(UNKNOWN_SCENARIO, f"row {n} ({quoted(sid)})")
            continue
        if iid not in actionable[sid]:
            if iid in in_goal[sid]:
                bad(IN_PARTIAL, f"row {n} ({quoted(sid)}, {quoted(iid)})")
            else:
                bad(UNKNOWN_INSTANCE, f"row {n} ({quoted(sid)}, {quoted(iid)})")
            continue
        key = (sid, iid)
        answered.add(key)  # a refused surface is reported once, not again as a missing object
        if surface not in surfaces[sid]:
            bad(OUTSIDE_S_PLUS, f"row {n} ({quoted(sid)}, {quoted(iid)}, {quoted(surface)})")
            continue
        if key in first_row:
            bad(DUPLICATED, f"row {n} (same as row {first_row[key]}: {quoted(sid)}, {quoted(iid)})")
            continue
        first_row[key] = n
        chosen[sid][iid] = surface

    named = {_cell(s) for s in columns[0]} & set(scenarios)
    n_missing = 0
    for sid in sorted(named):
        for a in scenarios[sid].actionable:
            if (sid, a.instance_id) not in answered:
                n_missing += 1
                if not allow_missing:
                    bad(MISSING, f"({quoted(sid)}, {quoted(a.instance_id)})")
    if counts:
        raise InvalidPredictionsError(path, [Problem(k, counts[k], tuple(found[k])) for k in counts])
    return {sid: dict(chosen[sid]) for sid in sorted(named)}, n_missing


# ---------------------------------------------------------------- scoring


def score_in_full(scenario: Scenario, predicted: Mapping[str, str | None], split: str = "clean") -> ScenarioScore:
    """One scenario as the scorer reports it: the triplet (metrics.score_scenario), PARSEC's
    figures (parsec_metrics.parsec_scenario) and the seen / unseen counts (metrics.history_counts)."""
    return replace(score_scenario(scenario, predicted, split),
                   parsec=parsec_scenario(scenario, predicted), history=history_counts(scenario, predicted))


def _parsec_value(name: str) -> Value:
    return lambda s: None if s.parsec is None else getattr(s.parsec, name)


PARSEC_VALUES: dict[str, Value] = {name: _parsec_value(name) for name in PARSEC_METRICS}


# ---------------------------------------------------------------- the report


@dataclass(frozen=True)
class ScoreReport:
    """Scores of one predictions file. Tables: eval.report.documents.score_markdown; everything: `to_dict()` / `to_json()`."""

    predictions: str
    dataset: str
    variant: str
    allow_missing: bool
    n_scenarios: int  # scored (named by the predictions)
    n_scenarios_available: int  # in the dataset's clean + errors files
    n_missing_predictions: int  # actionable objects without a prediction, counted wrong
    overall: Triplet  # clean scenarios
    by_split: dict[str, Triplet]  # clean, errors, all
    by_profile: dict[str, Triplet]  # clean scenarios, macro over each profile's scenarios
    by_tercile: dict[str, Triplet]  # clean scenarios
    by_mode: dict[str, Triplet]  # every mode of both files
    parsec_overall: dict[str, float | None]  # PARSEC_METRICS, clean scenarios, profile-balanced
    parsec_by_profile: dict[str, dict[str, float | None]]  # clean scenarios, macro over each profile's
    history: dict[str, dict[str, float | int | None]]  # seen / unseen: accuracy and objects, pooled over clean
    n_by_split: dict[str, int]
    n_by_profile: dict[str, int]
    n_by_tercile: dict[str, int]
    n_by_mode: dict[str, int]
    scenarios: tuple[ScenarioScore, ...] = field(repr=False)
    profile_names: dict[str, str] = field(default_factory=dict, repr=False)

    @property
    def subset(self) -> bool:
        """True when the predictions name fewer scenarios than the dataset has."""
        return self.n_scenarios < self.n_scenarios_available

    def notes(self) -> list[str]:
        clean, errors = self.n_by_split.get("clean", 0), self.n_by_split.get("errors", 0)
        out = [f"Scored {self.n_scenarios} of {self.n_scenarios_available} scenarios (variant {self.variant}: "
               f"{clean} clean, {errors} corrupted)."]
        if self.subset:
            out.append("The predictions cover a subset of the dataset: only the scenarios they name are scored.")
        if self.n_missing_predictions:
            out.append(f"{self.n_missing_predictions} actionable objects had no prediction and count as wrong (allow_missing).")
        out.append("Overall, per-profile and per-tercile numbers use the clean scenarios; per-mode numbers and Table VI use both files.")
        return out

    def to_dict(self, per_scenario: bool = False) -> dict[str, object]:
        def table(d: Mapping[str, Triplet]) -> dict[str, dict[str, float | None]]:
            return {k: v.to_dict() for k, v in d.items()}

        out: dict[str, object] = {
            "predictions": self.predictions,
            "dataset": self.dataset,
            "variant": self.variant,
            "allow_missing": self.allow_missing,
            "n_scenarios": self.n_scenarios,
            "n_scenarios_available": self.n_scenarios_available,
            "subset": self.subset,
            "n_missing_predictions": self.n_missing_predictions,
            "overall": self.overall.to_dict(),
            "by_split": table(self.by_split),
            "by_profile": table(self.by_profile),
            "by_tercile": table(self.by_tercile),
            "by_mode": table(self.by_mode),
            "parsec": {"overall": self.parsec_overall, "by_profile": self.parsec_by_profile},
            "history": self.history,
            "counts": {
                "by_split": self.n_by_split,
                "by_profile": self.n_by_profile,
                "by_tercile": self.n_by_tercile,
                "by_mode": self.n_by_mode,
            },
            "notes": self.notes(),
        }
        if per_scenario:
            out["scenarios"] = [s.to_dict() for s in self.scenarios]
        return out

    def to_json(self, per_scenario: bool = False) -> str:
        return json.dumps(self.to_dict(per_scenario), indent=2, sort_keys=False, ensure_ascii=False) + "\n"

    def per_scenario_frame(self) -> pd.DataFrame:
        """One row per scored scenario (undefined metrics as NaN), for Parquet."""
        frame = pd.DataFrame([s.to_dict() for s in self.scenarios])
        return frame.astype({"pa_place": float, "pa_abs": float, **dict.fromkeys(PARSEC_METRICS, float)}) if len(frame) else frame


# ---------------------------------------------------------------- entry points


def build_report(
    scores: Sequence[ScenarioScore],
    *,
    predictions: str,
    dataset: str,
    variant: str,
    allow_missing: bool,
    n_available: int,
    n_missing: int,
    profile_names: Mapping[str, str] | None = None,
) -> ScoreReport:
    clean = [s for s in scores if s.split == "clean"]
    errors = [s for s in scores if s.split == "errors"]
    terciles = by_tercile(clean)
    modes = by_mode(scores)
    parsec = profile_table(clean, PARSEC_VALUES)
    return ScoreReport(
        predictions=predictions,
        dataset=dataset,
        variant=variant,
        allow_missing=allow_missing,
        n_scenarios=len(scores),
        n_scenarios_available=n_available,
        n_missing_predictions=n_missing,
        overall=aggregate(clean),
        by_split={"clean": aggregate(clean), "errors": aggregate(errors), "all": aggregate(scores)},
        by_profile=profile_means(clean),
        by_tercile=terciles,
        by_mode=modes,
        parsec_overall=over_profiles(parsec, PARSEC_METRICS),
        parsec_by_profile=parsec,
        history=pooled_history(clean),
        n_by_split={"clean": len(clean), "errors": len(errors), "all": len(scores)},
        n_by_profile=dict(sorted(Counter(s.profile_id for s in clean).items())),
        n_by_tercile={t: sum(s.complexity_tercile == t for s in clean) for t in terciles},
        n_by_mode={m: sum(s.mode == m for s in scores) for m in modes},
        scenarios=tuple(scores),
        profile_names=dict(profile_names or {}),
    )


def _strict_table(frame: pd.DataFrame) -> pa.Table:
    """A predictions frame as the columnar scorer reads it: n (row number from 1), sid, iid,
    surface, each cell as `_cell` reads it (an empty one is null); a categorical column's
    categories are read once."""

    def cells(column: pd.Series) -> pa.Array:
        if isinstance(column.dtype, pd.CategoricalDtype):
            categories = np.array([*map(_cell, column.cat.categories), None], dtype=object)
            return pa.array(categories[column.cat.codes.to_numpy()], pa.string())  # code -1 (NaN): the last, None
        return pa.array([_cell(v) for v in column.tolist()], pa.string())

    return _prediction_table(frame, cells)


def answer_table(frame: pd.DataFrame, run: int = 0) -> pa.Table:
    """A model's answer frame as it is (None or NaN: no answer), as the columnar scorer reads run `run`."""
    return _prediction_table(frame, lambda column: pa.array(column.astype(object), pa.string(), from_pandas=True), run)


def _prediction_table(frame: pd.DataFrame, cells, run: int = 0) -> pa.Table:
    return prediction_table(*(cells(frame[column]) for column in PREDICTION_COLUMNS), run=run)


def _checked(result: ColumnarScores, source: Path | str) -> ColumnarScores:
    if result.problems:
        raise InvalidPredictionsError(source, result.problems)
    return result


def reference_scores(
    scenarios: Mapping[str, Sequence[Scenario]], predictions: pd.DataFrame, source: Path | str, dataset: str,
    allow_missing: bool,
) -> ColumnarScores:
    """The pure-Python reference of the strict scorer: check_predictions, then score_in_full per
    named scenario (the tests' and bench/bench_score.py's yardstick for eval.columnar)."""
    by_id: dict[str, Scenario] = {}
    split_of: dict[str, str] = {}
    for split, rows in scenarios.items():
        for s in rows:
            if s.scenario_id in by_id:
                raise InputError(dataset or "<scenarios>", "scenario_id", f"scenario {quoted(s.scenario_id)} appears twice")
            by_id[s.scenario_id] = s
            split_of[s.scenario_id] = split
    chosen, n_missing = check_predictions(by_id, predictions, source, allow_missing)
    return ColumnarScores([score_in_full(by_id[sid], chosen[sid], split_of[sid]) for sid in chosen], n_missing, len(by_id), [])


def reference_answer_scores(scenarios: Mapping[str, Sequence[Scenario]], answers: pd.DataFrame) -> ColumnarScores:
    """The pure-Python reference of `score_answers`' scoring: every scenario, score_in_full."""
    answered = answers_by_scenario(answers)
    scores: list[ScenarioScore] = []
    missing = 0
    for split, rows in scenarios.items():
        for s in rows:
            predicted = answered.get(s.scenario_id, {})
            missing += sum(predicted.get(a.instance_id) is None for a in s.actionable)
            scores.append(score_in_full(s, predicted, split))
    return ColumnarScores(scores, missing, len(scores), [])


def score_frame(
    scenarios: Mapping[str, Sequence[Scenario]],
    predictions: pd.DataFrame,
    *,
    source: Path | str = "<predictions>",
    dataset: str = "",
    variant: str = DEFAULT_REDUCED,
    allow_missing: bool = False,
    profile_names: Mapping[str, str] | None = None,
    reference: bool = False,
) -> ScoreReport:
    """Score an in-memory predictions frame against {"clean": [...], "errors": [...]} scenarios
    (eval.columnar; `reference`: the pure-Python reference_scores)."""
    if reference:
        result = reference_scores(scenarios, predictions, source, dataset, allow_missing)
    else:
        result = _checked(score_batches(record_batches(scenarios), _strict_table(predictions), strict=True,
                                        allow_missing=allow_missing, where=dataset or "<scenarios>"), source)
    return _report(result, predictions=str(source), dataset=dataset, variant=variant, allow_missing=allow_missing,
                   profile_names=profile_names)


def _report(result: ColumnarScores, **facts) -> ScoreReport:
    return build_report(result.scores, n_available=result.n_available, n_missing=result.n_missing, **facts)


def answers_by_scenario(answers: pd.DataFrame) -> dict[str, dict[str, str]]:
    """{scenario_id: {instance_id: surface_id}} of a frame with PREDICTION_COLUMNS."""
    out: dict[str, dict[str, str]] = {}
    for sid, iid, surface in zip(*(answers[c].tolist() for c in PREDICTION_COLUMNS)):
        out.setdefault(sid, {})[iid] = surface
    return out


def score_answers(
    scenarios: Mapping[str, Sequence[Scenario]],
    answers: pd.DataFrame,
    *,
    label: str,
    dataset: str = "",
    variant: str = DEFAULT_REDUCED,
    profile_names: Mapping[str, str] | None = None,
    reference: bool = False,
) -> ScoreReport:
    """Every scenario of `scenarios` scored from a model's own answer rows (PREDICTION_COLUMNS):
    an actionable object without a row counts as wrong, the last row for an object wins
    (`apor eval`; files from outside go through the strict `score_frame`)."""
    if reference:
        result = reference_answer_scores(scenarios, answers)
    else:
        result = score_batches(record_batches(scenarios), answer_table(answers), strict=False, where=dataset or "<scenarios>")
    return answers_report(result, label=label, dataset=dataset, variant=variant, profile_names=profile_names)


def answers_report(result: ColumnarScores, *, label: str, dataset: str = "", variant: str = DEFAULT_REDUCED,
                   profile_names: Mapping[str, str] | None = None) -> ScoreReport:
    """The report of a model's answers scored (an object without an answer counts as wrong)."""
    return _report(result, predictions=label, dataset=dataset, variant=variant, allow_missing=True,
                   profile_names=profile_names)


def profile_names_of(dataset_dir: Path) -> dict[str, str]:
    """Display names from profiles.parquet when the dataset has it (id -> name); else none."""
    try:
        table = read_table(dataset_dir / "profiles.parquet", ["id", "name"])
    except InputError:  # absent, unreadable or without the columns: the ids are shown instead
        return {}
    return dict(zip(table.column("id").to_pylist(), table.column("name").to_pylist()))


def score_predictions(
    dataset_dir: Path | str,
    predictions_path: Path | str,
    variant: str = DEFAULT_REDUCED,
    allow_missing: bool = False,
    reference: bool = False,
) -> ScoreReport:
    """Score a predictions file (Parquet or CSV) on `dataset_dir/scenarios/<variant>/`, reading the
    scenario files batch by batch (eval.columnar). `reference`: today's pure-Python path, every
    scenario a record (bench/bench_score.py measures the two)."""
    dataset_dir, predictions_path = Path(dataset_dir), Path(predictions_path)
    facts = {"predictions": str(predictions_path), "dataset": str(dataset_dir), "variant": variant,
             "allow_missing": allow_missing, "profile_names": profile_names_of(dataset_dir)}
    if reference:
        scenarios = load_scenarios(dataset_dir, variant)
        frame = read_predictions(predictions_path, PredictionBounds.of(scenarios, variant))
        return _report(reference_scores(scenarios, frame, predictions_path, str(dataset_dir), allow_missing), **facts)
    files = scenario_files(dataset_dir, variant)
    # Every scenario file is opened and its columns checked before the predictions are read.
    opened = {split: read_batches(path, SCENARIO_COLUMNS, BATCH_SCENARIOS) for split, path in files.items()}
    frame = read_predictions(predictions_path, PredictionBounds.of_files(files, variant))
    batches = ((split, batch) for split, tables in opened.items() for batch in tables)
    result = score_batches(batches, _strict_table(frame), strict=True, allow_missing=allow_missing,
                           where=str(dataset_dir))
    return _report(_checked(result, predictions_path), **facts)
