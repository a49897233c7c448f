"""Reading PARSEC-style answers: a summary's first line, the merged summary, APRICOT's preference,
the `pick_and_place` lines, and which surface each object was given.

The line parsers follow PARSEC's (`parse_placements` of tidybot_core and apricot_noquery_core):
strip the answer, split it into lines; an empty line ends the plan; a line is split on its comma
and a line with other than one comma is skipped; the object is the text after the first `(`,
quotes removed. One difference: a receptacle written in quotes is the text between its first and
last quote, so `"box" )` is `box` (PARSEC keeps `box ` and loses the object); otherwise PARSEC's
rule holds (the last `)` and every quote removed).

`assign` is PARSEC's `placement_to_scene`: for each object to place, in order, the first
remaining pair naming it (a twin's number ignored: twins are interchangeable) decides; a pair
whose receptacle names no surface leaves the object without an answer and stays for its twins.
An object no pair names, or whose pair names no surface, gets no answer at all: the scorer counts
it wrong. It is never read as UNPLACED, which on APOR is an explicit choice of the action space.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from apor.eval.codeform.scene import Labels, base_name
from apor.llm.answers import read_json, read_literal
from apor.llm.errors import AnswerError, NotALiteral

CALL = "pick_and_place"
_TWIN_NUMBER = re.compile(r"\s*\d+$")


def first_line(answer: str) -> str:
    """The kept summary of a TidyBot-style answer: its first non-empty line, stripped.

    >>> first_line("\\n  Put mugs on the shelf.\\nPut pans below.")
    'Put mugs on the shelf.'
    """
    return next((line.strip() for line in answer.split("\n") if line.strip()), "")


def _receptacle(part: str, quotes: str) -> str:
    part = part.strip()
    for q in quotes:
        if part.count(q) >= 2:
            return part[part.index(q) + 1 : part.rindex(q)].strip()
    if ")" in part:
        cut = part.rindex(")")
        part = part[:cut] + part[cut + 1 :]
    for q in quotes:
        part = part.replace(q, "")
    return part.strip()


def _object(part: str, quotes: str) -> str:
    if "(" in part:
        part = part.split("(", 1)[1]
    part = part.strip()
    for q in quotes:
        part = part.replace(q, "")
    return part.strip()


def _pairs(lines: Sequence[str], quotes: str) -> list[tuple[str, str]]:
    pairs = []
    for line in lines:
        if not line.strip():
            break  # PARSEC: an empty line ends the plan
        parts = line.split(",")
        if len(parts) == 2:
            pairs.append((_object(parts[0], quotes), _receptacle(parts[1], quotes)))
    return pairs


def completion_pairs(answer: str, first_object: str) -> list[tuple[str, str]]:
    """(object, receptacle) pairs of a code completion whose prompt ended with the open call
    `pick_and_place("<first_object>",`: the first line is that call's receptacle.

    >>> completion_pairs('"top shelf")\\npick_and_place("tea towel", "drawer")\\nnot a call', "mug")
    [('mug', 'top shelf'), ('tea towel', 'drawer')]
    >>> completion_pairs('pick_and_place("mug", "top shelf")', "mug")  # the call repeated
    [('mug', 'top shelf')]
    """
    lines = answer.strip().split("\n")
    head = lines[0].split(",", 1)[1] if "," in lines[0] else lines[0]  # PARSEC: a repeated call's receptacle
    return [(first_object, _receptacle(head, '"')), *_pairs(lines[1:], '"')]


def plan_pairs(answer: str) -> list[tuple[str, str]]:
    """APRICOT's plan: the lines from the first `pick_and_place` on (its Reflect / Reasoning
    header dropped), single quotes read like double ones.

    >>> plan_pairs("# Reasoning: fruit together.\\npick_and_place('apple', 'top shelf')\\npick_and_place(\\"milk\\", \\"door\\")")
    [('apple', 'top shelf'), ('milk', 'door')]
    >>> plan_pairs("no plan")
    []
    """
    start = answer.find(CALL)
    if start < 0:
        return []
    return _pairs(answer[start:].strip().split("\n"), "\"'")


def _twin_free(name: str) -> str:
    """PARSEC's normalisation of an answer's object name: a twin's number and anything after a
    comma dropped (case ignored here)."""
    return _TWIN_NUMBER.sub("", name.split(",", 1)[0]).strip().casefold()


def assign(pairs: Sequence[tuple[str, str]], instance_ids: Sequence[str], labels: Labels) -> dict[str, str]:
    """instance_id -> surface_id for the objects the pairs place (see the module docstring);
    objects left out have no answer.

    >>> labels = Labels.of(["s.top", "UNPLACED"], ["mug", "mug#2", "pen"])
    >>> assign([("mug 2", "s top"), ("mug", "UNPLACED"), ("pen", "floor")], ["mug", "mug#2", "pen"], labels)
    {'mug': 's.top', 'mug#2': 'UNPLACED'}
    """
    remaining = list(pairs)
    out: dict[str, str] = {}
    for instance_id in instance_ids:
        wanted = _twin_free(base_name(instance_id))
        for k, (name, receptacle) in enumerate(remaining):
            if _twin_free(name) == wanted:
                surface = labels.surface_of(receptacle)
                if surface is not None:
                    out[instance_id] = surface
                    del remaining[k]
                break  # the first pair naming the object decides, as in PARSEC
    return out


def merged_summary(answer: str, max_tokens: int) -> str:
    """The summary of CSLM's merge answer `{"summary": {category: [receptacles]}}`, as PARSEC
    passes it on: the Python text of the inner value. The answer, to a request of `max_tokens`
    tokens, is read as a Python literal (PARSEC's `ast.literal_eval`), else as JSON (one Markdown
    fence tolerated), by llm/answers.py; AnswerError otherwise.

    >>> merged_summary('{"summary": {"mugs": ["top shelf"],}}', 2048)
    "{'mugs': ['top shelf']}"
    """
    try:
        value = read_literal(answer.strip(), max_tokens)
    except AnswerError:
        try:
            value = read_json(answer, max_tokens)
        except AnswerError as exc:
            raise AnswerError(f"the merge answer is neither a Python literal nor JSON: {exc}") from None
    if not isinstance(value, dict) or "summary" not in value:
        raise AnswerError('the merge answer has no "summary" key')
    summary = str(value["summary"]).strip()
    if not summary:
        raise AnswerError('the merge answer\'s "summary" is empty')
    return summary


def preference_of(answer: str, max_tokens: int) -> str:
    """APRICOT's preference, read as PARSEC reads it: a Python literal; after a SyntaxError, the
    answer without line breaks, cut to its braces when fenced, single quotes made double, read
    again; then its "preference". AnswerError when any of it fails (PARSEC skips such scenarios);
    `max_tokens`, the request's, bounds the reading (llm/answers.py).

    >>> preference_of('```json\\n{"reasoning": "r",\\n "preference": "Mugs up."}\\n```', 2048)
    'Mugs up.'
    """
    try:
        value = read_literal(answer, max_tokens)
    except NotALiteral:
        text = answer.replace("\n", "")
        if text.startswith("```json") or text.endswith("```"):
            text = text[text.find("{") : text.rfind("}") + 1]
        try:
            value = read_literal(text.replace("'", '"'), max_tokens)
        except NotALiteral:
            raise AnswerError(f"the preference answer is not a literal: {answer[:80]!r}") from None
    preference = value.get("preference") if isinstance(value, dict) else None
    if not isinstance(preference, str) or not preference.strip():
        raise AnswerError('the preference answer has no "preference" text')
    return preference.strip()


__all__ = ["CALL", "assign", "completion_pairs", "first_line", "merged_summary", "plan_pairs", "preference_of"]
