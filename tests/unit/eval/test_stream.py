"""`apor eval` streamed (eval.stream): the models that answer a scenario alone (majority, random)
answer batch by batch on the scenarios' columns, every run is scored in one pass of eval.columnar, and each
figure equals the pure-Python reference (eval.metrics, eval.parsec_metrics) on the records to
1e-12; the answers equal `predict` on the records; a model that needs every scenario at once is
scored in the same pass; a bad row is refused with one line naming the file and the row."""

from __future__ import annotations

import asyncio
import shutil
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from support.dataset_fixtures import write_dataset
from unit.eval.test_columnar import assert_same
from unit.eval.test_score import _dataset

from apor.errors import InputError
from apor.eval import stream
from apor.eval.config import EvalConfig
from apor.eval.models import REGISTRY, EvalContext, Model, ModelRun
from apor.eval.models.base import by_object, timed_per_scenario
from apor.eval.run import check_inputs, run_eval, score_every_run
from apor.eval.score import load_scenarios, score_answers
from apor.models import UNPLACED

SEEDS = [42, 43]


class HalfModel(Model):
    """A model of the other kind (answers every scenario at once, `predict` only): it abstains on
    the first actionable object of each scenario and leaves the others unanswered."""

    name, label, description = "half", "Half", "test model: abstains on one object a scenario"
    seeded = False

    async def predict(self, scenarios, seed):
        t_s: dict[str, float] = {}
        with timed_per_scenario(scenarios, t_s):
            frame = by_object(lambda s: [(s.actionable[0].instance_id, UNPLACED)], scenarios)
        return ModelRun(frame, t_s)


def _reference_reports(dataset: Path, config: EvalConfig, names=("majority", "random"), targets=None):
    """model -> seed -> (answers made by `predict` on the records of `targets` (None: all), the
    reference's report of them)."""
    scenarios = {split: [s for s in rows if targets is None or s.target_arrangement_id in targets]
                 for split, rows in load_scenarios(dataset).items()}
    records = [s for rows in scenarios.values() for s in rows]
    context = EvalContext(config, REGISTRY)
    out = {}
    for name in names:
        for seed in config.seeds:
            run = asyncio.run(context.model(name).predict(records, seed if REGISTRY[name].seeded else config.seeds[0]))
            label = f"{REGISTRY[name].label} seed {seed}"
            out.setdefault(name, {})[seed] = (run.predictions, score_answers(scenarios, run.predictions, label=label,
                                                                              dataset=str(dataset), reference=True))
    return out


def _same_answers(streamed: pd.DataFrame, records: pd.DataFrame) -> None:
    assert streamed.astype(str).reset_index(drop=True).equals(records.astype(str).reset_index(drop=True))


#: The synthetic world's first three targets in profile-interleaved order: the first (by id) of
#: each of its three profiles; they hold scenarios of both files.
FIRST_THREE = {"cluttercore-1-kitchen-a0", "lowreach-1-kitchen-a0", "room-1-kitchen-a0"}


@pytest.mark.parametrize(("limit", "targets"), [(None, None), (3, FIRST_THREE)])
def test_streamed_runs_score_as_the_reference_on_records(synthetic_dataset, limit, targets, monkeypatch):
    monkeypatch.setattr(stream, "MIN_BATCH_ROWS", 3)  # several scoring batches per file
    monkeypatch.setattr(stream, "BATCH_PAIRS", 14)
    config = EvalConfig(models=["majority", "random"], seeds=SEEDS, limit=limit)
    inputs = check_inputs(synthetic_dataset, config)
    context = EvalContext(config, REGISTRY)
    runs, reports = score_every_run(inputs, config, context, {})
    want = _reference_reports(synthetic_dataset, config, targets=targets)
    assert all(want["majority"][SEEDS[0]][1].scenarios), "the kept targets hold scenarios"
    assert list(reports) == ["random", "majority"]  # table order
    for name, by_seed in want.items():
        for seed, (answers, reference) in by_seed.items():
            _same_answers(runs[name][seed].predictions, answers)
            assert_same(reports[name][seed], reference)
            assert set(runs[name][seed].t_s) == {s.scenario_id for s in reference.scenarios}
    assert "scenarios" not in inputs.__dict__, "the streamed path reads no record"


