"""`apollo-live` (ours, not the paper's): PEM where its margin is at least tau, the routed
objects asked of the LLM with the JSON CSLM's placement prompt for those objects only
(eval/apollo.py `run_apollo`). Built on the run's `pem` and JSON CSLM instances, so PEM trains
once and CSLM's summaries are shared with that baseline. Its tau is tuned by the offline sweep
for the paper's mechanism (`apollo`), not for this one."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import ClassVar

import pandas as pd

from apor.eval.apollo import ApolloRun, ApolloScenario, estimated_time, pem_decisions, routed_objects, run_apollo
from apor.eval.models.apollo import percent
from apor.eval.models.base import Model, ModelRun, RuntimeRow, mean_std, per_case
from apor.eval.models.cslm import CSLMModel, step_line
from apor.eval.score import PREDICTION_COLUMNS
from apor.models import Scenario
from apor.progress import progress_bar


class ApolloLiveModel(Model):
    name: ClassVar[str] = "apollo-live"
    label: ClassVar[str] = "APOLLO-live"
    needs_llm: ClassVar[bool] = True
    description: ClassVar[str] = ("ours: PEM where its margin p1 - p2 >= tau, the JSON CSLM's placement prompt "
                                  "for the other objects only")

    def __init__(self, context) -> None:
        super().__init__(context)
        self.pem, self.cslm = context.model("pem"), context.model(CSLMModel.name)
        self.runs: dict[int, ApolloRun] = {}

    async def predict(self, scenarios: Sequence[Scenario], seed: int) -> ModelRun:
        tau = self.context.config.tau
        pem = self.pem.trained(scenarios)
        decisions = pem_decisions(pem.frame, seed)
        n_routed = sum(bool(routed_objects(s, decisions.get(s.scenario_id, {}), tau)) for s in scenarios)
        stats = self.context.client.stats.as_dict
        with progress_bar(f"APOLLO-live seed {seed}", n_routed, stats, self.context.progress,
                          problem="unanswered") as advance:

            def done(r: ApolloScenario) -> None:
                if r.routed:  # the bar counts the scenarios that ask the LLM
                    record = r.placement.record if r.placement is not None else None
                    advance(r.placement is not None and not r.placement.ok,
                            cached=record is None or record.cached == record.requests)

            run = self.runs[seed] = await run_apollo(self.cslm.cslm, scenarios, decisions, seed=seed, tau=tau,
                                                     on_scenario=done)
        rows = [{"scenario_id": sid, "instance_id": iid, "surface_id": surface, "routed": iid in s.routed, "seed": seed}
                for sid, s in run.scenarios.items() for iid, surface in s.predictions.items() if surface is not None]
        frame = pd.DataFrame(rows, columns=[*PREDICTION_COLUMNS, "routed", "seed"])
        t_s = {sid: pem.t_forward.get(sid, 0.0) + t for sid, t in run.t_llm.items()}
        info = {"rho_obj": run.rho_obj, "rho_scen": run.rho_scen, "routed_objects": run.n_routed,
                "objects": run.n_objects, "failed_objects": run.failed_objects}
        return ModelRun(frame, t_s, {sid: len(s.routed) for sid, s in run.scenarios.items()}, info)

    def runtime(self, runs: Mapping[int, ModelRun]) -> list[RuntimeRow]:
        rows = []
        cslm_run, pem_run = self.cslm.run, self.pem.run
        if cslm_run is not None and pem_run is not None:
            t_pem, t_cslm = per_case(pem_run.t_forward), per_case(cslm_run.t_standalone)
            estimate = mean_std([estimated_time(t_pem, self.runs[s].rho_obj, t_cslm) for s in sorted(runs)])
            rows.append(RuntimeRow("apollo_live_estimated_s", "APOLLO-live (estimated)", *estimate,
                                   "t_PEM + rho_obj * t_CSLM, t_CSLM the JSON CSLM's full time per case"))
        measured = mean_std([per_case(runs[s].t_s) for s in sorted(runs)])
        rows.append(RuntimeRow("apollo_live_measured_s", "APOLLO-live (measured)", *measured,
                               "t_PEM + LLM latency of the routed scenarios' steps"))
        return rows

    def notes(self, runs: Mapping[int, ModelRun]) -> list[str]:
        ro = mean_std([self.runs[s].rho_obj for s in sorted(runs)])
        rs = mean_std([self.runs[s].rho_scen for s in sorted(runs)])
        tau = self.context.config.tau
        return [
            step_line("JSON CSLM and APOLLO-live together", self.cslm.cslm.stats.as_dict()),
            f"APOLLO-live asks the LLM about {percent(ro)} % of the actionable objects across {percent(rs)} % "
            f"of the scenarios (tau = {tau:g}, mean ± std over seeds).",
        ]
