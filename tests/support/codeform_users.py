"""A rule-following simulated user answering PARSEC's code-form prompts (apor/eval/codeform/)
behind tests/support/fault_server.py, on 127.0.0.1:

    with codeform_server() as server: ...          # CodeformUser() answers every code-form prompt
    with codeform_server(CodeformUser(leave_out={"spatula"})) as server: ...

The server takes system turns (a model with a system role, as the eval's `keep` sends them) and
records every conversation it is asked (`received`: the roles and texts, in arrival order). The
user reads the conversation as the client sends it, system turns kept or merged into the
user's, and remembers where each object went, by its name without a twin's number ("mug 2" is a
mug):

- a summary prompt (ends `# Summary:`): the scene's `pick_and_place` lines as one rule line,
  `Put <object> in <receptacle> | ...` (their order);
- CSLM's merge (`{'rules':[...],'receptacles':[...]}`): per object, the receptacles the rules
  put it in, the most frequent first (ties: the receptacles' order), as the JSON object
  `{"summary": {object: [receptacles]}}`; with `merge_as_prose` the same object after a
  sentence (not a literal), so the model must ask PARSEC's repair call, whose answer is the
  object alone;
- a placement completion (ends with the open `pick_and_place("<object>",`): every listed
  object without a line, the open one first, goes to the first receptacle the summary names for
  it (a `{object: [receptacles]}` literal, or rule lines), else UNPLACED; the answer continues
  the open call, then one line per object;
- APRICOT's preference (`Final state of the environment:` turns, one per demonstration or
  merged into one): per object, the most frequent location over the states (ties: the states' order), as `{"reasoning", "preference"}` whose
  preference is a rule line;
- APRICOT's plan (`Objects:` / `Locations:` / `Preference:`): `# Reasoning:` then one call per object,
  as the preference says, else UNPLACED.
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
REPAIR_START = "Return this string in a JSON format"
FLOOR = "the floor"
_OPEN = re.compile(r'pick_and_place\("(?P<object>[^"]*)",$')
_CALL = re.compile(r'^pick_and_place\("(?P<object>[^"]*)", "(?P<receptacle>[^"]*)"\)$')
_STATE = re.compile(r"Final state of the environment: (\{.*?\n\})", re.S)


def base(name: str) -> str:
    """An object's name without a twin's number."""
    return re.sub(r" \d+$", "", name)


def rule_line(pairs: Iterable[tuple[str, str]]) -> str:
    return "Put " + " | ".join(f"{o} in {r}" for o, r in pairs) + "."


def rule_pairs(line: str, receptacles: Sequence[str]) -> list[tuple[str, str]]:
    """The (object, receptacle) clauses of a rule line, read against the known receptacles."""
    body = line.strip().removeprefix("Put ").removesuffix(".")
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


def _last_list(text: str, prefix: str) -> list[str]:
    line = [x for x in text.split("\n") if x.startswith(prefix)][-1]
    return json.loads(line[len(prefix):])


@dataclass
class CodeformUser:
    leave_out: set[str] = field(default_factory=set)  # object names (twin-free) left out of answers
    nowhere: set[str] = field(default_factory=set)  # object names sent to a receptacle that is none
    merge_as_prose: bool = False

    def __call__(self, messages: list) -> str | None:
        """The answer to a code-form conversation, or None for any other request."""
        text = str(messages[-1].get("content", ""))
        if str(messages[0].get("content", "")).startswith(REPAIR_START):
            return text[text.index("{") : text.rindex("}") + 1]
        if text.rstrip().endswith("# Summary:"):
            scene = text[text.rindex("\nobjects = ") :]
            return rule_line((m["object"], m["receptacle"]) for m in map(_CALL.match, scene.split("\n")) if m)
        if text.startswith(MERGE_START):
            return self._merge(text)
        if _OPEN.search(text):
            return self._complete(text)
        if "Final state of the environment: " in text:
            return self._preference("\n".join(str(m.get("content", "")) for m in messages))
        if "\nPreference: " in text and "\nObjects: " in f"\n{text}":  # Objects opens the turn under keep
            return self._plan(text)
        return None

    def _merge(self, text: str) -> str:
        rules_part, _, receptacles_part = text.partition("],'receptacles':[")
        receptacles = re.findall(r"'([^']*)'", receptacles_part)
        pairs = [p for rule in rules_part[len(MERGE_START) :].split(",") for p in rule_pairs(rule, receptacles)]
        answer = json.dumps({"summary": ranked(pairs, receptacles)})
        return f"Here is the summary you asked for: {answer}" if self.merge_as_prose else answer

    def _where(self, name: str, summary: dict[str, list[str]], receptacles: Sequence[str]) -> str:
        if base(name) in self.nowhere:
            return FLOOR
        options = [r for r in summary.get(base(name), []) if r in receptacles]
        return options[0] if options else "UNPLACED"

    def _calls(self, names: Sequence[str], summary: dict[str, list[str]], receptacles: Sequence[str]) -> list[str]:
        return [f'pick_and_place("{n}", "{self._where(n, summary, receptacles)}")' for n in names
                if base(n) not in self.leave_out]

    def _complete(self, text: str) -> str:
        receptacles = _last_list(text, "receptacles = ")
        objects = _last_list(text, "objects = ")
        summary_line = [x for x in text.split("\n") if x.startswith("# Summary: ")][-1][len("# Summary: ") :]
        try:
            summary = {base(k): list(v) for k, v in ast.literal_eval(summary_line).items()}
        except (ValueError, SyntaxError):
            summary = ranked(rule_pairs(summary_line, receptacles), receptacles)
        scene = text[text.rindex("\nobjects = ") :].split("\n")
        placed = {m["object"] for m in map(_CALL.match, scene) if m}
        first = _OPEN.search(text)["object"]
        rest = [o for o in objects if o not in placed and o != first]
        head = "" if base(first) in self.leave_out else f'"{self._where(first, summary, receptacles)}")'
        return "\n".join([head, *self._calls(rest, summary, receptacles)])

    def _preference(self, text: str) -> str:
        states = [json.loads(s) for s in _STATE.findall(text)]
        order = list(states[0]) if states else []
        pairs = [(o, location) for s in states for location, objects in s.items() for o in objects]
        preference = rule_line((o, rs[0]) for o, rs in ranked(pairs, order).items())
        return json.dumps({"reasoning": "Each object goes where this user put it most often.", "preference": preference})

    def _plan(self, text: str) -> str:
        objects = _last_list(text, "Objects: ")
        locations = _last_list(text, "Locations: ")
        preference = [x for x in text.split("\n") if x.startswith("Preference: ")][-1][len("Preference: ") :].removesuffix('"')
        summary = ranked(rule_pairs(preference, locations), locations)
        return "\n".join(["# Reasoning: I follow the preference.", *self._calls(objects, summary, locations)])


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
