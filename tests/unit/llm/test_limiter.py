"""The in-flight limit's decisions on scripted latencies and overload signals (no clock, no timing)."""

from __future__ import annotations

import collections
import math
from collections.abc import Callable

import pytest

from apor.llm.limiter import ConcurrencyLimit, Decision, LimitPolicy, Ticket

TOKENS = 100


class Clients:
    """`demand` requests kept in flight across windows (each answer is replaced at once, as the
    limit allows), answered oldest first after latency_per_token(requests in flight) x TOKENS,
    in virtual time: n requests in flight with latency L are answered n / L per second."""

    def __init__(self, limit: ConcurrencyLimit, demand: int = 10_000):
        self.limit, self.demand, self.now = limit, demand, 0.0
        self.out: collections.deque[Ticket] = collections.deque()

    def window(self, latency_per_token: float | Callable[[int], float]) -> Decision:
        """Answers until one closes a window; its decision."""
        per_token = latency_per_token if callable(latency_per_token) else lambda _: latency_per_token
        while True:
            while self.limit.has_room() and len(self.out) < self.demand:
                self.out.append(self.limit.start(self.now))
            latency = per_token(len(self.out)) * TOKENS
            self.now += latency / len(self.out)
            if decision := self.limit.answered(self.out.popleft(), latency, TOKENS, self.now):
                return decision

    def windows(self, n: int, latency_per_token: float | Callable[[int], float]) -> list[tuple[str, int]]:
        return [(d.action, d.limit) for d in (self.window(latency_per_token) for _ in range(n))]


def knee(at: int) -> Callable[[int], float]:
    """A server whose latency per token grows past `at` in flight (its throughput flat beyond)."""
    return lambda in_flight: 0.01 * max(1.0, in_flight / at)


def test_slow_start_grows_while_the_throughput_rises():
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=4, slow_start_growth=2, maximum=256)))
    assert clients.windows(7, 0.01) == [("slow start", n) for n in (8, 16, 32, 64, 128, 256)] + [("hold", 256)]


def test_by_default_slow_start_reaches_the_maximum_in_two_windows():
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=256)))
    assert clients.windows(3, 0.01) == [("slow start", 64), ("slow start", 256), ("hold", 256)]


def test_a_growth_that_brings_no_throughput_is_reverted_and_held():
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=8, slow_start_growth=2, maximum=256)))
    assert clients.windows(5, knee(at=32)) == [
        ("slow start", 16), ("slow start", 32), ("slow start", 64), ("revert", 32), ("hold", 32)
    ]
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=8, maximum=256)))  # x4 overshoots further
    assert clients.windows(4, knee(at=32)) == [("slow start", 32), ("slow start", 128), ("revert", 32), ("hold", 32)]


def test_a_growth_the_demand_filled_only_in_part_is_judged_by_the_concurrency_it_added():
    # 140 clients: the growth from 128 to 256 adds 12 requests in flight (+9 %) and, on a server
    # without a knee, +9 % throughput: short of 10 %, but far more than 10 % of what it added.
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=128, maximum=256)), demand=140)
    assert clients.windows(3, 0.01) == [("slow start", 256), ("hold", 256), ("hold", 256)]


def test_a_growth_the_demand_leaves_unused_waits_to_be_judged():
    # 16 clients fill the initial limit, so it grows to 64; the next windows carry the same 16
    # (a hair slower: noise) and say nothing of 64. When the demand comes, the growth is judged.
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=256)), demand=16)
    assert clients.window(0.01) == Decision("slow start", 64)
    assert clients.windows(3, 0.01001) == [("hold", 64)] * 3
    clients.demand = 10_000
    assert clients.windows(2, 0.01) == [("slow start", 256), ("hold", 256)]


def test_answers_all_at_one_instant_are_a_window_too():
    limit = ConcurrencyLimit(LimitPolicy(initial=8, slow_start_growth=2))
    for _ in range(3):  # a limit's worth of requests sent and answered at the same moment, three times
        for ticket in [limit.start(1.0) for _ in range(limit.limit)]:
            limit.answered(ticket, 0.5, TOKENS, 1.0)
    # no time elapsed: each window's concurrency is its peak (once a division by zero)
    assert limit.limit == 64 and limit.decisions["slow start"] == 3


def test_at_the_ceiling_it_probes_higher_now_and_then_and_keeps_what_helps():
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=8, maximum=256, probe_every=3)))
    while clients.window(knee(at=32)).action != "revert":
        pass
    assert clients.windows(4, knee(at=32)) == [("hold", 32), ("hold", 32), ("probe", 40), ("revert", 32)]
    # The server got faster (its knee moved to 64): the next probe is kept, then it climbs by one.
    assert clients.windows(5, knee(at=64)) == [("hold", 32), ("hold", 32), ("probe", 40), ("step", 41), ("step", 42)]


