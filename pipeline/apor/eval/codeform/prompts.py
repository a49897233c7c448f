"""The messages of PARSEC's three code-form baselines, from a scenario and the prompts/parsec_*.j2
templates (PARSEC's few-shot texts verbatim). Every builder is a pure function of its inputs:
the same scenario gives the same messages, hence the same cache key.

    CSLM            rules_messages (one per demonstration) -> merge_messages -> placement_messages
    TidyBot-Random  rules_messages (the one chosen demonstration) -> tidybot_placement_messages
    APRICOT-NI      preference_messages (every demonstration) -> planning_messages

What APOR adds to PARSEC's layouts: `UNPLACED` is the last receptacle everywhere (the action
space of the paper's APOR runs), so a demonstration's objects left unplaced appear as
`pick_and_place("<object>", "UNPLACED")` (TidyBot's and CSLM's summaries) or under "UNPLACED"
in a state (APRICOT), and a placement may answer it. Objects are grouped by surface in S+ order
and, where PARSEC shuffles them (within each surface of a summary or a CSLM scene, TidyBot's
objects to place), shuffled by `scene.shuffled` from the content and `seed`.

A tiny example (one shelf, a mug left out):

    objects = ["spatula", "mug"]
    receptacles = ["shelf top", "UNPLACED"]
    pick_and_place("spatula", "shelf top")
    pick_and_place("mug", "UNPLACED")
    # Summary:
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from apor.eval.codeform.scene import Labels, by_surface, call, open_call, quoted_list, shuffled, state
from apor.llm.prompts import PromptLibrary
from apor.models import UNPLACED, Placement, Scenario

Messages = list[dict[str, str]]


def _turn(role: str, content: str) -> dict[str, str]:
    return {"role": role, "content": content}


def _groups(placements: Sequence[Placement], surfaces: Sequence[str]) -> list[tuple[str, list[str]]]:
    """by_surface with UNPLACED last (S+ order otherwise)."""
    real = [s for s in surfaces if s != UNPLACED]
    groups = by_surface(placements, [*real, UNPLACED])
    return [g for g in groups if g[0] != UNPLACED] + [g for g in groups if g[0] == UNPLACED]


@dataclass(frozen=True)
class Demonstration:
    """One history arrangement in code form: its labels and its placement lines (objects shuffled
    within each surface)."""

    labels: Labels
    objects: list[str]  # labels, in the order of the lines
    lines: list[str]

    @classmethod
    def of(cls, placements: Sequence[Placement], surfaces: Sequence[str], surface_info: Mapping[str, str], seed: int) -> Demonstration:
        groups = _groups(placements, surfaces)
        labels = Labels.of([s for s, _ in groups], [p.instance_id for p in placements], surface_info)
        objects, lines = [], []
        for surface, ids in groups:
            for i in shuffled(ids, seed, "summary", surface):
                objects.append(labels.objects[i])
                lines.append(call(labels.objects[i], labels.surfaces[surface]))
        return cls(labels, objects, lines)


def rules_messages(prompts: PromptLibrary, demo: Demonstration) -> Messages:
    """TidyBot's summarisation prompt for one demonstration (one user turn ending `# Summary:`);
    its answer's first line is the rule (CSLM) or the summary (TidyBot-Random)."""
    text = prompts.render("parsec_tidybot_summary.j2", objects=quoted_list(demo.objects),
                          receptacles=quoted_list(demo.labels.receptacles), placements="\n".join(demo.lines))
    return [_turn("user", text)]


def merge_messages(prompts: PromptLibrary, rules: Sequence[str], receptacles: Sequence[str]) -> Messages:
    """CSLM's merge: system, the few-shot pair, then `{'rules':[...],'receptacles':[...]}`.

    The answer is read by parse.merged_summary."""
    return [
        _turn("system", prompts.render("parsec_cslm_merge_system.j2")),
        _turn("user", prompts.render("parsec_cslm_merge_example.j2")),
        _turn("assistant", prompts.render("parsec_cslm_merge_example_answer.j2")),
        _turn("user", prompts.render("parsec_cslm_merge_input.j2", rules=list(rules), receptacles=list(receptacles))),
    ]


def merge_repair_messages(prompts: PromptLibrary, answer: str) -> Messages:
    """PARSEC's second chance for a merge answer that is not a literal: "return this string in a
    JSON format", the answer as the user turn."""
    return [_turn("system", prompts.render("parsec_cslm_merge_repair.j2")), _turn("user", answer)]


@dataclass(frozen=True)
class Completion:
    """A placement prompt and what its answer is read against: the objects to place, in the
    order the prompt lists them (the first is the open call's)."""

    messages: Messages
    labels: Labels
    targets: list[str]  # instance ids

    @property
    def first_label(self) -> str:
        return self.labels.objects[self.targets[0]]


