"""What the three code-form baselines (cslm, tidybot-random, apricot-ni; eval/codeform/) share as
registry models: they send PARSEC's own prompt texts (read from a PARSEC checkout: EvalContext.parsec_texts),
answer once for every seed (their sampling is the LLM's, their random
choices are seeded by the config), run `scenario()` on every scenario a few at a time, and report
the full and the amortised LLM time per case and their failures."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import ClassVar

from apor.eval.codeform.parse import assign
from apor.eval.codeform.prompts import Completion
from apor.eval.codeform.steps import CodeFormRun, ScenarioAnswer, TextSteps, run_scenarios
from apor.eval.config import Sampling
from apor.eval.models.base import Model, ModelRun, RuntimeRow, per_case, prediction_frame
from apor.models import Scenario
from apor.progress import progress_bar


class CodeFormModel(Model):
    """Subclasses set the class fields, `steps_seed()`, `sampling()` and `scenario()`."""

    needs_llm: ClassVar[bool] = True
    needs_parsec: ClassVar[bool] = True
    seeded: ClassVar[bool] = False
    runtime_key: ClassVar[str]  # the runtime rows' keys: <key>_s (full) and <key>_amortised_s

    def __init__(self, context) -> None:
        super().__init__(context)
        client = context.client
        self.steps = TextSteps(client, client.settings, self.steps_seed(),
                               share_samples=context.config.samples == "shared")
        self.texts = context.parsec_texts()
        self.run: CodeFormRun | None = None

    def steps_seed(self) -> int:
        """The master seed of the requests' seeds."""
        raise NotImplementedError

    def sampling(self) -> Mapping[str, Sampling]:
        """step -> its sampling, for the report's note."""
        raise NotImplementedError

    async def scenario(self, scenario: Scenario) -> ScenarioAnswer:
        raise NotImplementedError

    async def placed(self, scenario: Scenario, step: str, completion: Completion, sampling: Sampling,
                     keys: tuple[str, ...], pairs: Callable[[str], list[tuple[str, str]]]) -> ScenarioAnswer:
        """Ask the placement `completion`; each object gets the surface its pair names (none when the
        request got no answer or no pair names a surface for it)."""
        answer = await self.steps.ask(step, completion.messages, sampling, scenario.scenario_id)
        found = pairs(answer.text) if answer.text is not None else []
        return ScenarioAnswer(scenario.scenario_id, assign(found, completion.targets, completion.labels),
                              (*keys, answer.record.key), len(completion.targets))

    def run_info(self) -> dict[str, object]:
        """The model's own figures for eval.json, besides the step counters."""
        return {}

    async def predict(self, scenarios: Sequence[Scenario], seed: int) -> ModelRun:
        if self.run is None:
            with progress_bar(self.label, len(scenarios), self.context.client.stats.as_dict, self.context.progress,
                              problem="unanswered") as advance:

                async def one(s: Scenario) -> ScenarioAnswer:
                    answer = await self.scenario(s)
                    records = [self.steps.records[k] for k in answer.keys if k in self.steps.records]
                    advance(answer.unanswered > 0, cached=all(r.cached == r.requests for r in records))
                    return answer

                concurrency = max(self.context.client.settings.concurrency or 1, self.context.client.capacity)
                self.run = await run_scenarios(self.steps, scenarios, one, concurrency)
            self.run.info = {"steps": self.run.stats, "unanswered_objects": self.run.unanswered, **self.run_info()}
        return ModelRun(prediction_frame(self.run.rows), self.run.t_amortised, info=self.run.info, t_full=self.run.t_full)

    def runtime(self, runs: Mapping[int, ModelRun]) -> list[RuntimeRow]:
        assert self.run is not None
        return [
            RuntimeRow(f"{self.runtime_key}_s", self.label, per_case(self.run.t_full), None,
                       "every LLM step the scenario needs, in full (its full reasoning time)"),
            RuntimeRow(f"{self.runtime_key}_amortised_s", f"{self.label} (amortised)", per_case(self.run.t_amortised), None,
                       "LLM latency of its steps; steps shared by scenarios split among them"),
        ]

    def notes(self, runs: Mapping[int, ModelRun]) -> list[str]:
        assert self.run is not None
        n = max(1, len(self.run.answers))
        steps = "; ".join(f"{step} {c.get('requests', 0)} requests ({c.get('cached', 0)} from the cache, "
                          f"{c.get('failed', 0)} without an answer)" for step, c in self.run.stats.items())
        sampling = "; ".join(f"{step} temperature {s.temperature:g}, top-p {s.top_p:g}, max tokens {s.max_tokens}"
                             for step, s in self.sampling().items())
        requests = sum(c.get("requests", 0) for c in self.run.stats.values())
        return [
            f"{self.label}: {steps}; {requests / n:.2f} LLM requests per scenario (shared steps once), "
            f"{self.run.wall_s / n:.3g} s wall time per scenario in this run; actionable objects without an "
            f"answer (left out or sent to no known receptacle; counted wrong): {self.run.unanswered}.",
            f"{self.label} sampling: {sampling}; " + ("temperature-1 samples shared by the scenarios with the same "
                                                      "prompt (samples: shared)." if self.steps.share_samples else
                                                      "one sample per scenario of each temperature-1 step."),
        ]


__all__ = ["CodeFormModel"]
