"""A token bucket: the API's per-connection request limit and its one limit on "refused" log lines.

The clock is injected (``time.monotonic`` by default) so that the limit can be tested without racing the
machine: a test advances a fake clock instead of hoping that its client outruns the refill.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class TokenBucket:
    """``burst`` tokens, refilled at ``rate`` per second of ``clock``; ``take()`` spends one if there is one.

    Not thread-safe: each bucket is used from one thread (the API's event loop).
    """

    def __init__(self, rate: float, burst: float, clock: Callable[[], float] = time.monotonic):
        if not (rate >= 0 and burst >= 1):
            raise ValueError(f"a token bucket needs rate >= 0 and burst >= 1, got rate={rate!r}, burst={burst!r}")
        self.rate, self.burst = float(rate), float(burst)
        self.clock = clock
        self.level = self.burst
        self._t = clock()

    def take(self) -> bool:
        """Spend one token: True if there was one (the request goes ahead), False if the bucket is empty."""
        now = self.clock()
        # Why max(0, ...): a clock that steps back (a test's fake one) must not drain the bucket
        self.level = min(self.burst, self.level + max(0.0, now - self._t) * self.rate)
        self._t = now
        if self.level >= 1.0:
            self.level -= 1.0
            return True
        return False
