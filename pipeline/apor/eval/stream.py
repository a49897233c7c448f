"""`apor eval` in bounded memory (issue 21): the scenarios read a batch at a time, the models that
answer a scenario from that scenario alone (models.base.ScenarioModel: majority, random) run on
each batch, and every run of the evaluation (one model, one seed) scored in one pass of
eval.columnar's BatchScorer.

    source = ScenarioSource.open(dataset_dir, variant, limit)   # files checked, scenarios counted
    scored = score_runs(source, streamed, whole)                 # runs and their ColumnarScores

A scoring batch (BATCH_SCENARIOS rows) is read as Arrow, checked (dataset.check_scenario_table),
answered by each streamed model on its columns (ScenarioModel.answer_table), and scored once for
every run; a run's answers are kept dictionary-encoded (a few bytes an answer), its scores as one small
ScenarioScore per scenario. So memory follows a batch, not the dataset: no Scenario record, no
Python object per answer. A model that needs every scenario at once (PEM trains on histories,
the LLM models batch their prompts) answers through EvalContext.answers on the records
(`ScenarioSource.records`, read when first asked for), and its answers are scored in the same pass.

A run's answers are those `predict` gives on the records (the answer of a ScenarioModel depends
on its scenario and the seed alone), and its scores those of eval.score.score_answers:
tests/unit/eval/test_stream.py holds both to the pure-Python reference to 1e-12.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from apor.dataset import check_scenario_table, read_scenario_tables, read_table, scenario_records
from apor.errors import InputError
from apor.eval.columnar import BATCH_SCENARIOS, BatchScorer, ColumnarScores, prediction_table
from apor.eval.models.base import ModelRun, ScenarioModel
from apor.eval.score import PREDICTION_COLUMNS, answer_table, scenario_files
from apor.models import Scenario

#: The fewest scenarios a scoring batch holds, however many runs it scores.
MIN_BATCH_ROWS = 1_024
#: (run, scenario) pairs a scoring batch holds: the scorer's tables grow with the runs scored at
#: once, so a pass over six runs reads smaller batches (measured at 10x: 2,048-row batches of six
#: runs peak at 0.90 GB, 8,192-row ones at 1.31 GB).
BATCH_PAIRS = 12_288

#: The columns the kept targets are chosen from (checked free of nulls first).
ID_COLUMNS = ("profile_id", "target_arrangement_id")

#: A run of an evaluation: (model, seed), seed None for a model whose answers ignore the seed.
RunKey = tuple[str, "int | None"]


def first_targets(pairs: Iterable[tuple[str, str]], limit: int) -> set[str]:
    """The first `limit` target arrangements of the (profile_id, target_arrangement_id) `pairs`
    in profile-interleaved order: the first target of every profile, then the second of every
    profile, ..., targets sorted by id within a profile."""
    targets: dict[str, set[str]] = {}
    for profile, target in pairs:
        targets.setdefault(profile, set()).add(target)
    queues = [sorted(targets[p]) for p in sorted(targets)]
    order = [q[i] for i in range(max(map(len, queues), default=0)) for q in queues if i < len(q)]
    return set(order[:limit])


def _id_array(ids: frozenset[str] | None) -> pa.Array | None:
    """The kept target ids as an Arrow value set for pc.is_in (None: every target is kept)."""
    return None if ids is None else pa.array(sorted(ids), pa.string())


@dataclass(frozen=True)
class ScenarioSource:
    """The scenario files of one variant (split -> file) and which targets an evaluation keeps
    (None: all), with the kept scenarios counted: what `apor eval` reads, without its records."""

    files: dict[str, Path]
    keep: frozenset[str] | None
    counts: dict[str, int]  # split -> kept scenarios
    n_targets: int

    @classmethod
    def open(cls, dataset_dir: Path | str, variant: str, limit: int | None) -> ScenarioSource:
        """Each file opened and its columns checked (InputError naming the file), its two id
        columns checked free of nulls (InputError naming the file, the field and the first null
        row) and the kept scenarios counted from them, before any model runs."""
        files = scenario_files(dataset_dir, variant)
        for path in files.values():
            read_scenario_tables(path)  # checked now; its rows are read batch by batch later
        ids = {split: read_table(path, list(ID_COLUMNS)) for split, path in files.items()}
        for split, table in ids.items():  # before the targets are chosen: a null id cannot be sorted
            for name in ID_COLUMNS:
                if table[name].null_count:
                    row = pc.index(pc.is_null(table[name]), True).as_py()
                    raise InputError(files[split], name, f"row {row}: {name} is null")
        keep = None
        if limit is not None:
            pairs = (pair for t in ids.values() for pair in zip(t["profile_id"].to_pylist(), t["target_arrangement_id"].to_pylist()))
            keep = frozenset(first_targets(pairs, limit))
        counts, targets = {}, set()
        kept = _id_array(keep)
        for split, table in ids.items():
            column = table["target_arrangement_id"]
            if kept is not None:
                column = column.filter(pc.is_in(column, value_set=kept))
            counts[split] = len(column)
            targets.update(pc.unique(column).to_pylist())
        return cls(files, keep, counts, len(targets))

    def tables(self, batch_rows: int = BATCH_SCENARIOS) -> Iterator[tuple[str, pa.Table, np.ndarray]]:
        """(split, batch of at most `batch_rows` kept scenarios, each one's row number in its
        file), file by file. Every row is checked (dataset.check_scenario_table: InputError naming
        the file and the row), a row of a target the evaluation drops too, as the whole file was
        before --limit streamed."""
        kept = _id_array(self.keep)
        for split, path in self.files.items():
            start = 0
            for table in read_scenario_tables(path, batch_rows):
                rows = np.arange(start, start + table.num_rows)
                start += table.num_rows
                check_scenario_table(table, path, rows.tolist())
                if kept is not None:
                    mask = pc.is_in(table["target_arrangement_id"], value_set=kept)
                    table, rows = table.filter(mask), rows[mask.to_numpy(zero_copy_only=False)]
                if table.num_rows:
                    yield split, table, rows

    def records(self) -> dict[str, list[Scenario]]:
        """{"clean": [...], "errors": [...]}: the kept scenarios as validated records (the input of
        a model that needs every scenario at once)."""
        out: dict[str, list[Scenario]] = {split: [] for split in self.files}
        for split, table, rows in self.tables():
            out[split] += scenario_records(table, self.files[split], rows.tolist())
        return out


@dataclass
class _Answers:
    """One streamed run's answers so far: per scoring batch, its rows dictionary-encoded."""

    pieces: list[pa.Table] = field(default_factory=list)
    t_s: dict[str, float] = field(default_factory=dict)

    def run(self) -> ModelRun:
        """The run's answers as a frame of categorical columns (held once per distinct id)."""
        if not self.pieces:
            return ModelRun(pd.DataFrame({c: pd.Series(dtype=object) for c in PREDICTION_COLUMNS}), self.t_s)
        return ModelRun(pa.concat_tables(self.pieces).unify_dictionaries().to_pandas(), self.t_s)


