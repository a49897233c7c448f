"""The live progress bar of long LLM jobs: done/total, cache hits, retries, failures, tokens/s,
the client's current in-flight limit, ETA."""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from typing import Iterator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


@contextmanager
def progress_bar(
    description: str, total: int, stats: Callable[[], dict], enabled: bool = True, console: Console | None = None
) -> Iterator[Callable[[bool], None]]:
    """Yields `advance(failed)`; `stats()` returns the client's counters (cache_hits, retries,
    completion_tokens, in_flight_limit) shown beside the bar. Disabled (no output) when not enabled."""
    console = console or Console(stderr=True)
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        disable=not enabled,
        refresh_per_second=4,
    )
    start = time.monotonic()
    # Counters are the client's totals since it was made; show what happened under this bar.
    baseline = stats()
    failures = 0

    def info() -> str:
        s = stats()
        elapsed = max(time.monotonic() - start, 1e-9)
        since = {k: s.get(k, 0) - baseline.get(k, 0) for k in ("cache_hits", "retries", "completion_tokens")}
        limit = s.get("in_flight_limit", 0)  # 0 until the first request needs the endpoint
        return (
            f"cache {since['cache_hits']} · retries {since['retries']} · failed {failures} · "
            f"{since['completion_tokens'] / elapsed:.1f} tok/s" + (f" · limit {limit}" if limit else "")
        )

    with progress:
        task = progress.add_task(description, total=total, info=info())

        def advance(failed: bool = False) -> None:
            nonlocal failures
            failures += failed
            progress.update(task, advance=1, info=info())

        yield advance
