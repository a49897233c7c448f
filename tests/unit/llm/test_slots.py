"""The asyncio side of the in-flight limits (`Slots`): which URL a request gets, who waits, who is
woken, what the total limit reported to the progress bar is, and what the log says."""

from __future__ import annotations

import asyncio
import logging

from apor.llm.limiter import ConcurrencyLimit, LimitPolicy, Slots

A, B = "http://a.test/v1", "http://b.test/v1"
TOKENS = 100


def slots(**policies: LimitPolicy) -> tuple[Slots, list[int]]:
    """Slots over URLs a and b (keyword `a`, `b`), and the totals it reported."""
    totals: list[int] = []
    urls = {"a": A, "b": B}
    return Slots({urls[k]: ConcurrencyLimit(p) for k, p in policies.items()}, totals.append), totals


async def settle() -> None:
    """Let every task that can run, run (no clock: a few turns of the event loop)."""
    for _ in range(5):
        await asyncio.sleep(0)


def test_a_request_goes_to_the_least_busy_url_and_ties_to_the_one_sent_least():
    async def scenario():
        s, totals = slots(a=LimitPolicy.fixed(2), b=LimitPolicy.fixed(1))
        first = await s.acquire()
        second = await s.acquire()
        third = await s.acquire()
        assert [first[0], second[0], third[0]] == [A, B, A]  # b is full at 1
        for url, ticket in (first, second, third):
            s.ended(url, ticket)
        # both idle again; a was sent two, b one: the next goes to b, then a (b busy)
        assert [(await s.acquire())[0] for _ in range(2)] == [B, A]
        assert s.sent == {A: 3, B: 2} and totals == [3]

    asyncio.run(scenario())


def test_a_request_without_room_waits_until_a_slot_is_released():
    async def scenario():
        s, _ = slots(a=LimitPolicy.fixed(1))
        url, ticket = await s.acquire()
        waiting = asyncio.create_task(s.acquire())
        await settle()
        assert not waiting.done()
        s.ended(url, ticket)
        assert (await waiting)[0] == A
        assert s.limits[A].in_flight == 1

    asyncio.run(scenario())


def test_a_grown_limit_wakes_as_many_waiters_as_it_freed_and_reports_the_new_total():
    # one answer closes a window (min_samples 1) and slow start multiplies 1 by 4
    s, totals = slots(a=LimitPolicy(initial=1, maximum=8, min_samples=1), b=LimitPolicy.fixed(2))
    async def scenario():
        held = [await s.acquire() for _ in range(3)]  # a: 1, b: 2, all full
        waiters = [asyncio.create_task(s.acquire()) for _ in range(4)]
        await settle()
        assert not any(w.done() for w in waiters)
        url, ticket = next(h for h in held if h[0] == A)
        s.answered(url, ticket, 0.5, TOKENS)
        await settle()
        assert [w.done() for w in waiters] == [True, True, True, True]
        assert [w.result()[0] for w in waiters] == [A] * 4
        return totals

    assert asyncio.run(scenario()) == [3, 6]  # 1 + 2 at the start, 4 + 2 after the slow start


def test_a_waiter_cancelled_after_it_was_woken_passes_its_slot_on():
    async def scenario():
        s, _ = slots(a=LimitPolicy.fixed(1))
        url, ticket = await s.acquire()
        first = asyncio.create_task(s.acquire())
        second = asyncio.create_task(s.acquire())
        await settle()
        s.ended(url, ticket)  # wakes the first waiter ...
        first.cancel()  # ... which is cancelled before it takes the slot
        await settle()
        assert first.cancelled()
        assert second.done() and second.result()[0] == A
        assert s.limits[A].in_flight == 1

    asyncio.run(scenario())


def test_a_waiter_cancelled_while_waiting_takes_no_slot_from_the_next():
    async def scenario():
        s, _ = slots(a=LimitPolicy.fixed(1))
        url, ticket = await s.acquire()
        gone = asyncio.create_task(s.acquire())
        await settle()
        gone.cancel()
        await settle()
        later = asyncio.create_task(s.acquire())
        await settle()
        s.ended(url, ticket)
        assert (await later)[0] == A

    asyncio.run(scenario())


def test_an_overload_backs_the_url_off_a_refusal_eases_it_off_and_the_log_says_so(caplog):
    async def scenario():
        s, totals = slots(a=LimitPolicy(initial=8, maximum=64), b=LimitPolicy(initial=8, maximum=64))
        held = [await s.acquire() for _ in range(16)]
        with caplog.at_level(logging.INFO, logger="apor.llm"):
            s.failed(*next(h for h in held if h[0] == A), "overloaded")
            s.failed(*next(h for h in held if h[0] == B), "refused")
        assert (s.limits[A].limit, s.limits[B].limit) == (6, 6)  # 0.75 x 8 in flight
        assert (s.limits[A].decisions["back off"], s.limits[B].decisions["ease off"]) == (1, 1)
        assert totals == [16, 14, 12]
        assert caplog.messages == [
            f"LLM in-flight limit at {A}: back off to 6",
            f"LLM in-flight limit at {B}: ease off to 6",
        ]

    asyncio.run(scenario())


def test_a_failure_that_says_nothing_about_load_frees_the_slot_and_moves_no_limit(caplog):
    async def scenario():
        s, totals = slots(a=LimitPolicy(initial=2, maximum=8))
        url, ticket = await s.acquire()
        await s.acquire()
        waiting = asyncio.create_task(s.acquire())
        await settle()
        with caplog.at_level(logging.DEBUG, logger="apor.llm"):
            s.failed(url, ticket, None)
        assert (await waiting)[0] == A
        assert s.limits[A].limit == 2 and sum(s.limits[A].decisions.values()) == 0
        assert totals == [2] and caplog.messages == []

    asyncio.run(scenario())


def test_a_hold_reports_nothing_and_a_growth_logs_at_debug_only(caplog):
    # min_samples 1: every answer closes a window
    s, totals = slots(a=LimitPolicy(initial=1, maximum=2, min_samples=1))

    async def scenario():
        with caplog.at_level(logging.DEBUG, logger="apor.llm"):
            s.answered(*await s.acquire(), 0.5, TOKENS)  # full at 1: slow start to 2 (the maximum)
            held = [await s.acquire() for _ in range(2)]
            s.answered(*held[0], 0.5, TOKENS)  # at the maximum: hold
        return [(r.levelno, r.getMessage()) for r in caplog.records]

    records = asyncio.run(scenario())
    assert records == [(logging.DEBUG, f"LLM in-flight limit at {A}: slow start to 2")]
    assert totals == [1, 2]


def test_the_log_never_shows_a_urls_password(caplog):
    url = "http://user:secret@c.test/v1"
    s = Slots({url: ConcurrencyLimit(LimitPolicy(initial=4))}, lambda total: None)

    async def scenario():
        held = [await s.acquire() for _ in range(4)]
        with caplog.at_level(logging.INFO, logger="apor.llm"):
            s.failed(*held[-1], "overloaded")

    asyncio.run(scenario())
    assert caplog.messages == ["LLM in-flight limit at http://c.test/v1: back off to 3"]