def test_a_model_of_every_scenario_at_once_is_scored_in_the_same_pass(tmp_path, monkeypatch):
    """The hand-made dataset (swapped twins, a corrupted pair): majority streamed and a `predict`
    model whose answers leave objects out, scored together, each as the reference scores it."""
    monkeypatch.setitem(REGISTRY, HalfModel.name, HalfModel)
    dataset = _dataset(tmp_path)
    config = EvalConfig(models=["majority", "half"], seeds=SEEDS)
    result = run_eval(dataset, config, tmp_path / "out", progress=False)
    want = _reference_reports(dataset, config, names=("majority", "half"))
    for name in ("majority", "half"):
        for seed in SEEDS:
            assert_same(result.reports[name][seed], want[name][seed][1])
    assert result.reports["half"][SEEDS[0]].n_missing_predictions > 0
    written = pd.read_parquet(tmp_path / "out" / "predictions" / "majority.parquet")
    _same_answers(written, want["majority"][SEEDS[0]][0])
    metrics = pd.read_parquet(tmp_path / "out" / "metrics.parquet")
    for name in ("majority", "half"):
        for seed in SEEDS:
            mine = metrics[(metrics["model"] == name) & (metrics["seed"] == seed)]
            expected = pd.DataFrame([s.to_dict() for s in want[name][seed][1].scenarios])
            for column in ("pa_mix", "pa_place", "pa_abs", "sed", "ipc", "igo", "placement_accuracy", "n_seen", "correct_unseen"):
                assert mine[column].astype(float).tolist() == pytest.approx(expected[column].astype(float).tolist(), abs=1e-12, nan_ok=True)


def _set_row(path: Path, column: str, row: int, value) -> None:
    """Rewrite the Parquet file at `path` with `value` in `column` at `row`."""
    table = pq.read_table(path)
    values = table[column].to_pylist()
    values[row] = value
    index = table.schema.get_field_index(column)
    declared = table.schema.field(index).with_nullable(True)  # the exporter declares ids non-nullable
    pq.write_table(table.set_column(index, declared, pa.array(values, declared.type)), path)


# limit 1 keeps cluttercore-1-kitchen-a0 alone, which has no row in errors.parquet: the bad row
# is of a target the evaluation drops, and is refused all the same.
@pytest.mark.parametrize("limit", [None, 1])
def test_a_bad_row_is_refused_naming_the_file_and_the_row_and_nothing_is_written(tmp_path, limit):
    dataset = write_dataset(tmp_path / "world").path
    path = dataset / "scenarios" / "reduced40" / "errors.parquet"
    _set_row(path, "room", 1, "garage")
    out = tmp_path / "out"
    with pytest.raises(InputError) as caught:
        run_eval(dataset, EvalConfig(models=["majority"], seeds=SEEDS, limit=limit), out, progress=False)
    assert caught.value.path == path and caught.value.message.startswith("row 1: ") and "garage" in caught.value.message
    assert not out.exists()


@pytest.mark.parametrize("field", ["target_arrangement_id", "profile_id"])
def test_a_null_id_is_refused_with_a_limit_naming_the_file_the_field_and_the_row(tmp_path, field):
    """The ids choose the kept targets, so they are checked before any is chosen (a null one
    sorted among the others was a TypeError)."""
    dataset = write_dataset(tmp_path / "world").path
    path = dataset / "scenarios" / "reduced40" / "errors.parquet"
    _set_row(path, field, 3, None)
    out = tmp_path / "out"
    with pytest.raises(InputError) as caught:
        run_eval(dataset, EvalConfig(models=["majority"], seeds=SEEDS, limit=2), out, progress=False)
    assert (caught.value.path, caught.value.field, caught.value.message) == (path, field, f"row 3: {field} is null")
    assert not out.exists()


def test_a_scenario_file_of_another_type_is_refused_before_any_model_runs(tmp_path):
    dataset = write_dataset(tmp_path / "world").path
    path = dataset / "scenarios" / "reduced40" / "clean.parquet"
    table = pq.read_table(path)
    pq.write_table(table.set_column(table.schema.get_field_index("surfaces"), "surfaces",
                                    pa.array([",".join(v) for v in table["surfaces"].to_pylist()])), path)
    with pytest.raises(InputError) as caught:
        check_inputs(dataset, EvalConfig(models=["majority"]))
    assert caught.value.path == path and caught.value.field == "surfaces"
    shutil.rmtree(tmp_path / "world")
