"""The messages of PARSEC's three code-form baselines, assembled from a scenario and PARSEC's own
texts (texts.ParsecTexts, read from a verified PARSEC checkout at run time). Which text goes
into which turn, what fills its placeholders, and what PARSEC builds with f-strings or `+` (the
code-form lists, the `pick_and_place` lines, the states, the merge's input) are APOR's code;
every sentence is PARSEC's. Every builder is a pure function of its inputs: the same scenario
gives the same messages, hence the same cache key.

    CSLM            rules_messages (one per demonstration) -> merge_messages -> placement_messages
    TidyBot-Random  rules_messages (the one chosen demonstration) -> tidybot_placement_messages
    APRICOT-NI      preference_messages (every demonstration) -> planning_messages

Every turn is sent without surrounding white space, as APOR always sent them (PARSEC ends three
of its texts with a newline: CSLM's placement example answer and APRICOT's two system turns),
except a demonstration's state turn, which keeps PARSEC's closing newline.

What APOR adds to PARSEC's layouts: `UNPLACED` is the last receptacle everywhere (the action
space of the paper's APOR runs), so a demonstration's objects left unplaced appear as
`pick_and_place("<object>", "UNPLACED")` (TidyBot's and CSLM's summaries) or under "UNPLACED"
in a state (APRICOT), and a placement may answer it. Objects are grouped by surface in S+ order
and, where PARSEC shuffles them (within each surface of a summary or a CSLM scene, TidyBot's
objects to place), shuffled by `scene.shuffled` from the content and `seed`.

A tiny example, a demonstration's lines (one shelf, a mug left out):

    pick_and_place("spatula", "shelf top")
    pick_and_place("mug", "UNPLACED")
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from apor.eval.codeform.scene import Labels, by_surface, call, quoted_list, shuffled, state
from apor.eval.codeform.texts import ParsecTexts
from apor.models import UNPLACED, Placement, Scenario

Messages = list[dict[str, str]]


def _turn(role: str, content: str) -> dict[str, str]:
    """A turn without surrounding white space: the requests (and their cache keys) APOR always sent."""
    return {"role": role, "content": content.strip()}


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


def rules_messages(texts: ParsecTexts, demo: Demonstration) -> Messages:
    """TidyBot's summarisation prompt for one demonstration (one user turn: the few-shot
    summaries, then the demonstration, ending where the model writes its summary); its answer's
    first line is the rule (CSLM) or the summary (TidyBot-Random)."""
    text = texts.summary_layout.format(template=texts.summary_examples, objects_str=quoted_list(demo.objects),
                                       receptacles_str=quoted_list(demo.labels.receptacles),
                                       placements_str="\n".join(demo.lines))
    return [_turn("user", text)]


def merge_input(rules: Sequence[str], receptacles: Sequence[str]) -> str:
    """The merge's user turn as PARSEC concatenates it: the rules raw (not quoted), the
    receptacles single-quoted.

    >>> merge_input(["Mugs up.", "Pans down."], ["shelf", "UNPLACED"])
    "{'rules':[Mugs up.,Pans down.],'receptacles':['shelf','UNPLACED']}"
    """
    return "{'rules':[" + ",".join(rules) + "],'receptacles':[" + ",".join(f"'{r}'" for r in receptacles) + "]}"


def merge_messages(texts: ParsecTexts, rules: Sequence[str], receptacles: Sequence[str]) -> Messages:
    """CSLM's merge: system, the few-shot pair, then `merge_input`. The answer is read by
    parse.merged_summary."""
    return [
        _turn("system", texts.merge_instruction),
        _turn("user", texts.merge_example),
        _turn("assistant", texts.merge_example_answer),
        _turn("user", merge_input(rules, receptacles)),
    ]


def merge_repair_messages(texts: ParsecTexts, answer: str) -> Messages:
    """PARSEC's second chance for a merge answer that is not a literal: its repair instruction
    (asking for the answer as JSON) as the system turn, the answer as the user turn."""
    return [_turn("system", texts.repair_instruction), _turn("user", answer)]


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


def placement_messages(texts: ParsecTexts, scenario: Scenario, summary: str, surface_info: Mapping[str, str],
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
    text = texts.placement_layout.format(summary=summary, objects_str=quoted_list(placed + names),
                                         receptacles_str=quoted_list(labels.receptacles),
                                         placements_str="\n".join(lines), first_object=names[0])
    messages = [
        _turn("user", texts.placement_example),
        _turn("assistant", texts.placement_example_answer),
        _turn("user", text),
    ]
    return Completion(messages, labels, targets)


def tidybot_placement_messages(texts: ParsecTexts, scenario: Scenario, summary: str,
                               surface_info: Mapping[str, str], seed: int) -> Completion:
    """TidyBot's placement completion: its template, then the summary line, only the actionable
    objects (shuffled; what is already placed is not shown), the receptacles and the open call."""
    labels = scene_labels(scenario, surface_info)
    targets = shuffled([a.instance_id for a in scenario.actionable], seed, "tidybot")
    names = [labels.objects[i] for i in targets]
    text = texts.tidybot_layout.format(template=texts.tidybot_example, summary=summary, objects_str=quoted_list(names),
                                       receptacles_str=quoted_list(labels.receptacles), first_object=names[0])
    return Completion([_turn("user", text)], labels, targets)


def _state_of(placements: Sequence[Placement], surfaces: Sequence[str], labels: Labels) -> str:
    return state(_groups(placements, surfaces), labels)


def itemized(locations: Sequence[str]) -> str:
    """The locations as PARSEC lists them in APRICOT's preference instruction.

    >>> itemized(["shelf", "UNPLACED"])
    "\\n  -'shelf'\\n  -'UNPLACED'"
    """
    return "\n" + "\n".join(f"  -'{x}'" for x in locations)


def preference_messages(texts: ParsecTexts, scenario: Scenario, surface_info: Mapping[str, str]) -> Messages:
    """APRICOT-NI's preference call: the system prompt with the locations in its placeholder, then
    one user turn per demonstration with its final state (states list every location, UNPLACED
    last). Its answer is read by parse.preference_of."""
    surfaces = _surfaces(scenario)
    locations = Labels.of(surfaces, [], surface_info).receptacles
    instruction = texts.preference_instruction.replace(texts.locations_placeholder, itemized(locations))
    messages = [_turn("system", instruction)]
    for demo in scenario.history:
        labels = Labels.of(surfaces, [p.instance_id for p in demo], surface_info)
        state_turn = texts.state_layout.format(state_prompt_str=_state_of(demo, surfaces, labels))
        messages.append({"role": "user", "content": state_turn})  # as PARSEC writes it, closing newline kept
    return messages


def planning_messages(texts: ParsecTexts, scenario: Scenario, preference: str,
                      surface_info: Mapping[str, str]) -> Completion:
    """APRICOT-NI's planning call: the system prompt with its in-context examples, then the
    actionable objects, the locations, the partial scene as the initial state and the preference."""
    labels = scene_labels(scenario, surface_info)
    targets = [a.instance_id for a in scenario.actionable]
    text = texts.planning_layout.format(objects_str=quoted_list(labels.objects[i] for i in targets),
                                        locations_str=quoted_list(labels.receptacles),
                                        initial_state_str=_state_of(scenario.partial, _surfaces(scenario), labels),
                                        preference_str=preference)
    return Completion([_turn("system", texts.planning_instruction), _turn("user", text)], labels, targets)


__all__ = [
    "Completion",
    "Demonstration",
    "Messages",
    "itemized",
    "merge_input",
    "merge_messages",
    "merge_repair_messages",
    "placement_messages",
    "planning_messages",
    "preference_messages",
    "rules_messages",
    "scene_labels",
    "tidybot_placement_messages",
]
