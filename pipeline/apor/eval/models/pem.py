"""`pem`, the registry's PEMModel: the personalized embedding model (the algorithm: eval/pem/),
every seed trained at once in padded batches; its forward time is measured on the first seed's
trained models (kept from that training), one problem at a time."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import pandas as pd

from apor.eval.models.base import Model, ModelRun, RuntimeRow, per_case
from apor.eval.pem import PEMConfig, build_problems, predict_one, predict_seeds_keeping_first
from apor.models import Scenario


@dataclass
class PEMRun:
    frame: pd.DataFrame  # predictions_frame of every seed: scenario_id, instance_id, surface_id, margin, probs, seed
    wall_s: float  # training + prediction, every seed
    t_forward: dict[str, float]  # scenario_id -> forward seconds (first seed's trained models)
    n_scenarios: int
    seeds: tuple[int, ...]

    @property
    def t_train_predict(self) -> float:
        """Training + prediction seconds per scenario and seed (amortised)."""
        return self.wall_s / (len(self.seeds) * self.n_scenarios) if self.n_scenarios else 0.0


def run_pem(scenarios: Sequence[Scenario], config: PEMConfig) -> PEMRun:
    """PEM for every seed of `config`, plus its forward time: with the first seed's trained models
    (kept from the same training), each problem's scenarios predicted alone, timed."""
    problems = build_problems(scenarios)
    start = time.perf_counter()
    frame, first_models = predict_seeds_keeping_first(problems, config)
    wall = time.perf_counter() - start
    t_forward: dict[str, float] = {}
    for model in first_models:
        t0 = time.perf_counter()
        predict_one(model)
        share = (time.perf_counter() - t0) / len(model.problem.queries)
        t_forward.update({q.scenario_id: share for q in model.problem.queries})
    return PEMRun(frame, wall, t_forward, len(scenarios), config.seeds)


class PEMModel(Model):
    name: ClassVar[str] = "pem"
    label: ClassVar[str] = "PEM"
    description: ClassVar[str] = "personalized embedding model, trained per (user, environment, target) on its history"

    def __init__(self, context) -> None:
        super().__init__(context)
        self.run: PEMRun | None = None

    def config(self) -> PEMConfig:
        c = self.context.config
        workers = {} if self.context.pem_workers is None else {"workers": self.context.pem_workers}
        return dataclasses.replace(PEMConfig(), **c.pem.model_dump(), seeds=tuple(c.seeds), **workers)

    def trained(self, scenarios: Sequence[Scenario]) -> PEMRun:
        """Every seed's predictions on `scenarios`, computed on first use (APOLLO shares them)."""
        if self.run is None:
            self.run = run_pem(scenarios, self.config())
        return self.run

    async def predict(self, scenarios: Sequence[Scenario], seed: int) -> ModelRun:
        run = self.trained(scenarios)
        frame = run.frame[run.frame["seed"] == seed].reset_index(drop=True)
        return ModelRun(frame, run.t_forward)

    def runtime(self, runs: Mapping[int, ModelRun]) -> list[RuntimeRow]:
        assert self.run is not None
        return [
            RuntimeRow("pem_forward_s", "PEM", per_case(self.run.t_forward), None,
                       "forward prediction (trained models, first seed)"),
            RuntimeRow("pem_train_predict_s", "PEM (train + predict)", self.run.t_train_predict, None,
                       "training from the history + prediction, per scenario and seed"),
        ]
