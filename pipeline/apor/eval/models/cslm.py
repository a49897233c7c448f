"""`cslm-json`: our own CSLM design (eval/cslm.py), not PARSEC's: ContextSortLM's three steps
(rules per demonstration, a merged summary, one placement call) as prose prompts over surface
ids, JSON answers under a response schema (the placement is the keyed enum schema of S+,
UNPLACED included), an abstention list in the summary and re-prompts of a refused answer. It is
sturdier than PARSEC's code-form `cslm` on small models (a grammar-constrained answer is always
a valid one). It runs once: its answers serve every seed (a rerun reads them from the response
cache). APOLLO-live routes its low-margin objects to this model's placement prompt."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import ClassVar

from apor.eval.cslm import CSLM, PLACE, CSLMRun, run_cslm
from apor.eval.models.base import Model, ModelRun, RuntimeRow, per_case, prediction_frame
from apor.models import Scenario
from apor.progress import progress_bar


class CSLMModel(Model):
    name: ClassVar[str] = "cslm-json"
    label: ClassVar[str] = "CSLM-JSON"
    needs_llm: ClassVar[bool] = True
    seeded: ClassVar[bool] = False
    description: ClassVar[str] = ("ours: CSLM's steps as JSON answers under a schema (ids, an abstention list, "
                                  "re-prompts); sturdier on small models")

    def __init__(self, context) -> None:
        super().__init__(context)
        client = context.client
        self.cslm = CSLM(client, client.settings, context.config.cslm, context.prompts,
                         context.surface_info, context.object_info)
        self.run: CSLMRun | None = None

    async def predict(self, scenarios: Sequence[Scenario], seed: int) -> ModelRun:
        if self.run is None:
            plan = self.cslm.plan(scenarios)
            stats = self.context.client.stats.as_dict
            with progress_bar(self.label, sum(plan.values()), stats, self.context.progress, problem="unanswered") as advance:
                # A failed placement leaves objects without an answer; a failed rules or merge step
                # does not (the summary falls back), so only placements count as unanswered.
                self.cslm.on_step = lambda record: advance(record.step == PLACE and not record.ok,
                                                           cached=record.cached == record.requests)
                self.run = await run_cslm(self.cslm, scenarios)
            self.cslm.on_step = None
        rows = [(sid, iid, surface) for sid, p in self.run.predictions.items()
                for iid, surface in p.predictions.items() if surface is not None]
        return ModelRun(prediction_frame(rows), self.run.t_amortised,
                        info={"failed_scenarios": self.run.failed_scenarios, "steps": self.run.stats},
                        t_full=self.run.t_standalone)

    def runtime(self, runs: Mapping[int, ModelRun]) -> list[RuntimeRow]:
        assert self.run is not None
        return [
            RuntimeRow("cslm_json_s", self.label, per_case(self.run.t_standalone), None,
                       "every step the scenario needs, in full (rules of each demonstration, merge, placement)"),
            RuntimeRow("cslm_json_amortised_s", f"{self.label} (amortised)", per_case(self.run.t_amortised), None,
                       "LLM latency of its steps; shared rules/merge split among the scenarios using them"),
        ]

    def notes(self, runs: Mapping[int, ModelRun]) -> list[str]:
        assert self.run is not None
        n = len(self.run.predictions)
        requests = sum(self.run.stats["requests"].values())  # type: ignore[union-attr]
        c = self.context.config.cslm
        return [
            step_line(self.label, self.run.stats),
            f"{self.label}: {requests / n:.2f} LLM requests per scenario (rules and merges shared), "
            f"{self.run.wall_s / n:.3g} s wall time per scenario in this run "
            "(cache hits cost no wall time; the runtime table uses request latencies).",
            f"{self.label} sampling: " + "; ".join(
                f"{step} temperature {s.temperature:g}, top-p {s.top_p:g}, max tokens {s.max_tokens}"
                for step, s in (("rules", c.rules), ("summary", c.summary), ("placement", c.placement))
            ) + " (the paper: 0 / 1 for rule extraction, 1 / 1 for the summary and placement, 2048 tokens).",
        ]


def step_line(label: str, c: Mapping[str, Mapping[str, int]]) -> str:
    def counts(key: str) -> str:
        return ", ".join(f"{k.removeprefix('cslm_')} {v}" for k, v in c[key].items())

    return (f"{label}: steps {counts('steps')}; requests {counts('requests')} "
            f"(answered from the cache: {sum(c['cached'].values())}); re-prompts {sum(c['reprompts'].values())}; "
            f"failed steps {counts('failed')}; objects without an answer (counted wrong): {c['failed_objects']}.")
