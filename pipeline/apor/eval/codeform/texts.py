"""PARSEC's prompt texts, read at run time from a verified PARSEC checkout (apor.parsec.source),
never copied into APOR: each field of ParsecTexts names where PARSEC keeps its text (TEXTS, read
with apor.parsec.literals: parsed, never imported or run). What is APOR's is the assembly in
prompts.py: which text goes into which turn and what fills its placeholders.

    texts = load_texts(locate(config.parsec))

A layout (a text PARSEC fills with `str.format`) must have exactly the placeholders PARSEC fills
(LAYOUT_FIELDS), or it is refused, like a missing text, with one line naming the file.
"""

from __future__ import annotations

import string
from dataclasses import dataclass

from apor.parsec.literals import Constant, Literal, LiteralMissing, TextRef, parse, read
from apor.parsec.source import Checkout, ParsecSourceError

_TIDYBOT_TEMPLATES = "tidybot_core/prompt_template_tidybot.py"
_TIDYBOT_UTILS = "tidybot_core/utils_tidybot.py"
_CSLM_TEMPLATES = "contextsortlm_core/prompt_template_contextsortlm.py"
_CSLM_UTILS = "contextsortlm_core/utils_contextsortlm.py"
_CSLM_RUN = "run_contextsortlm.py"
_APRICOT_TEMPLATES = "apricot_noquery_core/prompt_template_apricot_noquery.py"
_APRICOT_UTILS = "apricot_noquery_core/utils_apricot_noquery.py"


@dataclass(frozen=True)
class ParsecTexts:
    """PARSEC's texts by what they are to APOR's assembly (prompts.py)."""

    summary_examples: str  # TidyBot's few-shot summaries (the summary prompt's template)
    summary_layout: str  # the summary prompt: template, then the demonstration
    tidybot_example: str  # TidyBot's few-shot placement (the placement prompt's template)
    tidybot_layout: str  # TidyBot's placement prompt: template, summary, objects, open call
    merge_instruction: str  # CSLM's merge: the system turn
    merge_example: str  # CSLM's merge: the few-shot user turn
    merge_example_answer: str  # CSLM's merge: the few-shot assistant turn
    repair_instruction: str  # CSLM's repair call: the system turn
    placement_example: str  # CSLM's placement: the few-shot user turn
    placement_example_answer: str  # CSLM's placement: the few-shot assistant turn
    placement_layout: str  # CSLM's placement prompt over the partial scene
    preference_instruction: str  # APRICOT-NI's preference call: the system turn
    locations_placeholder: str  # where the preference instruction takes the locations
    state_layout: str  # APRICOT-NI's preference call: one demonstration's user turn
    planning_instruction: str  # APRICOT-NI's planning call: the system turn
    planning_layout: str  # APRICOT-NI's planning call: the scenario's user turn


#: Where PARSEC keeps each text (file, constant or function, position).
TEXTS: dict[str, TextRef] = {
    "summary_examples": Constant(_TIDYBOT_TEMPLATES, "TIDYBOT_SUMMARY_TEMPLATE"),
    "summary_layout": Literal(_TIDYBOT_UTILS, "construct_summarization_prompt", 0),
    "tidybot_example": Constant(_TIDYBOT_TEMPLATES, "TIDYBOT_PLACEMENT_TEMPLATE"),
    "tidybot_layout": Literal(_TIDYBOT_UTILS, "construct_placement_prompt", 1),
    "merge_instruction": Constant(_CSLM_TEMPLATES, "CONTEXTSORTLM_SUMMARY_PROMPT", 0),
    "merge_example": Constant(_CSLM_TEMPLATES, "CONTEXTSORTLM_SUMMARY_PROMPT", 1),
    "merge_example_answer": Constant(_CSLM_TEMPLATES, "CONTEXTSORTLM_SUMMARY_PROMPT", 2),
    "repair_instruction": Literal(_CSLM_RUN, "clean_dict_response", 7),
    "placement_example": Constant(_CSLM_TEMPLATES, "CONTEXTSORTLM_PLACEMENT_PROMPT", 0),
    "placement_example_answer": Constant(_CSLM_TEMPLATES, "CONTEXTSORTLM_PLACEMENT_PROMPT", 1),
    "placement_layout": Literal(_CSLM_UTILS, "construct_placement_prompt_partial", 0),
    "preference_instruction": Constant(_APRICOT_TEMPLATES, "APRICOT_PREFERENCE_PROMPT"),
    "locations_placeholder": Constant(_APRICOT_TEMPLATES, "LOCATIONS_PH"),
    "state_layout": Literal(_APRICOT_UTILS, "generate_prompts_apricot", 3),
    "planning_instruction": Constant(_APRICOT_TEMPLATES, "APRICOT_PLANNING_PROMPT"),
    "planning_layout": Literal(_APRICOT_UTILS, "_partial_scene_to_prompt", 0),
}

#: The placeholders of each layout, as PARSEC's code fills them.
LAYOUT_FIELDS: dict[str, frozenset[str]] = {
    "summary_layout": frozenset({"template", "objects_str", "receptacles_str", "placements_str"}),
    "tidybot_layout": frozenset({"template", "summary", "objects_str", "receptacles_str", "first_object"}),
    "placement_layout": frozenset({"summary", "objects_str", "receptacles_str", "placements_str", "first_object"}),
    "state_layout": frozenset({"state_prompt_str"}),
    "planning_layout": frozenset({"objects_str", "locations_str", "initial_state_str", "preference_str"}),
}


def placeholders(text: str) -> set[str]:
    """The `str.format` fields of `text` (ValueError for a text str.format cannot fill)."""
    return {name for _, name, _, _ in string.Formatter().parse(text) if name is not None}


def load_texts(checkout: Checkout) -> ParsecTexts:
    """Every text of TEXTS from `checkout` (each file sha256-checked once); ParsecSourceError
    naming the file for a text that is missing or a layout whose placeholders differ."""
    trees = {}
    values = {}
    for name, ref in TEXTS.items():
        where = checkout.root / ref.file
        if ref.file not in trees:
            trees[ref.file] = _parsed(checkout, ref.file)
        try:
            values[name] = text = read(trees[ref.file], ref)
        except LiteralMissing as exc:
            raise ParsecSourceError(f"{where}: {exc}", checkout.commit) from None
        if name in LAYOUT_FIELDS:
            try:
                found = placeholders(text)
            except ValueError:
                found = None
            if found != LAYOUT_FIELDS[name]:
                raise ParsecSourceError(f"{where}: {ref} is not the layout APOR fills (its placeholders differ)", checkout.commit)
    return ParsecTexts(**values)


def _parsed(checkout: Checkout, relative: str):
    try:
        return parse(checkout.read(relative), relative)
    except LiteralMissing as exc:
        raise ParsecSourceError(f"{checkout.root / relative}: {exc}", checkout.commit) from None


__all__ = ["LAYOUT_FIELDS", "TEXTS", "ParsecTexts", "load_texts", "placeholders"]
