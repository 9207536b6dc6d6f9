"""Telemetry to every API subscriber from one task (issue 10 §1: RUN-STOP never waits behind it).

One task per subscriber, each encoding and sending its own copy, cost 200 task switches and 200 encodes
per push: 200 subscribers at 60 Hz kept the API's loop busy, and a ``run_stop`` frame waited behind
whole rounds of them (a 40 ms median, 333 ms p99 at machine load 12). Here each push is encoded once
(``seq`` counts pushes, so every subscriber gets the same bytes), written to the due subscribers without a
task switch each (websockets' ``broadcast``), ``SLICE`` of them at a time with a yield to the loop between
slices: a ``run_stop`` frame that arrives meanwhile is read after at most one slice.

Backpressure: a subscriber with more than ``BACKLOG_BYTES`` unsent is skipped for that push (it gets the
latest once it has drained), so one that stops reading holds a bounded buffer.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any

from websockets.asyncio.server import broadcast
from websockets.protocol import State

SLICE = 16
"""Subscribers written between two yields to the event loop."""
FANOUT_DUTY = 0.5
"""Largest share of the API loop's time telemetry pushes take (each push is followed by a rest)."""
BACKLOG_BYTES = 512 << 10
"""A subscriber with more unsent bytes than this is skipped (a telemetry message is < 256 KiB)."""


@dataclasses.dataclass
class _Sub:
    heartbeat: float  # s: the latest is sent again when this passes without a new one
    last: float = 0.0  # monotonic time of the last push to it (0: none yet)
    version: int | None = None  # the snapshot version it was last sent


class TelemetryFanout:
    """Subscribers (websocket connections) and the task that pushes telemetry to them (on one loop).

    ``text(seq)`` encodes the latest snapshot's telemetry with that ``seq``; ``version()`` is the latest
    snapshot's version. Each subscriber is sent every new version as soon as it exists, at most
    ``max_push_hz`` a second, and the latest again whenever its heartbeat passes without one.
    """

    def __init__(self, text: Callable[[int], str], version: Callable[[], int], max_push_hz: float,
                 busy: Callable[[], AbstractContextManager] = nullcontext):
        self._text = text
        self._busy = busy  # each push is foreground work: the predictor pauses meanwhile (sim2d.task.foreground)
        self._version = version
        self._min_gap = 1.0 / max_push_hz
        self._subs: dict[Any, _Sub] = {}
        self._wake: asyncio.Event | None = None
        self.seq = 0
        self.pushes = 0
        self.skipped = 0  # (subscriber, push) pairs left out because the subscriber had not drained
        self.busy_s = 0.0  # wall seconds spent pushing (the rest after each push keeps it <= FANOUT_DUTY)

    def add(self, ws: Any, rate_hz: float) -> None:
        """Subscribe ``ws`` (or change its rate); the first message goes out at once."""
        self._subs[ws] = _Sub(1.0 / rate_hz)
        self.notify()

    def remove(self, ws: Any) -> bool:
        """Unsubscribe ``ws``; True if it was subscribed."""
        return self._subs.pop(ws, None) is not None

    def notify(self) -> None:
        """A new snapshot (call on the loop's thread)."""
        if self._wake is not None:
            self._wake.set()

    def __len__(self) -> int:
        return len(self._subs)

    async def run(self) -> None:
        """Push until cancelled."""
        self._wake = asyncio.Event()
        while True:
            now = time.monotonic()
            version = self._version()
            due = [ws for ws, s in self._subs.items() if self._next(s, version) <= now]
            if due:
                with self._busy():
                    await self._push(due, version, now)
                # Why: pushes re-arm as soon as they end (200 subscribers at 60 Hz asked for 12 000 sends a
                # second), so the fanout took the whole loop and a run_stop frame waited in its gaps (bench/
                # runstop.py subs: p99 104 ms on a quiet machine). It rests as long as it pushed: at most
                # FANOUT_DUTY of the loop's time, whatever the machine's speed; subscribers then get the
                # latest a little later, RUN-STOP never waits for them.
                spent = time.monotonic() - now
                self.busy_s += spent
                await asyncio.sleep(spent * (1.0 - FANOUT_DUTY) / FANOUT_DUTY)
                continue
            wait = min((self._next(s, version) for s in self._subs.values()), default=None)
            try:
                await asyncio.wait_for(self._wake.wait(), None if wait is None else max(0.0, wait - now))
            except asyncio.TimeoutError:
                pass
            self._wake.clear()

    def _next(self, s: _Sub, version: int) -> float:
        """When ``s`` is due: a new version after the push gap, else the latest again after its heartbeat."""
        return s.last + (self._min_gap if s.version != version else s.heartbeat)

    async def _push(self, due: list, version: int, now: float) -> None:
        data = self._text(self.seq).encode()
        self.seq += 1
        self.pushes += 1
        for i in range(0, len(due), SLICE):
            if i:
                await asyncio.sleep(0)  # let the loop read what arrived (a run_stop) between slices
            ready = []
            for ws in due[i : i + SLICE]:
                s = self._subs.get(ws)
                if s is None:  # unsubscribed meanwhile
                    continue
                s.last, s.version = now, version
                if ws.protocol.state is not State.OPEN:
                    continue
                if ws.transport.get_write_buffer_size() > BACKLOG_BYTES:
                    self.skipped += 1
                    continue
                ready.append(ws)
            broadcast(ready, data, text=True)