def test_demand_below_the_limit_holds_it():
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=16)), demand=5)
    assert clients.windows(3, 0.01) == [("hold", 16)] * 3


def test_latency_per_token_beyond_the_tolerance_shrinks_the_limit():
    policy = LimitPolicy(initial=16, slow_start_growth=2, maximum=128, latency_tolerance=2.0, latency_back_off=0.9)
    clients = Clients(ConcurrencyLimit(policy))
    assert clients.windows(2, 0.01) == [("slow start", 32), ("slow start", 64)]
    assert clients.window(0.015) == Decision("slow start", 128)  # 1.5 x the best: still sane, and throughput rose
    assert clients.window(0.015) == Decision("hold", 128)  # the growth paid: kept, at the maximum
    assert clients.window(0.05) == Decision("shrink", math.floor(128 * 0.9))  # 5 x the best
    # The shrunk limit is the new ceiling: no more growth while the latency stays there.
    assert clients.windows(2, 0.02) == [("hold", 115)] * 2


def test_a_growth_that_overshoots_is_reverted_before_the_latency_guard_shrinks():
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=16, slow_start_growth=2)))
    assert clients.windows(2, 0.01) == [("slow start", 32), ("slow start", 64)]
    assert clients.window(0.05) == Decision("revert", 32)  # 5 x the best and less throughput: one step back


def test_an_overload_signal_backs_off_once_per_episode():
    limit = ConcurrencyLimit(LimitPolicy(initial=40, back_off=0.75))
    in_flight = [limit.start(0.0) for _ in range(40)]
    assert limit.overloaded(in_flight[39], 1.0) == Decision("back off", 30)  # 0.75 x 40
    # The other requests of the same burst report the same overload: no further back-off.
    assert [limit.overloaded(t, 1.0) for t in in_flight[30:39]] == [None] * 9
    for t in in_flight[:30]:
        limit.answered(t, 1.0, TOKENS, 1.5)
    # A request sent after the back-off still meets it: back off again, from what was in flight.
    later = [limit.start(2.0) for _ in range(20)]
    assert limit.overloaded(later[-1], 2.5) == Decision("back off", 15)  # 0.75 x 20 in flight
    assert limit.decisions["back off"] == 2


def test_a_back_off_starts_from_what_is_in_flight_at_the_signal_not_at_the_request_start():
    # Requests reach the server in another order than they started: the first one started may
    # be the one refused, when 40 are out.
    limit = ConcurrencyLimit(LimitPolicy(initial=40, back_off=0.75))
    in_flight = [limit.start(0.0) for _ in range(40)]
    assert limit.overloaded(in_flight[0], 0.1) == Decision("back off", 30)


def test_after_a_back_off_it_steps_up_to_just_below_where_the_overload_began():
    limit = ConcurrencyLimit(LimitPolicy(initial=32, back_off=0.5))
    tickets = [limit.start(0.0) for _ in range(32)]
    assert limit.overloaded(tickets[-1], 0.5) == Decision("back off", 16)  # refused with 32 in flight
    for t in tickets[:-1]:
        assert limit.answered(t, 1.0, TOKENS, 1.0) is None  # sent under the old limit: ignored
    clients = Clients(limit)
    clients.now = 1.0
    steps = clients.windows(8, 0.01)
    assert steps[:4] == [("step", 24), ("step", 28), ("step", 30), ("step", 31)]  # halfway to 31 each window
    assert set(steps[4:]) == {("hold", 31)}


def burst_refused(clients: Clients, n: int) -> list[Decision | None]:
    """The newest `n` requests out (all started at the limit's last growth) have their
    connections refused: a server's full accept queue turned them away."""
    while clients.limit.has_room():
        clients.out.append(clients.limit.start(clients.now))
    return [clients.limit.refused(clients.out.pop(), clients.now) for _ in range(n)]


def a_later_request(limit: ConcurrencyLimit, clients: Clients) -> Ticket:
    """One request started once the limit has room again (older ones answered, and ignored)."""
    while not limit.has_room():
        limit.answered(clients.out.popleft(), 1.0, TOKENS, clients.now)
    return limit.start(clients.now)


def test_connections_refused_in_a_burst_ease_off_once_and_a_quiet_window_recovers():
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=256)))
    assert clients.window(0.01) == Decision("slow start", 64)
    # 48 new connections at once, 10 refused: 0.75 x 64, once for the whole burst.
    assert burst_refused(clients, 10) == [Decision("ease off", 48)] + [None] * 9
    # No ceiling (an overload would leave one at 63): one quiet window back at 64, then slow
    # start goes on as if the refusal had not happened.
    assert clients.windows(3, 0.01) == [("recover", 64), ("slow start", 256), ("hold", 256)]
    assert clients.limit.decisions["back off"] == 0


