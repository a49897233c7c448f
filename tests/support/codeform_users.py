"""A rule-following simulated user answering PARSEC's code-form prompts (apor/eval/codeform/)
behind tests/support/fault_server.py, on 127.0.0.1:

    with codeform_server() as server: ...          # CodeformUser() answers every code-form prompt
    with codeform_server(CodeformUser(leave_out={"spatula"})) as server: ...

The server takes system turns (a model with a system role, as the eval's `keep` sends them) and
records every conversation it is asked (`received`: the roles and texts, in arrival order). The
user reads the last user turn as the client sends it (system turns kept, or merged into the
user's) and remembers where each object went, by its name without a twin's number ("mug 2" is a
mug). It tells the prompts apart by their structure, never by PARSEC's words (`kind_of`), so it
answers the texts of the fixture checkout (parsec_checkout.py) and of a real PARSEC checkout alike:

- a summary prompt (the turn ends with one line after a block of complete `pick_and_place`
  calls): those calls as one rule line, `Put <object> in <receptacle> | ...` (their order);
- CSLM's merge (the turn is `{'rules':[...],'receptacles':[...]}`): per object, the receptacles
  the rules put it in, the most frequent first (ties: the receptacles' order), as the JSON
  object `{"summary": {object: [receptacles]}}`; with `merge_as_prose` the same object after a
  sentence of ours (PROSE: not a literal), so the model must ask PARSEC's repair call, whose turn
  holds that sentence and whose answer is the object alone;
- a placement completion (the turn ends with the open `pick_and_place("<object>",`, after the
  objects' and receptacles' list lines, the summary's line before them): every listed object
  without a line, the open one first, goes to the first receptacle the summary names for it (a
  `{object: [receptacles]}` literal, or a rule line), else UNPLACED; the answer continues the open
  call, then one line per object;
- APRICOT's preference (the turn ends with a state, `{` then one `"<location>": [...]` line per
  location then `}`): per object, the most frequent location over the states of every turn (one
  user turn per demonstration under keep, one merged turn otherwise; ties: the states' order), as
  `{"reasoning", "preference"}` whose preference is a rule line;
- APRICOT's plan (the turn ends with one line after a state that follows the objects' and the
  locations' list lines, which open the turn under keep): `# Reasoning:` then one call per
  object, as the preference says, else UNPLACED.
Anything else gets the fault server's own answer. A sloppy user leaves the objects named in
`leave_out` out of its answers, and sends those in `nowhere` to "the floor" (no receptacle).
"""

from __future__ import annotations

import ast
import json
import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from support.fault_server import FaultConfig, FaultServer, _Handler, _Server

MERGE_START = "{'rules':["
PROSE = "Here is the summary you asked for: "
FLOOR = "the floor"
RULE_START = "Put "
_OPEN = re.compile(r'pick_and_place\("(?P<object>[^"]*)",$')
_CALL = re.compile(r'^pick_and_place\("(?P<object>[^"]*)", "(?P<receptacle>[^"]*)"\)$')
_LIST = re.compile(r'(\[(?:"[^"\n]*"(?:, "[^"\n]*")*)?\])$')  # a code-form list closing a line
_ENTRY = re.compile(r'^"[^"\n]*": \[[^\n]*\],?$')  # one location of a state
#: kind_of's names of the code-form prompts
SUMMARY, MERGE, REPAIR, PLACEMENT, PREFERENCE, PLAN = "summary", "merge", "repair", "placement", "preference", "plan"


def base(name: str) -> str:
    """An object's name without a twin's number."""
    return re.sub(r" \d+$", "", name)


def rule_line(pairs: Iterable[tuple[str, str]]) -> str:
    return RULE_START + " | ".join(f"{o} in {r}" for o, r in pairs) + "."


def rule_pairs(line: str, receptacles: Sequence[str]) -> list[tuple[str, str]]:
    """The (object, receptacle) clauses of a rule line, read against the known receptacles."""
    body = line.strip().removeprefix(RULE_START).removesuffix(".")
    pairs = []
    for clause in body.split(" | "):
        for r in sorted(receptacles, key=len, reverse=True):
            if clause.endswith(f" in {r}"):
                pairs.append((clause[: -len(f" in {r}")], r))
                break
    return pairs


