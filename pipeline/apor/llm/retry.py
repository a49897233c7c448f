"""How long a request waits before it asks again, after a failed attempt or a "later".

- `delay(attempt, retry_after)`: before attempt `attempt + 1`, the server's Retry-After when it
  gave one (at most `request_timeout_s`), else capped exponential backoff with jitter: a uniform
  draw in [ceiling / 2, ceiling], ceiling = min(`backoff_max_s`, `backoff_base_s` x 2^(attempt-1)).
- `later(failure, spent_s)`: an HTTP 429 with Retry-After means "later" (the server is busy, not
  broken), not a failed attempt: wait as told plus up to `backoff_base_s` of jitter, as long as
  the request's time on such answers stays within `rate_limit_wait_s`; None otherwise.
- `reconnect(failure, reconnects)`: an attempt whose connection the server did not accept
  (transport `Failure.unaccepted`: its accept queue was full) goes again at once, up to
  `UNACCEPTED_RECONNECTS` times in a row; that is not a failed attempt and says nothing of the
  server's load: the queue has room again as soon as the server accepts its next connection.
"""

from __future__ import annotations

import random

from apor.config import LLMSettings
from apor.llm.transport import Failure

#: How many times in a row one attempt goes again at once when the server did not accept its
#: connection, before it counts as failed (and eases the URL's limit off).
UNACCEPTED_RECONNECTS = 3


class RetryPolicy:
    """The back-off of one client (see the module docstring); its jitter is its own generator."""

    def __init__(self, settings: LLMSettings):
        self.settings = settings
        self._jitter = random.Random()

    def delay(self, attempt: int, retry_after: float | None) -> float:
        """Delay before attempt `attempt + 1` (attempt >= 1)."""
        if retry_after is not None:
            return max(0.0, min(retry_after, self.settings.request_timeout_s))
        ceiling = min(self.settings.backoff_max_s, self.settings.backoff_base_s * 2 ** (attempt - 1))
        return ceiling / 2 + self._jitter.uniform(0, ceiling / 2)

    def later(self, failure: Failure, spent_s: float) -> float | None:
        """The wait before asking again when `failure` means "later" and the request's time on
        such answers (`spent_s` so far) stays within `rate_limit_wait_s`; None when it is a
        failed attempt. Jitter spreads the requests that were turned away together."""
        if failure.status != 429 or failure.retry_after is None:
            return None
        wait = failure.retry_after + self._jitter.uniform(0, self.settings.backoff_base_s)
        return wait if spent_s + wait <= self.settings.rate_limit_wait_s else None

    def reconnect(self, failure: Failure, reconnects: int) -> bool:
        """Whether an attempt that met `failure` after `reconnects` connections turned away goes
        again at once."""
        return failure.unaccepted and reconnects < UNACCEPTED_RECONNECTS
