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


class Clock:
    """The bar's clock, moved by the test: the ETA and the plain lines' cadence are figures of
    the times it is given, so they are checked exactly, without waiting."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _plain_console(width: int = 80) -> tuple[Console, io.StringIO]:
    out = io.StringIO()  # not a terminal: make, nohup, a log file
    return Console(file=out, width=width), out


def test_the_eta_is_the_work_left_at_the_rate_of_the_work_that_needed_a_request():
    """Issue 29: 20 answers from the cache at once, then 23 requests by 9 min 19 s, finishing in
    bursts of four: 100 items left at 559 s / 23 is 40 min 30 s (a rate over the last seconds,
    or one counting the cache hits, said a few minutes)."""
    clock, (console, out) = Clock(), _plain_console()
    with progress_bar("TidyBot-Random", 143, dict, console=console, problem="unanswered", clock=clock) as advance:
        for _ in range(20):
            advance(cached=True)
        for burst in range(6):
            clock.now += 559 / 6
            for _ in range(4 if burst < 5 else 3):
                advance(problem=True)
    last = out.getvalue().splitlines()[-1]
    assert last == ("TidyBot-Random 43/143 · cache 0 · retries 0 · unanswered 23 · 0.0 tok/s · "
                    "elapsed 0:09:19 · ETA 0:40:30")


def test_the_eta_is_unknown_until_an_item_needed_a_request():
    clock, (console, out) = Clock(), _plain_console()
    with progress_bar("arrangements", 3, dict, console=console, clock=clock) as advance:
        clock.now += 5
        advance(cached=True)
    assert out.getvalue().splitlines()[-1].endswith("elapsed 0:00:05 · ETA -:--:--")


def test_off_a_terminal_a_whole_plain_line_comes_every_30_s_and_at_the_end():
    clock, (console, out) = Clock(), _plain_console(width=40)
    counters = {"cache_hits": 0, "retries": 0, "completion_tokens": 0, "in_flight_limit": 2}
    with progress_bar("arrangements", 10, lambda: dict(counters), console=console, clock=clock) as advance:
        for _ in range(10):
            clock.now += 10
            advance()
    lines = out.getvalue().splitlines()
    assert [line.split(" · ")[0] for line in lines] == ["arrangements 0/10", "arrangements 3/10", "arrangements 6/10",
                                                        "arrangements 9/10", "arrangements 10/10"]
    assert lines[1] == ("arrangements 3/10 · cache 0 · retries 0 · failed 0 · 0.0 tok/s · limit 2 · "
                        "elapsed 0:00:30 · ETA 0:01:10")  # longer than the 40 columns, and whole
    assert "\x1b" not in out.getvalue() and "\r" not in out.getvalue()
