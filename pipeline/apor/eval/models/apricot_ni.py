"""`apricot-ni`: APRICOT without queries as PARSEC runs it (run_apricot_noquery.py), on APOR with
UNPLACED offered as a location.

Per scenario (its own sample, as PARSEC draws it; shared per history with the eval config's
`samples: shared`), one preference call: the system prompt with the locations, one user turn per
demonstration with its final state; the answer is read as PARSEC reads it (a literal
`{"reasoning", "preference"}`). Per scenario, one planning call (the in-context examples in the
system turn, then the objects to place, the locations, the partial scene and the preference;
the `# Reflect / # Reasoning` header dropped, `pick_and_place` lines parsed). Both calls at
temperature 1, top-p 1, 2048 tokens (PARSEC's code; the paper gives no sampling for it).

PARSEC skips a scenario whose preference it cannot read. Here such a scenario stays in (so the
averages keep every scenario) with no prediction for its objects, counted wrong, and the
unreadable preferences are counted (`unreadable_preferences` in eval.json). An object the plan
leaves out or sends to no known location has no prediction either. Its answers serve every seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

from apor.eval.codeform.parse import plan_pairs, preference_of
from apor.eval.codeform.prompts import planning_messages, preference_messages
from apor.eval.codeform.steps import ScenarioAnswer
from apor.eval.config import Sampling
from apor.eval.models.codeform import CodeFormModel
from apor.llm.errors import AnswerError
from apor.models import Scenario

PREFERENCE, PLAN = "parsec_apricot_preference", "parsec_apricot_plan"


class APRICOTNIModel(CodeFormModel):
    name: ClassVar[str] = "apricot-ni"
    label: ClassVar[str] = "APRICOT-NI"
    runtime_key: ClassVar[str] = "apricot_ni"
    description: ClassVar[str] = ("APRICOT-NI as PARSEC runs it: one preference from the demonstrations' final "
                                  "states -> one plan of pick_and_place calls (UNPLACED offered)")

    def __init__(self, context) -> None:
        super().__init__(context)
        self.unreadable: set[str] = set()  # preference keys whose answer gave no preference

    def steps_seed(self) -> int:
        return self.context.config.apricot.seed

    def sampling(self) -> Mapping[str, Sampling]:
        a = self.context.config.apricot
        return {"preference": a.preference, "planning": a.planning}

    def run_info(self) -> dict[str, object]:
        return {"unreadable_preferences": len(self.unreadable)}

    async def scenario(self, scenario: Scenario) -> ScenarioAnswer:
        a, info = self.context.config.apricot, self.context.surface_info
        answer = await self.steps.ask(PREFERENCE, preference_messages(self.texts, scenario, info), a.preference,
                                      scenario.scenario_id)
        keys = (answer.record.key,)
        n = len(scenario.actionable)
        try:
            preference = preference_of(answer.text or "", a.preference.max_tokens)
        except AnswerError:
            self.unreadable.add(answer.record.key)
            return ScenarioAnswer(scenario.scenario_id, {}, keys, n)
        if not n:
            return ScenarioAnswer(scenario.scenario_id, {}, keys, 0)
        completion = planning_messages(self.texts, scenario, preference, info)
        return await self.placed(scenario, PLAN, completion, a.planning, keys, plan_pairs)


__all__ = ["PLAN", "PREFERENCE", "APRICOTNIModel"]
