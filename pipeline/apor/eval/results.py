"""What an evaluation returns, in the order it is made: the checked inputs (EvalInputs), the run
scored (ScoredEval: what eval.report renders and writes), then the final EvalResult (the scored
run plus the report's markdown and the files written) and, for the offline tau sweep,
SweepResult.

Contract: values only. Every class is frozen; nothing here runs a model, scores or writes (the
one read: EvalInputs.scenarios, the records, on first use).
eval.run builds them and eval.report.files renders a ScoredEval, so neither imports the other.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import pandas as pd

from apor.dataset import DatasetLayout
from apor.eval.config import EvalConfig
from apor.eval.layout import EvalLayout
from apor.eval.models import REGISTRY, ModelRun, RuntimeRow
from apor.eval.score import ScoreReport
from apor.eval.stream import ScenarioSource
from apor.models import Scenario


@dataclass(frozen=True)
class EvalInputs:
    """A checked evaluation: the dataset, its chosen scenarios (the files and which targets, not
    records), the models in table order, and the dataset's scenario rule (its manifest's
    config.scenario_rule: apor or parsec). The records are read only when first asked for
    (`scenarios`), by a model that needs every scenario at once."""

    dataset: DatasetLayout
    variant: str
    source: ScenarioSource
    models: list[str]
    scenario_rule: str = "apor"

    @cached_property
    def scenarios(self) -> dict[str, list[Scenario]]:
        """split -> the chosen scenarios as records (read once, on first use)."""
        return self.source.records()

    @property
    def parsec(self) -> bool:
        """A PARSEC dataset (`apor import parsec`): its report shows Table II."""
        return self.scenario_rule == "parsec"

    @property
    def all_scenarios(self) -> list[Scenario]:
        return [s for rows in self.scenarios.values() for s in rows]

    @property
    def needs_llm(self) -> bool:
        return any(REGISTRY[m].needs_llm for m in self.models)

    def with_models(self, models: list[str]) -> EvalInputs:
        """These inputs with another model list (the run's and the models kept from the eval
        folder's earlier run, eval.kept), the records carried over when they were read."""
        other = dataclasses.replace(self, models=models)
        if "scenarios" in self.__dict__:  # cached_property's slot: the records are not read twice
            other.__dict__["scenarios"] = self.__dict__["scenarios"]
        return other

    @property
    def needs_parsec(self) -> bool:
        """A model sends PARSEC's prompt texts, so the run needs a PARSEC checkout."""
        return any(REGISTRY[m].needs_parsec for m in self.models)


@dataclass(frozen=True)
class ScoredEval:
    """An evaluation run and scored, before anything is written."""

    inputs: EvalInputs  # its models: this run's and the kept ones, in table order
    config: EvalConfig
    layout: EvalLayout | None  # None: evaluated in memory, nothing to write (apor.api.evaluate)
    runs: dict[str, dict[int, ModelRun]]  # model -> seed -> answers
    reports: dict[str, dict[int, ScoreReport]]  # model -> seed -> scores
    metrics: pd.DataFrame  # one row per (model, seed, scenario): eval.run.METRIC_COLUMNS
    summary: dict[str, object]  # what eval.json holds
    sweep: pd.DataFrame | None  # APOLLO's tau sweep (when PEM and CSLM both ran)
    runtime: list[RuntimeRow]  # the models' rows of Table IV
    notes: list[str]  # the models' own report lines
    kept: tuple[str, ...]  # models whose answers come from the eval folder's earlier run (eval.kept)
    replaced: str | None  # how the folder's earlier run differed, when this run replaces it (eval.kept)

    @property
    def report_path(self) -> Path | None:
        return None if self.layout is None else self.layout.report


@dataclass(frozen=True)
class EvalResult(ScoredEval):
    """A finished evaluation: the scored run, the report's markdown, every file written (the
    manifest last) and the earlier run's files removed (relative paths; eval.kept says when)."""

    markdown: str
    files: list[Path]
    removed: list[str]

    @classmethod
    def written(cls, scored: ScoredEval, markdown: str, files: list[Path], removed: list[str]) -> EvalResult:
        """`scored` with what eval.report.files.write_eval returned for it."""
        own = {f.name: getattr(scored, f.name) for f in dataclasses.fields(ScoredEval)}
        return cls(**own, markdown=markdown, files=files, removed=removed)


@dataclass(frozen=True)
class SweepResult:
    """The offline tau sweep: its rows, the best tau, sweep.md's text and the files written."""

    frame: pd.DataFrame
    best_tau: float
    markdown: str
    files: list[Path]


__all__ = ["EvalInputs", "EvalResult", "ScoredEval", "SweepResult"]