def ranked(pairs: Iterable[tuple[str, str]], order: Sequence[str]) -> dict[str, list[str]]:
    """object (twin-free) -> its receptacles, most frequent first, ties in `order`."""
    counts: dict[str, Counter] = {}
    for o, r in pairs:
        counts.setdefault(base(o), Counter())[r] += 1
    position = {r: i for i, r in enumerate(order)}
    return {o: sorted(c, key=lambda r: (-c[r], position.get(r, len(order)))) for o, c in counts.items()}


def listed(line: str) -> list[str] | None:
    """The code-form list that ends `line`, or None."""
    m = _LIST.search(line)
    return json.loads(m.group(1)) if m else None


def states(lines: Sequence[str]) -> list[tuple[int, int, dict[str, list[str]]]]:
    """(first line, last line, state) of every state in `lines`: a line ending with `{`, one
    location entry per line, a line `}`."""
    found, k = [], 0
    while k < len(lines):
        if lines[k].endswith("{"):
            end = k + 1
            while end < len(lines) and _ENTRY.match(lines[end]):
                end += 1
            if end > k + 1 and end < len(lines) and lines[end] == "}":
                found.append((k, end, json.loads("{" + "".join(lines[k + 1 : end]) + "}")))
                k = end
        k += 1
    return found


def rule_or_literal(line: str) -> str:
    """The summary a line carries: from its `{` (a literal) or from RULE_START (a rule line)."""
    for start in ("{", RULE_START):
        if start in line:
            return line[line.index(start) :]
    return ""


@dataclass
class CodeformUser:
    leave_out: set[str] = field(default_factory=set)  # object names (twin-free) left out of answers
    nowhere: set[str] = field(default_factory=set)  # object names sent to a receptacle that is none
    merge_as_prose: bool = False

    def __call__(self, messages: list) -> str | None:
        """The answer to a code-form conversation, or None for any other request."""
        kind = kind_of(messages)
        if kind is None:
            return None
        text = str(messages[-1].get("content", ""))
        lines = text.rstrip("\n").split("\n")
        if kind == REPAIR:
            return text[text.index("{", text.index(PROSE)) : text.rindex("}") + 1]
        if kind == MERGE:
            return self._merge(text)
        if kind == PLACEMENT:
            return self._complete(lines)
        if kind == SUMMARY:
            return rule_line((m["object"], m["receptacle"]) for m in _trailing_calls(lines[:-1]))
        if kind == PREFERENCE:
            return self._preference([state for m in messages for _, _, state in states(_lines(m))])
        return self._plan(lines, states(lines)[-1])

    def _merge(self, text: str) -> str:
        rules_part, _, receptacles_part = text.partition("],'receptacles':[")
        receptacles = re.findall(r"'([^']*)'", receptacles_part)
        pairs = [p for rule in rules_part[len(MERGE_START) :].split(",") for p in rule_pairs(rule, receptacles)]
        answer = json.dumps({"summary": ranked(pairs, receptacles)})
        return f"{PROSE}{answer}" if self.merge_as_prose else answer

    def _where(self, name: str, summary: dict[str, list[str]], receptacles: Sequence[str]) -> str:
        if base(name) in self.nowhere:
            return FLOOR
        options = [r for r in summary.get(base(name), []) if r in receptacles]
        return options[0] if options else "UNPLACED"

    def _calls(self, names: Sequence[str], summary: dict[str, list[str]], receptacles: Sequence[str]) -> list[str]:
        return [f'pick_and_place("{n}", "{self._where(n, summary, receptacles)}")' for n in names
                if base(n) not in self.leave_out]

    def _complete(self, lines: list[str]) -> str:
        k = len(lines) - 1 - len(_trailing_calls(lines[:-1]))  # the scene's calls, above the open call
        if k > 0 and not lines[k - 1]:
            k -= 1  # nothing placed: PARSEC's empty line
        objects, receptacles = listed(lines[k - 2]) or [], listed(lines[k - 1]) or []
        summary_line = rule_or_literal(lines[k - 3])
        try:
            summary = {base(o): list(v) for o, v in ast.literal_eval(summary_line).items()}
        except (ValueError, SyntaxError, AttributeError):
            summary = ranked(rule_pairs(summary_line, receptacles), receptacles)
        placed = {m["object"] for m in _trailing_calls(lines[:-1])}
        first = _OPEN.search(lines[-1])["object"]
        rest = [o for o in objects if o not in placed and o != first]
        head = "" if base(first) in self.leave_out else f'"{self._where(first, summary, receptacles)}")'
        return "\n".join([head, *self._calls(rest, summary, receptacles)])

    def _preference(self, found: list[dict[str, list[str]]]) -> str:
        order = list(found[0]) if found else []
        pairs = [(o, location) for s in found for location, objects in s.items() for o in objects]
        preference = rule_line((o, rs[0]) for o, rs in ranked(pairs, order).items())
        return json.dumps({"reasoning": "Each object goes where this user put it most often.", "preference": preference})

    def _plan(self, lines: list[str], state: tuple[int, int, dict]) -> str:
        start = state[0]
        objects, locations = listed(lines[start - 2]) or [], listed(lines[start - 1]) or []
        preference = rule_or_literal(lines[-1]).removesuffix('"')
        summary = ranked(rule_pairs(preference, locations), locations)
        return "\n".join(["# Reasoning: I follow the preference.", *self._calls(objects, summary, locations)])


