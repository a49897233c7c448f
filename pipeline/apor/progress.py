"""The progress of long LLM jobs: done/total, cache hits, retries, the items with a problem (the
caller names them: `failed` arrangements in generation, `unanswered` scenarios in eval), tokens/s,
the client's current in-flight limit, the time elapsed and an ETA.

On a terminal it is a live bar. Anywhere else (make, nohup, a log file) a live bar is one line cut
to the width, so the progress is a plain line instead: one at the start, one every PLAIN_EVERY_S
seconds, one at the end, each whole.

The ETA is the work left at the rate measured on the work that costs something. An item answered
from the response cache takes no time, so counting it would make the rate far faster than the
requests left will go (a resumed run); and a rate over the last few seconds swings with bursts of
answers that finish together (it showed 4 minutes with 39 left). So the rate is the items that
needed a request over the seconds since the start, the ETA the items left at that rate ("-:--:--"
until one item has needed a request). Items left that the cache answers make it early, never late.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import timedelta
from typing import Iterator, Protocol

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, Task, TextColumn, TimeElapsedColumn
from rich.text import Text

#: Seconds between two plain progress lines when the output is not a terminal.
PLAIN_EVERY_S = 30.0
UNKNOWN = "-:--:--"


class Advance(Protocol):
    def __call__(self, problem: bool = False, cached: bool = False) -> None: ...


@dataclass
class WorkLeft:
    """Items done of `total`, how many needed a request (not answered from the cache alone), how
    many had a problem, and the ETA those give (the module's docstring says how)."""

    total: int
    start: float
    done: int = 0
    requested: int = 0
    problems: int = 0

    def advance(self, problem: bool, cached: bool) -> None:
        self.done += 1
        self.requested += not cached
        self.problems += problem

    def eta(self, now: float) -> float | None:
        """Seconds left; None while no item has needed a request (nothing measured yet)."""
        left = max(self.total - self.done, 0)
        if left == 0:
            return 0.0
        return left * (now - self.start) / self.requested if self.requested else None


def clock_time(seconds: float | None) -> str:
    return UNKNOWN if seconds is None else str(timedelta(seconds=int(seconds)))


@dataclass
class _Shown:
    """What every form of the progress shows beside done/total."""

    work: WorkLeft
    stats: Callable[[], dict]
    problem: str
    clock: Callable[[], float]
    baseline: dict = field(init=False)

    def __post_init__(self) -> None:
        # Counters are the client's totals since it was made; show what happened under this bar.
        self.baseline = self.stats()

    def info(self) -> str:
        s = self.stats()
        elapsed = max(self.clock() - self.work.start, 1e-9)
        since = {k: s.get(k, 0) - self.baseline.get(k, 0) for k in ("cache_hits", "retries", "completion_tokens")}
        limit = s.get("in_flight_limit", 0)  # 0 until the first request needs the endpoint
        return (
            f"cache {since['cache_hits']} · retries {since['retries']} · {self.problem} {self.work.problems} · "
            f"{since['completion_tokens'] / elapsed:.1f} tok/s" + (f" · limit {limit}" if limit else "")
        )

    def eta(self) -> str:
        return clock_time(self.work.eta(self.clock()))

    def line(self, description: str) -> str:
        now = self.clock()
        return (f"{description} {self.work.done}/{self.work.total} · {self.info()} · "
                f"elapsed {clock_time(now - self.work.start)} · ETA {clock_time(self.work.eta(now))}")


class _ETAColumn(ProgressColumn):
    def __init__(self, shown: _Shown):
        super().__init__()
        self.shown = shown

    def render(self, task: Task) -> Text:
        return Text(f"ETA {self.shown.eta()}", style="progress.remaining")


@contextmanager
def progress_bar(
    description: str,
    total: int,
    stats: Callable[[], dict],
    enabled: bool = True,
    console: Console | None = None,
    *,
    problem: str = "failed",
    clock: Callable[[], float] = time.monotonic,
) -> Iterator[Advance]:
    """Yields `advance(problem=False, cached=False)`, called once per item done (`cached`: it
    needed no request); `stats()` returns the client's counters (cache_hits, retries,
    completion_tokens, in_flight_limit) shown beside the count; `problem` names the items with a
    problem. Nothing is shown when not enabled; plain lines when `console` is not a terminal."""
    console = console or Console(stderr=True)
    if not enabled:
        yield lambda problem=False, cached=False: None
        return
    shown = _Shown(WorkLeft(total, clock()), stats, problem, clock)
    if console.is_terminal:
        with _live_bar(description, shown, console) as advance:
            yield advance
    else:
        with _plain_lines(description, shown, console) as advance:
            yield advance


@contextmanager
def _live_bar(description: str, shown: _Shown, console: Console) -> Iterator[Advance]:
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        _ETAColumn(shown),
        console=console,
        refresh_per_second=4,
    )
    with progress:
        task = progress.add_task(description, total=shown.work.total, info=shown.info())

        def advance(problem: bool = False, cached: bool = False) -> None:
            shown.work.advance(problem, cached)
            progress.update(task, advance=1, info=shown.info())

        yield advance


@contextmanager
def _plain_lines(description: str, shown: _Shown, console: Console) -> Iterator[Advance]:
    """A whole line at the start, when an item is done PLAIN_EVERY_S after the last line, every
    PLAIN_EVERY_S while nothing is done (a thread), and at the end."""
    lock = threading.Lock()
    last = [shown.clock()]
    stop = threading.Event()

    def say() -> None:
        with lock:
            last[0] = shown.clock()
            console.print(shown.line(description), markup=False, highlight=False, soft_wrap=True)

    def say_if_due() -> None:
        if shown.clock() - last[0] >= PLAIN_EVERY_S:
            say()

    def ticker() -> None:
        while not stop.wait(PLAIN_EVERY_S):
            say_if_due()

    def advance(problem: bool = False, cached: bool = False) -> None:
        shown.work.advance(problem, cached)
        say_if_due()

    say()
    thread = threading.Thread(target=ticker, name="apor-progress", daemon=True)
    thread.start()
    try:
        yield advance
    finally:
        stop.set()
        thread.join()
        say()


__all__ = ["PLAIN_EVERY_S", "Advance", "WorkLeft", "clock_time", "progress_bar"]
