"""The one ask -> check -> re-prompt -> restart loop of every LLM task (arrangements, CSLM's
steps, catalog expansion).

A task says how to open the conversation, how to build each request, how to check an answer and
what to say about a rejected one; `converse` runs it:

    for each restart (max_restarts + 1 times): open the conversation afresh
        for each repair (max_repairs + 1 times):
            ask (the task's request: it derives a new seed from restart and repair)
            check the answer:  accepted -> done
                               rejected -> re-prompt: the bad answer as the assistant turn,
                                           the task's repair turn as the user turn
        a usable answer rejected only for soft problems -> done with it (the last one)
    nothing usable -> the outcome has no value and every attempt's reason: record the failure

A request that gets no answer within the client's retries, or is refused (TransportError,
RequestRejected included), ends that restart with its reason; EndpointDown is not caught: it
stops the run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from apor.llm.client import ChatRequest, ChatResult, LLMClient
from apor.llm.errors import TransportError
from apor.llm.untrusted import escape_controls

T = TypeVar("T")


@dataclass(frozen=True)
class Verdict(Generic[T]):
    """What a task made of one answer. Rejected with a value = usable, but say what it misses
    (kept when no later answer of the same restart is accepted)."""

    ok: bool
    value: T | None = None
    problems: str = ""

    @classmethod
    def accept(cls, value: T) -> Verdict[T]:
        return cls(True, value)

    @classmethod
    def reject(cls, problems: str, usable: T | None = None) -> Verdict[T]:
        return cls(False, usable, problems)


class Task(Protocol[T]):
    max_repairs: int
    max_restarts: int

    def opening(self, restart: int) -> list[dict]:
        """The first messages of a (re)started conversation."""

    def request(self, messages: list[dict], restart: int, repair: int) -> ChatRequest:
        """The request for these messages; its seed is derived from (restart, repair)."""

    def check(self, result: ChatResult) -> Verdict[T]: ...

    def repair_turn(self, verdict: Verdict[T]) -> str:
        """The user turn that re-prompts after a rejected answer."""


@dataclass
class Outcome(Generic[T]):
    """The end of a conversation: the value (None when nothing was usable) and the answer it
    came from, and every attempt."""

    value: T | None = None
    kept: ChatResult | None = None
    attempts: int = 0
    reasons: list[str] = field(default_factory=list)  # "attempt N: what was wrong", per rejected attempt
    results: list[ChatResult] = field(default_factory=list)  # every answer received, in order

    @property
    def ok(self) -> bool:
        return self.kept is not None

    @property
    def request_hashes(self) -> tuple[str, ...]:
        return tuple(r.request_hash for r in self.results)

    @property
    def latency_s(self) -> float:
        return sum(r.latency_s for r in self.results)

    @property
    def cached(self) -> int:
        return sum(r.cached for r in self.results)


async def converse(client: LLMClient, task: Task[T]) -> Outcome[T]:
    """Run `task` to its outcome. See the module docstring."""
    outcome: Outcome[T] = Outcome()
    for restart in range(task.max_restarts + 1):
        messages = task.opening(restart)
        usable: tuple[Verdict[T], ChatResult] | None = None
        for repair in range(task.max_repairs + 1):
            outcome.attempts += 1
            try:
                result = await client.complete(task.request(messages, restart, repair))
            except TransportError as exc:
                outcome.reasons.append(f"attempt {outcome.attempts}: request failed: {exc}")
                break
            outcome.results.append(result)
            verdict = task.check(result)
            if verdict.ok:
                outcome.value, outcome.kept = verdict.value, result
                return outcome
            # The problems quote the answer: escaped, a server's control characters stay inert in failures.parquet.
            outcome.reasons.append(f"attempt {outcome.attempts}: {escape_controls(verdict.problems)}")
            if verdict.value is not None:
                usable = (verdict, result)
            if repair == task.max_repairs:
                break
            messages = [
                *messages,
                {"role": "assistant", "content": result.content},
                {"role": "user", "content": task.repair_turn(verdict)},
            ]
        if usable is not None:
            outcome.value, outcome.kept = usable[0].value, usable[1]
            return outcome
    return outcome


def user_turn(content: str) -> list[dict]:
    return [{"role": "user", "content": content}]


__all__ = ["Outcome", "Task", "Verdict", "converse", "user_turn"]