def _lines(message: dict) -> list[str]:
    return str(message.get("content", "")).rstrip("\n").split("\n")


def kind_of(messages: list) -> str | None:
    """Which code-form prompt a conversation is, told by its last turn's structure; None for any other."""
    text = str(messages[-1].get("content", ""))
    lines = _lines(messages[-1])
    if PROSE in text:
        return REPAIR
    if text.startswith(MERGE_START):
        return MERGE
    if _OPEN.search(lines[-1]):
        return PLACEMENT
    if _trailing_calls(lines[:-1]):
        return SUMMARY
    found = states(lines)
    if found and found[-1][1] == len(lines) - 1:
        return PREFERENCE
    if found and found[-1][1] == len(lines) - 2 and found[-1][0] >= 2:
        return PLAN
    return None


def _trailing_calls(lines: Sequence[str]) -> list[re.Match]:
    """The complete `pick_and_place` calls that end `lines`, in order."""
    calls = []
    for line in reversed(lines):
        m = _CALL.match(line)
        if m is None:
            break
        calls.append(m)
    return calls[::-1]


class _CodeformHandler(_Handler):
    server: _CodeformServer

    def _answer(self, body: dict, messages: list, fmt: dict, digest: str) -> tuple[str, str, str | None]:
        with self.server.lock:
            self.server.received.append([(str(m.get("role")), str(m.get("content"))) for m in messages])
        content = self.server.user(messages)
        if content is None:
            return super()._answer(body, messages, fmt, digest)
        return content, "stop", None


class _CodeformServer(_Server):
    def __init__(self, config: FaultConfig, user: CodeformUser):
        super().__init__(config, None, handler=_CodeformHandler)
        self.user = user
        self.received: list[list[tuple[str, str]]] = []


class CodeformServer(FaultServer):
    def __init__(self, user: CodeformUser, config: FaultConfig):
        super().__init__(config)
        self.user = user

    @property
    def received(self) -> list[list[tuple[str, str]]]:
        """Every conversation asked so far, as (role, text) turns."""
        assert self._server is not None, "server not started"
        with self._server.lock:
            return list(self._server.received)  # type: ignore[attr-defined]

    def _make_server(self) -> _Server:
        return _CodeformServer(self.config, self.user)


def codeform_server(user: CodeformUser | None = None, **config: object) -> FaultServer:
    config = {"gemma_roles": False, **config}
    return CodeformServer(user or CodeformUser(), FaultConfig(models=("codeform-user",), **config))  # type: ignore[arg-type]
