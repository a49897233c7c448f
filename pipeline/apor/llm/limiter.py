"""How many requests one URL may have in flight: a pure controller, fed with observations.

    limit = ConcurrencyLimit(LimitPolicy.adaptive(maximum=256))   # or LimitPolicy.fixed(4)
    if limit.has_room():
        ticket = limit.start(now)
        ...                                             # send the request, measure its latency
        limit.answered(ticket, latency_s, completion_tokens, now)  # or overloaded, refused, ended(ticket, now)

It reads no clock and does no I/O: the caller reports outcomes with their latency and the time
`now` (any monotonic clock), so tests script them. A fixed limit is the same machine with minimum = maximum (observations change
nothing). Small packages implementing AIMD exist, but none is established enough to depend
on; this is the usual pattern (slow start, AIMD, a latency guard), kept to what APOR needs.

Windows: a window runs from one decision to the next and closes once max(min_samples, limit / 2)
requests started in it were answered. Its latency per token is that of those requests; its
concurrency the time-average of requests in flight during it; its throughput concurrency /
latency per token (Little's law: n requests at a time, each decoding at 1 / latency per
token). Latencies are measured by the client, so the estimate is what it really got, whatever
limited it (the server, the network, its own CPU), and it holds from the first moment of a
window, before the answers of its own requests arrive.

Decisions when a window closes, in this order:
- after a multiplicative growth whose room the demand did not use (the window's concurrency not
  above the limit before it): "hold", and the growth waits for a window that uses it;
- after a multiplicative growth ("slow start" or "probe") that did not raise the throughput by
  `min_gain` x the concurrency it added (a full doubling of the requests in flight must bring
  10 %; one the demand filled by 10 % only, 1 %): "revert" to the limit before it, which
  becomes the ceiling, and leave slow start;
- latency per token above `latency_tolerance` x the best window's: "shrink" to
  `latency_back_off` x the concurrency the window actually had, which becomes the ceiling, and
  leave slow start; the best latency is raised by the same factor, so a server slowed down by
  other users' load settles at a lower limit instead of pushing it to the minimum (after an
  overshooting growth the revert comes first: back to the limit known to be good, in one step);
- the window reached the limit (at some moment `limit` requests were in flight): after an
  "ease off", "recover" by 1 / `back_off` x, up to the limit it eased off from, then go on as
  before (slow start, or steps to the ceiling found before); otherwise "slow start"
  multiplies it by `slow_start_growth`; after slow start, "step" halfway to the
  ceiling (+1 at least; +1 when there is none), so a back-off is made good in a few windows,
  and at the ceiling, every `probe_every` windows, "probe" `probe_growth` x above it;
- otherwise "hold": the demand, not the server, was the bound, or the limit is at `maximum`.

Overload (HTTP 429 or 503, a timeout) of a request started after the last back-off: "back off"
to `back_off` x min(limit, requests in flight at the signal, itself included), with the ceiling
just below that count, and leave slow start. Requests that were already in flight together at
the first signal back off once, not once each. The count at the signal, not at the request's
start: requests reach the server in another order than they were started (each opens its own
connection), so the one refused may have started with far fewer out than the server held.

A connection refused or reset before the server took the request (`refused`: what a server
whose accept queue, its listen backlog, is full does to a burst of new connections; the client
first sends such a request again at once, holding its slot, and reports it only when it was
turned away `retry.UNACCEPTED_RECONNECTS` times more) says "not so fast", not "this is the knee": "ease off" as a back-off does (same factor, same episodes),
but record no ceiling and stay in slow start; quiet windows "recover" to the limit it eased off
from (one window when the limit was full at the signal). Neither the growth the refusal
interrupted nor a recovery is judged by throughput: their windows carry the refused requests'
retries and new connections, slower for that alone. An overload, a revert or a shrink
meanwhile ends the recovery: they say where the knee is. A refusal during the recovery eases
off again, from the limit reached, so refusals that keep coming settle lower.

Why slow start starts at 16 and quadruples: a run's critical path begins when its last chain
of requests gets its first slot, so every window spent below the server's knee delays the end.
From 16, x4 reaches 256 in two windows (x2 from 8 needed five: 0.71 of the best fixed limit at
paper scale against tests/support/batching_server.py, 0.86-0.88 with x4 from 16; README "Benchmarks").
An overshoot costs one window: the revert or the latency guard takes it back.

A fixed policy (minimum = maximum) learns nothing and decides nothing.

`Slots` is the asyncio side, one per client: a limit per URL, a new request to the least busy
URL with room (waiting for one otherwise), and every released slot reports what its request
met (`LoadSignal`) to its URL's limit, with the monotonic clock `time.perf_counter`.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from apor.llm.endpoint import display_url

log = logging.getLogger("apor.llm")

#: What a failed attempt says about the URL's load: "overloaded" (429, 503, a timeout) or
#: "refused" (its connection refused or reset before the server took the request).
LoadSignal = Literal["overloaded", "refused"]


@dataclass(frozen=True)
class LimitPolicy:
    initial: int = 16
    slow_start_growth: int = 4  # x the limit per slow-start window
    minimum: int = 1
    maximum: int = 256
    min_samples: int = 8  # answers per window at the least (fewer are noise)
    min_gain: float = 0.1  # a growth must turn 10 % of the concurrency it added into throughput
    latency_tolerance: float = 2.0  # latency per token at most 2 x the best window's
    latency_back_off: float = 0.9
    back_off: float = 0.75  # on overload signals
    probe_every: int = 16  # windows at the ceiling before trying above it
    probe_growth: float = 1.25

    def __post_init__(self) -> None:
        if not 1 <= self.minimum <= self.initial <= self.maximum:
            raise ValueError(f"need 1 <= minimum <= initial <= maximum, got {self}")
        if not (isinstance(self.slow_start_growth, int) and self.slow_start_growth >= 2 and self.probe_growth > 1):
            raise ValueError(f"need an integer slow_start_growth >= 2 and probe_growth > 1, got {self}")

    @classmethod
    def fixed(cls, limit: int) -> LimitPolicy:
        return cls(initial=limit, minimum=limit, maximum=limit)

    @classmethod
    def adaptive(cls, maximum: int) -> LimitPolicy:
        return cls(initial=min(cls.initial, maximum), maximum=maximum)


@dataclass(frozen=True)
class Ticket:
    """One started request: the window it belongs to."""

    epoch: int


@dataclass(frozen=True)
class Decision:
    # "slow start" | "step" | "probe" | "hold" | "revert" | "shrink" | "back off" | "ease off" | "recover"
    action: str
    limit: int  # the limit after it


class ConcurrencyLimit:
    """The in-flight limit of one URL. See the module docstring for the rules."""

    def __init__(self, policy: LimitPolicy):
        self.policy = policy
        self.limit = policy.initial
        self.in_flight = 0
        self.decisions: Counter[str] = Counter()  # how often each action was taken
        self._fixed = policy.minimum == policy.maximum
        self._epoch = 0  # increases with every decision: a window's samples share it
        self._backoff_epoch = 0  # first epoch started after the last back-off
        self._peak = 0  # most requests in flight since the last decision
        self._slow_start = True
        self._ceiling: int | None = None  # the limit known to be enough (None: not yet)
        self._held_at_ceiling = 0
        self._best_latency: float | None = None  # best window's latency per token
        self._last: tuple[float, float] | None = None  # the last window's (throughput, concurrency)
        self._before_growth: int | None = None  # the limit before a slow start or probe, to revert to
        self._recover_to: int | None = None  # the limit an "ease off" left, to recover to (None: not recovering)
        self._window: list[tuple[float, int]] = []  # (latency_s, completion tokens) of its own requests
        self._window_started: float | None = None  # set by the first start()
        self._last_event = 0.0
        self._area = 0.0  # requests in flight x seconds, since the window started

    def __repr__(self) -> str:
        return f"ConcurrencyLimit(limit={self.limit}, in_flight={self.in_flight}, policy={self.policy})"

    def has_room(self) -> bool:
        return self.in_flight < self.limit

    def start(self, now: float) -> Ticket:
        """A request goes out at `now` (the caller checked `has_room`)."""
        self._account(now)
        self.in_flight += 1
        self._peak = max(self._peak, self.in_flight)
        return Ticket(self._epoch)

    def ended(self, ticket: Ticket, now: float) -> None:
        """A request ended in a way that says nothing about load (an HTTP 400 or 500, a cancel)."""
        self._account(now)
        self.in_flight -= 1

    def answered(self, ticket: Ticket, latency_s: float, completion_tokens: int, now: float) -> Decision | None:
        """A request was answered (HTTP 200) at `now`; the decision when this answer closed a window."""
        self._account(now)
        self.in_flight -= 1
        if self._fixed or ticket.epoch != self._epoch:
            return None  # an older epoch: the request started under another limit
        self._window.append((latency_s, max(1, completion_tokens)))
        if len(self._window) < max(self.policy.min_samples, math.ceil(self.limit / 2)):
            return None
        return self._close_window(now)

    def overloaded(self, ticket: Ticket, now: float) -> Decision | None:
        """A request met an overload signal (429, 503, timeout); the back-off, if any."""
        concurrency = self._signal(ticket, now)
        if concurrency is None:
            return None
        self._found_ceiling(concurrency - 1)
        return self._back_off("back off", concurrency, now)

    def refused(self, ticket: Ticket, now: float) -> Decision | None:
        """A request's connection was refused or reset before the server took the request (a
        full accept queue); the ease-off, if any: a back-off that records no ceiling."""
        concurrency = self._signal(ticket, now)
        if concurrency is None:
            return None
        recover_to = self.limit
        decision = self._back_off("ease off", concurrency, now)
        self._recover_to = recover_to
        return decision

    # ------------------------------------------------------------------ internals

    def _close_window(self, now: float) -> Decision:
        p = self.policy
        latencies, tokens = zip(*self._window)
        latency_per_token = sum(latencies) / sum(tokens)
        assert self._window_started is not None  # the window's requests started
        elapsed = now - self._window_started
        concurrency = self._area / elapsed if elapsed > 0 else float(self._peak)
        throughput = concurrency / latency_per_token if latency_per_token > 0 else math.inf
        last, before_growth = self._last, self._before_growth
        if self._best_latency is None or latency_per_token < self._best_latency:
            self._best_latency = latency_per_token
        if before_growth is not None and concurrency <= before_growth:
            # The demand did not use the room the growth made: it is judged by a window that does.
            decision = self._decide("hold", self.limit, now)
            self._before_growth = before_growth
            return decision
        self._last = (throughput, concurrency)
        added = max(0.0, concurrency / last[1] - 1) if last is not None and last[1] > 0 else 0.0
        gained = last is not None and throughput >= last[0] * (1 + p.min_gain * added)
        if before_growth is not None and not gained:
            self._found_ceiling(before_growth)
            return self._decide("revert", before_growth, now)
        if latency_per_token > p.latency_tolerance * self._best_latency:
            self._best_latency /= p.latency_back_off
            decision = self._decide("shrink", math.floor(min(self.limit, concurrency) * p.latency_back_off), now)
            self._found_ceiling(decision.limit)
            return decision
        if self._peak < self.limit or self.limit >= p.maximum:
            return self._decide("hold", self.limit, now)
        if self._recover_to is not None:
            return self._recover(now)
        if self._slow_start:
            return self._grow("slow start", self.limit * p.slow_start_growth, now)
        if self._ceiling is None or self.limit < self._ceiling:
            halfway = (self._ceiling - self.limit + 1) // 2 if self._ceiling is not None else 1
            return self._decide("step", self.limit + max(1, halfway), now)
        self._held_at_ceiling += 1
        if self._held_at_ceiling < p.probe_every:
            return self._decide("hold", self.limit, now)
        self._ceiling = None
        return self._grow("probe", math.ceil(self.limit * p.probe_growth), now)

    def _recover(self, now: float) -> Decision:
        """Undo an ease-off at the pace it was made, up to the limit it eased off from."""
        assert self._recover_to is not None
        paced = max(self.limit + 1, math.floor(self.limit / self.policy.back_off))
        decision = self._decide("recover", min(self._recover_to, paced), now)
        if decision.limit >= self._recover_to:
            self._recover_to = None
        return decision

    def _signal(self, ticket: Ticket, now: float) -> int | None:
        """A request ended on a load signal: the requests in flight at it (itself included,
        at most the limit), or None when it says nothing new (a fixed limit, or a request in
        flight before the last back-off: that episode was answered already)."""
        self._account(now)
        concurrency = min(self.limit, self.in_flight)  # this request and the others still out
        self.in_flight -= 1
        if self._fixed or ticket.epoch < self._backoff_epoch:
            return None
        return concurrency

    def _back_off(self, action: str, concurrency: int, now: float) -> Decision:
        decision = self._decide(action, math.floor(concurrency * self.policy.back_off), now)
        self._backoff_epoch = self._epoch
        return decision

    def _found_ceiling(self, ceiling: int) -> None:
        """A signal said where the knee is: slow start and any recovery end there."""
        self._slow_start = False
        self._ceiling = self._clamp(ceiling)
        self._recover_to = None

    def _grow(self, action: str, limit: int, now: float) -> Decision:
        before = self.limit
        decision = self._decide(action, limit, now)
        self._before_growth = before if decision.limit > before else None
        return decision

    def _decide(self, action: str, limit: int, now: float) -> Decision:
        self.limit = self._clamp(limit)
        self._epoch += 1
        self._window = []
        self._window_started = self._last_event = now
        self._area = 0.0
        self._peak = self.in_flight
        self._before_growth = None
        if action != "hold":
            self._held_at_ceiling = 0
        self.decisions[action] += 1
        return Decision(action, self.limit)

    def _account(self, now: float) -> None:
        """Add the time since the last event, at the in-flight count it had, to the window."""
        if self._window_started is None:
            self._window_started = self._last_event = now
        self._area += self.in_flight * (now - self._last_event)
        self._last_event = now

    def _clamp(self, limit: int) -> int:
        return max(self.policy.minimum, min(self.policy.maximum, limit))


class Slots:
    """Requests in flight per URL within its limit (adaptive, or fixed); a new request goes to
    the least busy URL. Every released slot reports what its request met. `on_limit` is told
    the total limit of all URLs at the start and whenever a decision changes it."""

    def __init__(self, limits: dict[str, ConcurrencyLimit], on_limit: Callable[[int], None]):
        self.limits = limits
        self.sent = {u: 0 for u in limits}
        self._on_limit = on_limit
        self._waiters: deque[asyncio.Future] = deque()
        on_limit(self._total_limit())

    def _pick(self) -> str | None:
        free = [u for u, limit in self.limits.items() if limit.has_room()]
        if not free:
            return None
        return min(free, key=lambda u: (self.limits[u].in_flight, self.sent[u]))

    async def acquire(self) -> tuple[str, Ticket]:
        while True:
            url = self._pick()
            if url is not None:
                self.sent[url] += 1
                return url, self.limits[url].start(time.perf_counter())
            waiter = asyncio.get_running_loop().create_future()
            self._waiters.append(waiter)
            try:
                await waiter
            except asyncio.CancelledError:
                if waiter in self._waiters:
                    self._waiters.remove(waiter)
                elif waiter.done() and not waiter.cancelled():
                    self._wake()  # we were woken but will not use the slot: pass it on
                raise

    def answered(self, url: str, ticket: Ticket, latency_s: float, completion_tokens: int) -> None:
        self._released(url, self.limits[url].answered(ticket, latency_s, completion_tokens, time.perf_counter()))

    def failed(self, url: str, ticket: Ticket, signal: LoadSignal | None) -> None:
        """An attempt failed: "overloaded" backs the URL's limit off, "refused" eases it off,
        anything else says nothing about load."""
        if signal is None:
            self.ended(url, ticket)
            return
        limit = self.limits[url]
        report = limit.overloaded if signal == "overloaded" else limit.refused
        self._released(url, report(ticket, time.perf_counter()))

    def ended(self, url: str, ticket: Ticket) -> None:
        """Any other outcome (an error that says nothing about load, a cancelled request)."""
        self.limits[url].ended(ticket, time.perf_counter())
        self._released(url, None)

    def _released(self, url: str, decision: Decision | None) -> None:
        if decision is not None and decision.action != "hold":
            self._on_limit(self._total_limit())
            level = logging.INFO if decision.action in ("back off", "ease off", "shrink") else logging.DEBUG
            log.log(level, "LLM in-flight limit at %s: %s to %d", display_url(url), decision.action, decision.limit)
        self._wake()

    def _total_limit(self) -> int:
        return sum(limit.limit for limit in self.limits.values())

    def _wake(self) -> None:
        """Wake as many waiters as there are free slots (a grown limit frees several at once)."""
        free = sum(max(0, limit.limit - limit.in_flight) for limit in self.limits.values())
        while free and self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(None)
                free -= 1
