"""`apollo`: APOLLO as the paper ran it (eval/apollo.py `route_fixed`): PEM's answer where its
margin is at least tau, else CSLM's answer from CSLM's fixed full-scene run. Built on the run's
`pem` and `cslm` answers (EvalContext.answers: the very answers their rows of the tables show),
so it trains nothing and makes no LLM request of its own; one answer per PEM seed, CSLM's fixed.

Runtime, the paper's estimate t_APOLLO = t_PEM + rho_obj * t_CSLM (Table IV) with t_CSLM CSLM's
full reasoning time per case (ModelRun.full_seconds: every step a scenario needs, in full), and
beside it the same estimate with CSLM's amortised time (shared steps split among the scenarios
that use them). Per scenario (metrics.parquet's t_s): t_PEM(s) + rho(s) * t_CSLM(s), rho(s) the
scenario's routed share of its actionable objects."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import ClassVar

import pandas as pd

from apor.eval.apollo import FixedRouting, estimated_time, pem_decisions, route_fixed
from apor.eval.models.base import Model, ModelRun, RuntimeRow, mean_std, per_case
from apor.eval.score import PREDICTION_COLUMNS, answers_by_scenario
from apor.models import Scenario

PEM, CSLM = "pem", "cslm"  # the registry names APOLLO is built on


class ApolloModel(Model):
    name: ClassVar[str] = "apollo"
    label: ClassVar[str] = "APOLLO"
    needs_llm: ClassVar[bool] = True  # through CSLM's run, which it needs
    needs_parsec: ClassVar[bool] = True  # CSLM's prompts are PARSEC's texts
    description: ClassVar[str] = ("PEM where its margin p1 - p2 >= tau, else CSLM's fixed full-scene answer "
                                  "(as the paper ran it; no LLM request of its own)")

    def __init__(self, context) -> None:
        super().__init__(context)
        self.routings: dict[int, FixedRouting] = {}
        self.inputs: dict[int, tuple[ModelRun, ModelRun]] = {}  # seed -> (PEM's run, CSLM's run)

    async def predict(self, scenarios: Sequence[Scenario], seed: int) -> ModelRun:
        pem = await self.context.answers(PEM, scenarios, seed)
        cslm = await self.context.answers(CSLM, scenarios, seed)
        routing = self.routings[seed] = route_fixed(scenarios, pem_decisions(pem.predictions, seed),
                                                    answers_by_scenario(cslm.predictions), self.context.config.tau)
        self.inputs[seed] = (pem, cslm)
        rows = [{"scenario_id": sid, "instance_id": iid, "surface_id": surface,
                 "routed": iid in routing.routed[sid], "seed": seed}
                for sid, answers in routing.predictions.items() for iid, surface in answers.items() if surface is not None]
        frame = pd.DataFrame(rows, columns=[*PREDICTION_COLUMNS, "routed", "seed"])
        t_cslm = cslm.full_seconds
        t_s = {sid: pem.t_s.get(sid, 0.0) + len(routed) / routing.n_actionable[sid] * t_cslm.get(sid, 0.0)
               for sid, routed in routing.routed.items()}
        info = {"rho_obj": routing.rho_obj, "rho_scen": routing.rho_scen, "routed_objects": routing.n_routed,
                "objects": routing.n_objects}
        return ModelRun(frame, t_s, {sid: len(r) for sid, r in routing.routed.items()}, info)

    def runtime(self, runs: Mapping[int, ModelRun]) -> list[RuntimeRow]:
        def estimate(cslm_seconds) -> tuple[float | None, float | None]:
            values = []
            for seed in sorted(runs):
                pem, cslm = self.inputs[seed]
                t_pem, t_cslm = per_case(pem.t_s), per_case(cslm_seconds(cslm))
                values.append(None if t_pem is None or t_cslm is None
                              else estimated_time(t_pem, self.routings[seed].rho_obj, t_cslm))
            return mean_std(values)

        return [
            RuntimeRow("apollo_estimated_s", "APOLLO (estimated)", *estimate(lambda run: run.full_seconds),
                       "t_PEM + rho_obj * t_CSLM, t_CSLM CSLM's full reasoning time per case (the paper's)"),
            RuntimeRow("apollo_estimated_amortised_s", "APOLLO (estimated, amortised t_CSLM)",
                       *estimate(lambda run: run.t_s),
                       "t_PEM + rho_obj * t_CSLM, CSLM's shared steps split among the scenarios using them"),
        ]

    def notes(self, runs: Mapping[int, ModelRun]) -> list[str]:
        ro = mean_std([self.routings[s].rho_obj for s in sorted(runs)])
        rs = mean_std([self.routings[s].rho_scen for s in sorted(runs)])
        return [f"APOLLO routes {percent(ro)} % of the actionable objects across {percent(rs)} % of the scenarios "
                f"to CSLM's fixed answers (tau = {self.context.config.tau:g}, mean ± std over PEM seeds)."]


def percent(mean_and_std: tuple[float | None, float | None]) -> str:
    mean, std = mean_and_std
    if mean is None:
        return "–"
    return f"{mean * 100:.1f}" + (f" ± {std * 100:.1f}" if std else "")
