"""`tidybot-random`: TidyBot-Random as PARSEC runs it (tidybot_core/, run_tidybot.py), on APOR with
UNPLACED offered.

One demonstration of the history is drawn per (user, target) from the config's seed
(`tidybot.seed`, PARSEC's 42) and recorded in eval.json (`demonstrations`: target -> the drawn
arrangement); every scenario of that target uses it. It is summarised with the TidyBot template
(the answer's first line), then each scenario's actionable objects, shuffled, are placed by a
code completion that does not show what is already placed. Both calls at temperature 0, top-p 1,
1024 tokens (PARSEC's code; the paper gives no sampling for it).

An object the completion leaves out or sends to no known receptacle has no prediction (counted
wrong). Its answers serve every seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

from apor.eval.codeform.parse import completion_pairs, first_line
from apor.eval.codeform.prompts import Demonstration, rules_messages, tidybot_placement_messages
from apor.eval.codeform.steps import ScenarioAnswer
from apor.eval.config import Sampling
from apor.eval.models.codeform import CodeFormModel
from apor.models import Scenario
from apor.seeding import derive_rng

SUMMARY, PLACE = "parsec_tidybot_summary", "parsec_tidybot_place"


def drawn_demonstration(scenario: Scenario, seed: int) -> int | None:
    """The index in `scenario.history` of the demonstration drawn for its (user, target): a
    function of (seed, user, target, the history's ids) only, so every scenario of a target
    draws the same one whatever the order. None for an empty history."""
    if not scenario.history_ids:
        return None
    ids = sorted(scenario.history_ids)
    chosen = derive_rng(seed, "tidybot-random", scenario.user_id, scenario.target_arrangement_id).choice(ids)
    return scenario.history_ids.index(chosen)


class TidyBotRandomModel(CodeFormModel):
    name: ClassVar[str] = "tidybot-random"
    label: ClassVar[str] = "TidyBot-Random"
    runtime_key: ClassVar[str] = "tidybot_random"
    description: ClassVar[str] = ("TidyBot-Random as PARSEC runs it: one random demonstration per (user, target) "
                                  "summarised -> a completion for the unplaced objects (UNPLACED offered)")

    def __init__(self, context) -> None:
        super().__init__(context)
        self.drawn: dict[str, str] = {}  # target_arrangement_id -> the drawn history arrangement

    def steps_seed(self) -> int:
        return self.context.config.tidybot.seed

    def sampling(self) -> Mapping[str, Sampling]:
        t = self.context.config.tidybot
        return {"summary": t.summary, "placement": t.placement}

    def run_info(self) -> dict[str, object]:
        return {"demonstrations": dict(sorted(self.drawn.items()))}

    async def scenario(self, scenario: Scenario) -> ScenarioAnswer:
        t, info = self.context.config.tidybot, self.context.surface_info
        keys: tuple[str, ...] = ()
        summary = ""
        index = drawn_demonstration(scenario, t.seed)
        if index is not None:
            self.drawn[scenario.target_arrangement_id] = scenario.history_ids[index]
            demo = Demonstration.of(scenario.history[index], scenario.surfaces, info, t.seed)
            answer = await self.steps.ask(SUMMARY, rules_messages(self.texts, demo), t.summary, scenario.scenario_id)
            summary, keys = first_line(answer.text or ""), (answer.record.key,)
        if not scenario.actionable:
            return ScenarioAnswer(scenario.scenario_id, {}, keys, 0)
        completion = tidybot_placement_messages(self.texts, scenario, summary, info, t.seed)
        return await self.placed(scenario, PLACE, completion, t.placement, keys,
                                 lambda text: completion_pairs(text, completion.first_label))


__all__ = ["PLACE", "SUMMARY", "TidyBotRandomModel", "drawn_demonstration"]
