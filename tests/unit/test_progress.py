"""The live progress bar shows what happened under it: done/total, cache hits, retries, failures."""

from __future__ import annotations

import io

from rich.console import Console

from apor.progress import progress_bar


def test_bar_counts_only_its_own_work():
    counters = {"cache_hits": 5, "retries": 2, "completion_tokens": 100}  # a client's totals so far
    out = io.StringIO()
    console = Console(file=out, width=200, force_terminal=True)
    with progress_bar("arrangements", 3, lambda: dict(counters), console=console) as advance:
        counters.update(cache_hits=7, retries=3, completion_tokens=160)
        advance(False)
        advance(True)
        advance(False)
    text = out.getvalue()
    assert "arrangements" in text and "3/3" in text
    assert "cache 2 · retries 1 · failed 1" in text
    assert "limit" not in text  # no request needed the endpoint yet


def test_bar_shows_the_current_in_flight_limit():
    counters = {"cache_hits": 0, "retries": 0, "completion_tokens": 0, "in_flight_limit": 8}
    out = io.StringIO()
    console = Console(file=out, width=200, force_terminal=True)
    with progress_bar("arrangements", 2, lambda: dict(counters), console=console) as advance:
        advance(False)
        counters["in_flight_limit"] = 32
        advance(False)
    text = out.getvalue()
    assert "limit 8" in text and "limit 32" in text


def test_disabled_bar_prints_nothing():
    out = io.StringIO()
    with progress_bar("x", 1, dict, enabled=False, console=Console(file=out)) as advance:
        advance(False)
    assert out.getvalue() == ""