def scene_labels(scenario: Scenario, surface_info: Mapping[str, str]) -> Labels:
    """The labels of a scenario's scene: S+ and every object shown (placed and actionable)."""
    ids = [p.instance_id for p in scenario.partial] + [a.instance_id for a in scenario.actionable]
    return Labels.of(_surfaces(scenario), ids, surface_info)


def _surfaces(scenario: Scenario) -> list[str]:
    real = [s for s in scenario.surfaces if s != UNPLACED]
    extra = [p.surface_id for p in scenario.partial if p.surface_id not in real and p.surface_id != UNPLACED]
    return [*real, *dict.fromkeys(extra), UNPLACED]


def placement_messages(prompts: PromptLibrary, scenario: Scenario, summary: str, surface_info: Mapping[str, str],
                       seed: int) -> Completion:
    """CSLM's placement completion: the few-shot pair, then the summary, every object of the scene
    (placed ones first), the receptacles, the partial scene (shuffled within each surface) and
    the open call of the first actionable object (actionable objects in stored order)."""
    labels = scene_labels(scenario, surface_info)
    placed, lines = [], []
    for surface, ids in _groups(scenario.partial, _surfaces(scenario)):
        for i in shuffled(ids, seed, "placement", surface):
            placed.append(labels.objects[i])
            lines.append(call(labels.objects[i], labels.surfaces[surface]))
    targets = [a.instance_id for a in scenario.actionable]
    names = [labels.objects[i] for i in targets]
    text = prompts.render("parsec_cslm_placement.j2", summary=summary, objects=quoted_list(placed + names),
                          receptacles=quoted_list(labels.receptacles), placements="\n".join(lines),
                          open_call=open_call(names[0]))
    messages = [
        _turn("user", prompts.render("parsec_cslm_placement_example.j2")),
        _turn("assistant", prompts.render("parsec_cslm_placement_example_answer.j2")),
        _turn("user", text),
    ]
    return Completion(messages, labels, targets)


def tidybot_placement_messages(prompts: PromptLibrary, scenario: Scenario, summary: str,
                               surface_info: Mapping[str, str], seed: int) -> Completion:
    """TidyBot's placement completion: its template, then the summary line, only the actionable
    objects (shuffled; what is already placed is not shown), the receptacles and the open call."""
    labels = scene_labels(scenario, surface_info)
    targets = shuffled([a.instance_id for a in scenario.actionable], seed, "tidybot")
    names = [labels.objects[i] for i in targets]
    text = prompts.render("parsec_tidybot_placement.j2", summary=summary, objects=quoted_list(names),
                          receptacles=quoted_list(labels.receptacles), open_call=open_call(names[0]))
    return Completion([_turn("user", text)], labels, targets)


def _state_of(placements: Sequence[Placement], surfaces: Sequence[str], labels: Labels) -> str:
    return state(_groups(placements, surfaces), labels)


def preference_messages(prompts: PromptLibrary, scenario: Scenario, surface_info: Mapping[str, str]) -> Messages:
    """APRICOT-NI's preference call: the system prompt with the locations, then one user turn
    `Final state of the environment: <state>` per demonstration (states list every location,
    UNPLACED last). Its answer is read by parse.preference_of."""
    surfaces = _surfaces(scenario)
    locations = Labels.of(surfaces, [], surface_info).receptacles
    messages = [_turn("system", prompts.render("parsec_apricot_preference.j2",
                                               locations="\n" + "\n".join(f"  -'{x}'" for x in locations)))]
    for demo in scenario.history:
        labels = Labels.of(surfaces, [p.instance_id for p in demo], surface_info)
        # PARSEC ends each turn with a newline (the renderer strips it).
        messages.append(_turn("user", prompts.render("parsec_apricot_demonstration.j2",
                                                     state=_state_of(demo, surfaces, labels)) + "\n"))
    return messages


def planning_messages(prompts: PromptLibrary, scenario: Scenario, preference: str,
                      surface_info: Mapping[str, str]) -> Completion:
    """APRICOT-NI's planning call: the system prompt with its in-context examples, then the
    actionable objects, the locations, the partial scene as the initial state and the preference."""
    labels = scene_labels(scenario, surface_info)
    targets = [a.instance_id for a in scenario.actionable]
    text = prompts.render("parsec_apricot_planning_input.j2", objects=quoted_list(labels.objects[i] for i in targets),
                          locations=quoted_list(labels.receptacles),
                          state=_state_of(scenario.partial, _surfaces(scenario), labels), preference=preference)
    return Completion([_turn("system", prompts.render("parsec_apricot_planning.j2")), _turn("user", text)], labels, targets)


__all__ = [
    "Completion",
    "Demonstration",
    "Messages",
    "merge_messages",
    "merge_repair_messages",
    "placement_messages",
    "planning_messages",
    "preference_messages",
    "rules_messages",
    "scene_labels",
    "tidybot_placement_messages",
]
