"""The Python API for notebooks (docs/python.md): three functions, re-exported as `apor.load`,
`apor.score` and `apor.evaluate`.

    clean = apor.load("datasets/apor-mini")                                # a split, as a DataFrame
    scores = apor.score("datasets/apor-mini", predictions)                 # the report and its tables
    result = apor.evaluate("datasets/apor-mini", models=["majority"])      # in memory; out=... writes

`score` and `evaluate` are `apor score` and `apor eval` without the command line: the same scorer
and the same run (eval.run), their report as values (`Scores`, `Evaluation`) whose tables are
DataFrames. Nothing is written unless `out` is given. Errors are the commands' (AporError
subclasses: the file and the field named).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from apor.dataset import DatasetLayout
from apor.eval.config import DEFAULT_EVAL_CONFIG, load_eval_config
from apor.eval.metrics import METRICS, Triplet
from apor.eval.models import REGISTRY
from apor.eval.report.documents import score_markdown
from apor.eval.results import ScoredEval
from apor.eval.run import evaluate_in_memory, run_eval
from apor.eval.score import ScoreReport, load_scenarios, profile_names_of, score_frame, score_predictions
from apor.loader import load
from apor.paper import PROFILE_NAMES


def _triplets(rows: dict[str, Triplet], counts: dict[str, int], index: str) -> pd.DataFrame:
    frame = pd.DataFrame([{index: key, "scenarios": counts.get(key, 0), **t.to_dict()} for key, t in rows.items()],
                         columns=[index, "scenarios", *METRICS])
    return frame.set_index(index).astype({m: float for m in METRICS})


@dataclass(frozen=True)
class Scores:
    """Predictions scored (`score`): the report (eval.score.ScoreReport) and its tables as
    DataFrames, the undefined figures NaN. Profile, tercile, PARSEC and history figures are of the
    clean scenarios, as in `apor score`; `modes` (Table VI's rows) covers both files."""

    report: ScoreReport
    overall: pd.Series  # Table III's Average: pa_mix, pa_place, pa_abs, the unweighted mean over profiles
    profiles: pd.DataFrame  # Table III: per profile id, its name, scenarios and the three metrics
    terciles: pd.DataFrame  # Table V: per complexity tercile
    modes: pd.DataFrame  # per scenario mode (placed5_correct, placed5_err2, ...): Table VI's figures
    parsec: pd.DataFrame  # PARSEC's SED, IPC, IGO, placement accuracy per profile
    history: pd.DataFrame  # objects seen / unseen in the history: accuracy and objects
    scenarios: pd.DataFrame  # one row per scored scenario
    markdown: str  # what `apor score` prints

    @classmethod
    def of(cls, report: ScoreReport, label: str = "predictions") -> Scores:
        names = {**PROFILE_NAMES, **report.profile_names}
        profiles = _triplets(report.by_profile, report.n_by_profile, "profile_id")
        profiles.insert(0, "name", [names.get(p, p) for p in profiles.index])
        parsec = pd.DataFrame.from_dict(report.parsec_by_profile, orient="index").rename_axis("profile_id")
        return cls(
            report=report,
            overall=pd.Series(report.overall.to_dict(), dtype=float),
            profiles=profiles,
            terciles=_triplets(report.by_tercile, report.n_by_tercile, "tercile"),
            modes=_triplets(report.by_mode, report.n_by_mode, "mode"),
            parsec=parsec.astype(float),
            history=pd.DataFrame.from_dict(report.history, orient="index").rename_axis("objects_in_history"),
            scenarios=report.per_scenario_frame(),
            markdown=score_markdown(report, label=label),
        )


def score(dataset: str | Path, predictions: pd.DataFrame | str | Path, *, variant: str | None = None,
          allow_missing: bool = False) -> Scores:
    """Score predictions (a DataFrame with scenario_id, instance_id, surface_id, or a Parquet or
    CSV file) on the dataset's variant (default: its reduced one), as `apor score` does; refused
    predictions raise InvalidPredictionsError naming the first offending rows."""
    variant = variant or DatasetLayout.discover(dataset).reduced_variant
    if not isinstance(predictions, pd.DataFrame):
        report = score_predictions(dataset, predictions, variant=variant, allow_missing=allow_missing)
        return Scores.of(report, Path(predictions).stem)
    report = score_frame(load_scenarios(dataset, variant), predictions, source="<DataFrame>", dataset=str(dataset),
                         variant=variant, allow_missing=allow_missing, profile_names=profile_names_of(Path(dataset)))
    return Scores.of(report)


@dataclass(frozen=True)
class Evaluation:
    """Models evaluated (`evaluate`): the run (eval.results.ScoredEval, or EvalResult when written)
    and its figures as DataFrames."""

    run: ScoredEval
    metrics: pd.DataFrame  # one row per (model, seed, scenario): metrics.parquet's rows
    overall: pd.DataFrame  # Table III's Average per (model, seed): pa_mix, pa_place, pa_abs
    scores: dict[str, dict[int, Scores]]  # model -> seed -> its Scores
    predictions: dict[str, dict[int, pd.DataFrame]]  # model -> seed -> its answers
    files: list[Path]  # what was written (nothing without `out`)


def evaluate(dataset: str | Path, models: Sequence[str] | None = None, *, seeds: Sequence[int] | None = None,
             limit: int | None = None, tau: float | None = None, variant: str | None = None,
             config: str | Path = DEFAULT_EVAL_CONFIG, out: str | Path | None = None,
             progress: bool = False) -> Evaluation:
    """`apor eval` as a function: the eval config `config` (default: configs/eval.yaml here, else
    the bundled one) with any argument given overriding its field; the results in memory, and the
    eval folder written only when `out` names one (as `apor eval --out`)."""
    given = {"models": list(models) if models is not None else None, "seeds": list(seeds) if seeds is not None else None,
             "limit": limit, "tau": tau, "variant": variant}
    cfg = load_eval_config(config, {k: v for k, v in given.items() if v is not None})
    if out is None:
        run, files = evaluate_in_memory(dataset, cfg, progress=progress), []
    else:
        written = run_eval(dataset, cfg, out, progress=progress)
        run, files = written, written.files
    overall = pd.DataFrame(
        [{"model": m, "seed": seed, **r.overall.to_dict()} for m, by_seed in run.reports.items() for seed, r in by_seed.items()],
        columns=["model", "seed", *METRICS],
    ).set_index(["model", "seed"]).astype(float)
    return Evaluation(
        run=run, metrics=run.metrics, overall=overall,
        scores={m: {seed: Scores.of(r, f"{REGISTRY[m].label} seed {seed}") for seed, r in by_seed.items()}
                for m, by_seed in run.reports.items()},
        predictions={m: {seed: r.predictions for seed, r in by_seed.items()} for m, by_seed in run.runs.items()},
        files=files,
    )


__all__ = ["Evaluation", "Scores", "evaluate", "load", "score"]
