"""`cslm`: ContextSortLM as PARSEC runs it (run_contextsortlm.py), on APOR with UNPLACED offered.

Per scenario: one TidyBot-template rule per demonstration (its answer's first line; temperature 0),
one merge of the rules into a `{category: [receptacles]}` summary (temperature 1; read as a
Python literal, else JSON; an unreadable answer gets PARSEC's one repair call, which asks for it
as JSON; if that fails too, the summary is the rules themselves), then one
placement code completion over the partial scene (temperature 1), parsed line by line.
A demonstration's rule (temperature 0) is shared by every scenario that needs it (memoised by
content); the merge, its repair and the placement are sampled once per scenario, as PARSEC
samples them (the eval config's `samples: shared` shares one merge among the scenarios with
the same rules and receptacles instead).

An actionable object the completion leaves out, names wrongly, or sends to a receptacle that is
no surface of the room has no prediction: the scorer counts it wrong (PARSEC would leave it on
its unplaced surface, which on APOR would read as a correct abstention whenever the goal is
UNPLACED). Its answers serve every seed (the paper: "CSLM predictions fixed").
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from typing import ClassVar

from apor.eval.codeform.parse import completion_pairs, first_line, merged_summary
from apor.eval.codeform.prompts import (
    Demonstration,
    merge_messages,
    merge_repair_messages,
    placement_messages,
    rules_messages,
    scene_labels,
)
from apor.eval.codeform.steps import ScenarioAnswer, content_key
from apor.eval.config import Sampling
from apor.eval.models.codeform import CodeFormModel
from apor.llm.errors import AnswerError
from apor.models import Scenario

RULES, MERGE, REPAIR, PLACE = "parsec_cslm_rules", "parsec_cslm_merge", "parsec_cslm_repair", "parsec_cslm_place"
#: PARSEC's repair call asks for JSON mode (any JSON object).
REPAIR_SCHEMA: dict = {"type": "object"}


class ContextSortLMModel(CodeFormModel):
    name: ClassVar[str] = "cslm"
    label: ClassVar[str] = "CSLM"
    runtime_key: ClassVar[str] = "cslm"
    description: ClassVar[str] = ("ContextSortLM as PARSEC runs it: a TidyBot rule per demonstration -> one "
                                  "{category: [receptacles]} summary -> a pick_and_place completion (UNPLACED offered)")

    def __init__(self, context) -> None:
        super().__init__(context)
        self.summary_fallbacks: set[str] = set()  # merge keys whose summary is the rules themselves

    def steps_seed(self) -> int:
        return self.context.config.cslm.seed

    def sampling(self) -> Mapping[str, Sampling]:
        c = self.context.config.cslm
        return {"rules": c.rules, "summary": c.summary, "placement": c.placement}

    def run_info(self) -> dict[str, object]:
        return {"summary_fallbacks": len(self.summary_fallbacks)}

    async def _rule(self, demo: Demonstration, scenario_id: str) -> tuple[str, str]:
        answer = await self.steps.ask(RULES, rules_messages(self.texts, demo), self.context.config.cslm.rules,
                                      scenario_id)
        return first_line(answer.text or ""), answer.record.key

    async def _merge(self, key: str, rules: list[str], receptacles: list[str],
                     scenario_id: str) -> tuple[str, tuple[str, ...]]:
        """The summary of `rules` and the keys of the requests it took."""
        if not rules:  # no demonstration gave a rule: nothing to merge, no request
            self.summary_fallbacks.add(key)
            return "", ()
        sampling = self.context.config.cslm.summary
        answer = await self.steps.ask(MERGE, merge_messages(self.texts, rules, receptacles), sampling, scenario_id)
        keys: tuple[str, ...] = (answer.record.key,)
        if answer.text is not None:
            try:
                return merged_summary(answer.text, sampling.max_tokens), keys
            except AnswerError:
                repair = await self.steps.ask(REPAIR, merge_repair_messages(self.texts, answer.text), sampling,
                                              scenario_id, REPAIR_SCHEMA)
                keys += (repair.record.key,)
                try:
                    return merged_summary(repair.text or "", sampling.max_tokens), keys
                except AnswerError:
                    pass
        self.summary_fallbacks.add(key)
        return " ".join(rules), keys

    async def scenario(self, scenario: Scenario) -> ScenarioAnswer:
        c, info = self.context.config.cslm, self.context.surface_info
        demos = [Demonstration.of(h, scenario.surfaces, info, c.seed) for h in scenario.history]
        sid = scenario.scenario_id
        ruled = await asyncio.gather(*(self._rule(d, sid) for d in demos))
        rules = [r for r, _ in ruled if r]
        receptacles = scene_labels(scenario, info).receptacles
        key = content_key(MERGE, rules, receptacles, *self.steps.sample_of(c.summary, sid))  # a merge and its repair
        summary, merge_keys = await self.steps.shared(key, lambda: self._merge(key, rules, receptacles, sid))
        keys = (*(k for _, k in ruled), *merge_keys)
        if not scenario.actionable:
            return ScenarioAnswer(scenario.scenario_id, {}, keys, 0)
        completion = placement_messages(self.texts, scenario, summary, info, c.seed)
        return await self.placed(scenario, PLACE, completion, c.placement, keys,
                                 lambda text: completion_pairs(text, completion.first_label))


__all__ = ["MERGE", "PLACE", "REPAIR", "RULES", "ContextSortLMModel"]