@dataclass(frozen=True)
class ScoredRuns:
    """Every run of an evaluation with its scores (run -> ModelRun, run -> ColumnarScores)."""

    runs: dict[RunKey, ModelRun]
    scores: dict[RunKey, ColumnarScores]


def _answer_batch(models: Mapping[RunKey, tuple[ScenarioModel, int]], table: pa.Table,
                  answers: Mapping[RunKey, _Answers]) -> dict[RunKey, list[pa.Array]]:
    """Every streamed run's answers to one batch (checked), its seconds shared among the batch's scenarios."""
    ids = table["scenario_id"].to_pylist()
    out = {}
    for key, (model, seed) in models.items():
        started = time.perf_counter()
        out[key] = list(model.answer_table(table, seed))
        share = (time.perf_counter() - started) / len(ids)
        answers[key].t_s.update(zip(ids, itertools.repeat(share)))
    return out


def score_runs(
    source: ScenarioSource,
    streamed: Mapping[RunKey, tuple[ScenarioModel, int]],
    whole: Mapping[RunKey, ModelRun],
    *,
    where: str = "<scenarios>",
) -> ScoredRuns:
    """Answer every scenario of `source` with the `streamed` models (run -> the model and the
    seed it answers with) a batch at a time, and score those runs and the `whole` ones (run ->
    its answers, made on the records) in the same pass; runs in the order given, streamed first."""
    keys = [*streamed, *whole]
    number = {key: i for i, key in enumerate(keys)}
    given = [answer_table(run.predictions, number[key]) for key, run in whole.items()]
    answers = {key: _Answers() for key in streamed}
    with BatchScorer(pa.concat_tables(given) if given else None, list(number.values()), strict=False,
                     where=where) as scorer:
        for split, table, _rows in source.tables(max(MIN_BATCH_ROWS, min(BATCH_SCENARIOS, BATCH_PAIRS // max(1, len(keys))))):
            fresh = []  # the batch is checked (ScenarioSource.tables)
            for key, arrays in _answer_batch(streamed, table, answers).items():
                fresh.append(prediction_table(*arrays, run=number[key]))
                answers[key].pieces.append(pa.table({c: a.dictionary_encode() for c, a in zip(PREDICTION_COLUMNS, arrays)}))
            scorer.score(split, table, pa.concat_tables(fresh) if fresh else None)
        results = scorer.finish()
    runs = {**{key: a.run() for key, a in answers.items()}, **whole}
    return ScoredRuns({key: runs[key] for key in keys}, {key: results[number[key]] for key in keys})


__all__ = ["BATCH_PAIRS", "MIN_BATCH_ROWS", "RunKey", "ScenarioSource", "ScoredRuns", "first_targets", "score_runs"]