def test_the_growth_a_refusal_interrupted_is_not_judged_by_the_windows_after_it():
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=256)))
    assert clients.window(0.01) == Decision("slow start", 64)
    assert burst_refused(clients, 10)[0] == Decision("ease off", 48)
    assert clients.window(0.01) == Decision("recover", 64)
    # The retries and their new connections slow this window: less throughput at 64 than at 48.
    # Judged, the slow start from 16 would be reverted there; it is not judged.
    assert clients.window(0.0135) == Decision("slow start", 256)


def test_a_refusal_after_slow_start_recovers_up_to_the_ceiling_found_before():
    clients = Clients(ConcurrencyLimit(LimitPolicy(initial=8, maximum=256)))
    assert clients.windows(4, knee(at=32)) == [("slow start", 32), ("slow start", 128), ("revert", 32), ("hold", 32)]
    assert burst_refused(clients, 3)[0] == Decision("ease off", 24)
    assert clients.windows(3, knee(at=32)) == [("recover", 32), ("hold", 32), ("hold", 32)]


def test_refusals_that_keep_coming_during_the_recovery_settle_lower():
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=256)))
    assert clients.window(0.01) == Decision("slow start", 64)
    limit = clients.limit
    assert burst_refused(clients, 10)[0] == Decision("ease off", 48)
    # A request sent at the eased-off limit is refused too: ease off again, from there.
    assert limit.refused(a_later_request(limit, clients), clients.now) == Decision("ease off", 36)
    assert clients.windows(3, 0.01) == [("recover", 48), ("slow start", 192), ("slow start", 256)]


def test_an_overload_during_the_recovery_ends_it_at_the_ceiling_it_found():
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=256)))
    assert clients.window(0.01) == Decision("slow start", 64)
    limit = clients.limit
    assert burst_refused(clients, 10)[0] == Decision("ease off", 48)
    assert limit.overloaded(a_later_request(limit, clients), clients.now) == Decision("back off", 36)  # 429 at 48
    assert clients.windows(5, 0.01) == [("step", 42), ("step", 45), ("step", 46), ("step", 47), ("hold", 47)]


def test_answers_to_requests_sent_under_an_older_limit_do_not_count():
    limit = ConcurrencyLimit(LimitPolicy(initial=8, min_samples=8))
    old = [limit.start(0.0) for _ in range(8)]
    assert limit.overloaded(limit.start(0.0), 0.1) == Decision("back off", 6)
    assert [limit.answered(t, 99.0, TOKENS, 0.2) for t in old] == [None] * 8  # awful latencies, ignored
    assert limit.in_flight == 0
    clients = Clients(limit)
    clients.now = 0.2
    assert clients.window(0.01) == Decision("step", 7)


def test_a_fixed_limit_never_moves():
    limit = ConcurrencyLimit(LimitPolicy.fixed(4))
    tickets = [limit.start(0.0) for _ in range(4)]
    assert not limit.has_room()
    assert [limit.overloaded(t, 1.0) for t in tickets[:2]] + [limit.refused(t, 1.0) for t in tickets[2:]] == [None] * 4
    for now, latency in enumerate((0.01, 5.0, 0.01), start=2):
        answers = [limit.answered(t, latency, TOKENS, now) for t in [limit.start(now) for _ in range(4)]]
        assert answers == [None] * 4
    assert limit.limit == 4 and sum(limit.decisions.values()) == 0


def test_the_limit_stays_within_minimum_and_maximum():
    limit = ConcurrencyLimit(LimitPolicy(initial=2, minimum=2, maximum=6))
    clients = Clients(limit)
    assert clients.windows(3, 0.01) == [("slow start", 6), ("hold", 6), ("hold", 6)]
    for ticket in clients.out:
        limit.ended(ticket, clients.now)
    tickets = [limit.start(clients.now) for _ in range(3)]
    assert limit.overloaded(tickets[-1], clients.now) == Decision("back off", 2)
    assert limit.overloaded(limit.start(clients.now), clients.now) == Decision("back off", 2)  # not below 2


def test_policies_are_checked():
    with pytest.raises(ValueError):
        LimitPolicy(initial=300, maximum=256)
    for growth in ({"slow_start_growth": 1}, {"slow_start_growth": 2.5}, {"probe_growth": 1.0}):
        with pytest.raises(ValueError, match="growth"):
            LimitPolicy(**growth)
    assert LimitPolicy.adaptive(maximum=4).initial == 4


def test_an_adaptive_limit_never_grows_past_the_maximum_it_was_given():
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=64)))
    assert clients.windows(3, 0.01) == [("slow start", 64), ("hold", 64), ("hold", 64)]


def test_a_request_that_ended_frees_exactly_one_slot():
    limit = ConcurrencyLimit(LimitPolicy.fixed(3))
    tickets = [limit.start(0.0) for _ in range(3)]
    limit.ended(tickets[0], 1.0)
    assert limit.has_room()
    limit.start(1.0)
    assert not limit.has_room()


