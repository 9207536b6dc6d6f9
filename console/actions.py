"""Operator actions from the page, applied one at a time in the order they were clicked, each acknowledged.

Why: viser runs plain callbacks on a 32-thread pool, so two quick clicks (Resume, then an event) could run
in either order or side by side, and nothing in the page said whether a click had landed. The GUI's
callbacks are coroutines (viser runs those on its event loop, in message order) that only ``submit`` here;
one worker thread runs the actions first-in first-out and records an :class:`Ack` for each, which the page
shows under the banner. RUN-STOP and Pause do not queue: a safety path never waits behind other work.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from core.errors import RetaskError

log = logging.getLogger("retask.console.actions")

QUEUED, DONE, REFUSED, FAILED = "queued", "done", "refused", "failed"
KEEP_ACKS = 50


@dataclass(frozen=True)
class Ack:
    """What became of one click: ``status`` is queued, done, refused (the op said no, with why) or failed."""

    seq: int
    label: str
    client_id: Any
    status: str = QUEUED
    detail: str = ""
    wall: float = 0.0


class ActionQueue:
    """FIFO of GUI actions run by one worker thread. ``fn()`` returns the acknowledgement's text."""

    def __init__(self, on_change: Callable[[], None] | None = None):
        self._cv = threading.Condition()
        self._todo: deque[tuple[int, Callable[[], str]]] = deque()
        self._acks: deque[Ack] = deque(maxlen=KEEP_ACKS)
        self._seq = 0
        self._closed = False
        self.on_change = on_change
        self._thread = threading.Thread(target=self._work, name="retask-gui-actions", daemon=True)
        self._thread.start()

    def submit(self, label: str, fn: Callable[[], str], client_id: Any = None) -> Ack:
        """Queue ``fn``; never blocks (called on viser's event loop, so the queue order is the click order)."""
        with self._cv:
            self._seq += 1
            ack = Ack(self._seq, label, client_id, QUEUED, "", time.time())
            self._acks.append(ack)
            self._todo.append((ack.seq, fn))
            self._cv.notify_all()
        self._changed()
        return ack

    def record(self, label: str, status: str, detail: str, client_id: Any = None) -> Ack:
        """An action that did not queue (RUN-STOP, Pause, a refusal at the door) in the same list."""
        with self._cv:
            self._seq += 1
            ack = Ack(self._seq, label, client_id, status, detail, time.time())
            self._acks.append(ack)
        self._changed()
        return ack

    def recent(self, n: int = 5) -> list[Ack]:
        """The last ``n`` acknowledgements, newest first."""
        with self._cv:
            return list(self._acks)[-n:][::-1]

    def get(self, seq: int) -> Ack | None:
        with self._cv:
            return next((a for a in self._acks if a.seq == seq), None)

    def wait_idle(self, timeout: float) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: not self._todo and not self._busy, timeout)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(5)

    _busy = False

    def _work(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._todo or self._closed)
                if self._closed:
                    return
                seq, fn = self._todo.popleft()
                self._busy = True
            try:
                status, detail = DONE, fn() or "done"
            except RetaskError as e:
                status, detail = REFUSED, e.message
            except Exception as e:  # a bug in one action must not stop the ones behind it
                log.exception("gui action failed")
                status, detail = FAILED, f"{type(e).__name__}: {e}"
            with self._cv:
                self._set(seq, status, detail)
                self._busy = False
                self._cv.notify_all()
            self._changed()

    def _set(self, seq: int, status: str, detail: str) -> None:
        for i, a in enumerate(self._acks):
            if a.seq == seq:
                self._acks[i] = replace(a, status=status, detail=detail)
                return

    def _changed(self) -> None:
        if self.on_change is not None:
            try:
                self.on_change()
            except Exception:
                log.exception("acknowledgement display failed")
