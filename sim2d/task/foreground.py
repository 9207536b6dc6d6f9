"""Foreground work first: the predictor's rollout steps wait while latency-critical work runs.

Why: every thread of a console shares one interpreter lock. The background predictor is CPU-bound Python
(a rollout is hundreds of control steps of a clone), and the API's telemetry push to 200 subscribers gives
that lock up at every socket write: each write waited for the predictor's next switch, a push took
~25 ms, and a ``run_stop`` frame arriving meanwhile waited behind it (bench/runstop.py ``subs``: p99
104 ms on a quiet machine, 60-130 ms with the predictor on against <= 29 ms with it off). So work that
someone is waiting on right now marks itself ``busy()``, and the predictor calls ``pause()`` between its
rollout steps: it waits while any busy section is open, for at most ``max_wait_s`` a step, so a console
that is always busy still gets a forecast (slower), never none.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

MAX_WAIT_S = 0.05
"""Longest one rollout step waits for foreground work (s): a forecast is slowed, never starved."""


class Foreground:
    """Open busy sections (any thread) and the background's pause between its steps."""

    def __init__(self, max_wait_s: float = MAX_WAIT_S):
        self.max_wait_s = float(max_wait_s)
        self._open = 0
        self._lock = threading.Lock()
        self._idle = threading.Event()
        self._idle.set()

    @contextmanager
    def busy(self) -> Iterator[None]:
        """A section someone waits on (a telemetry push, a RUN-STOP): background work pauses meanwhile."""
        with self._lock:
            self._open += 1
            self._idle.clear()
        try:
            yield
        finally:
            with self._lock:
                self._open -= 1
                if self._open == 0:
                    self._idle.set()

    @property
    def is_busy(self) -> bool:
        return not self._idle.is_set()

    def pause(self) -> float:
        """Called by background work between two steps: wait while a busy section is open (at most
        ``max_wait_s``); the seconds waited (a work budget's deadline is moved by them)."""
        if self._idle.is_set():
            return 0.0
        t0 = time.monotonic()
        self._idle.wait(self.max_wait_s)
        return time.monotonic() - t0