def test_a_window_is_judged_by_its_time_averaged_concurrency_not_its_peak():
    clients = Clients(ConcurrencyLimit(LimitPolicy.adaptive(maximum=256)), demand=16)
    limit = clients.limit
    assert clients.window(0.01) == Decision("slow start", 64)
    # A burst fills the new limit for a millisecond and is cancelled; 15 requests stay in flight
    # for the seconds the window lasts. The peak reached 64, the demand used 15 of the room.
    burst = [limit.start(clients.now) for _ in range(64 - len(clients.out))]
    for ticket in burst:
        limit.ended(ticket, clients.now + 0.001)
    clients.now += 0.001
    clients.demand = 15
    assert clients.windows(2, 0.01) == [("hold", 64), ("hold", 64)]  # the growth waits to be judged


def test_a_limit_eased_off_to_one_recovers_step_by_step_to_where_it_was():
    limit = ConcurrencyLimit(LimitPolicy(initial=8, maximum=64))
    first, second = limit.start(0.0), limit.start(0.0)
    assert limit.refused(second, 0.0) == Decision("ease off", 1)  # 0.75 x the 2 in flight
    limit.ended(first, 0.0)
    clients = Clients(limit)
    # +1 at least, x 1 / 0.75 once that is more, never past the 8 it eased off from
    assert clients.windows(7, 0.01) == [("recover", n) for n in (2, 3, 4, 5, 6, 8)] + [("slow start", 32)]


def test_at_the_minimum_a_refusal_holds_the_limit_and_the_next_full_window_grows_it():
    limit = ConcurrencyLimit(LimitPolicy(initial=1, maximum=8))
    assert limit.refused(limit.start(0.0), 0.0) == Decision("ease off", 1)  # 0.75 x 1, not below 1
    clients = Clients(limit)
    assert clients.windows(3, 0.01) == [("recover", 1), ("slow start", 4), ("slow start", 8)]


# ------------------------------------------------------------------ a closed loop in virtual time


def closed_loop(
    limit: ConcurrencyLimit,
    *,
    capacity: float,
    per_request: float,
    demand: int,
    requests: int,
    overload_above: int | None = None,
    retry_after: float = 1.0,
) -> float:
    """`demand` clients, each sending its next request when the last is answered, against a
    fluid continuous-batching server (n decoding requests advance at min(S, C / n) tokens/s),
    in virtual time; completion tokens per second over the run. Answers have 50 to 150 tokens
    (a fixed sequence). Above `overload_above` decoding, a request is refused at once and its
    client retries `retry_after` later."""
    now, ready, done, tokens = 0.0, demand, 0, 0
    decoding: list[list] = []  # [tokens left, sent at, ticket, tokens]
    retrying: list[float] = []
    while done < requests:
        while ready and limit.has_room():
            ready -= 1
            ticket = limit.start(now)
            if overload_above is not None and len(decoding) >= overload_above:
                limit.overloaded(ticket, now)
                retrying.append(now + retry_after)
            else:
                size = 50 + (37 * (done + len(decoding))) % 101
                decoding.append([float(size), now, ticket, size])
        rate = min(per_request, capacity / len(decoding)) if decoding else 0.0
        next_answer = now + min(d[0] for d in decoding) / rate if decoding else math.inf
        step_to = min(next_answer, min(retrying, default=math.inf))
        for d in decoding:
            d[0] -= rate * (step_to - now)
        now = step_to
        ready += sum(1 for t in retrying if t <= now)
        retrying = [t for t in retrying if t > now]
        for d in [d for d in decoding if d[0] <= 1e-6]:
            decoding.remove(d)
            limit.answered(d[2], now - d[1], d[3], now)
            ready += 1
            done += 1
            tokens += d[3]
    return tokens / now


def test_against_a_batching_server_it_finds_most_of_the_capacity():
    limit = ConcurrencyLimit(LimitPolicy.adaptive(maximum=256))
    throughput = closed_loop(limit, capacity=20_000, per_request=200, demand=150, requests=5000)
    assert throughput >= 0.8 * 20_000
    assert 100 <= limit.limit <= 256  # at least the server's knee (C / S = 100)


def test_against_an_overloaded_server_it_keeps_most_of_a_well_chosen_fixed_limit():
    server = dict(capacity=20_000, per_request=200, demand=150, requests=5000, overload_above=32)
    fixed = closed_loop(ConcurrencyLimit(LimitPolicy.fixed(32)), **server)
    limit = ConcurrencyLimit(LimitPolicy.adaptive(maximum=256))
    adaptive = closed_loop(limit, **server)
    assert adaptive >= 0.8 * fixed
    assert limit.limit <= 32 and limit.decisions["back off"] >= 1
