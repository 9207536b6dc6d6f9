"""The console's task ops (handlers of ``console.commands``), mixed into ``console.app.ConsoleApp``: what
changes the robot's task or world — events, modifications (and reverting one), moves, the speed limit and
Reset. Every one is refused while a log is replayed (``_refuse_in_replay``: nothing reaches a robot) and
named on the timeline with who made it.

State owned here (made by ``_setup_task_ops``): ``_modify_lock`` (one modification, or Reset, at a time)
and ``busy`` (what the console is doing now, e.g. "validating a modification…", for the page's banner).
``_refuse_in_replay`` and ``_mark`` (the timeline) are the console's own (``console.app``).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from console.runops import mode_of
from console.wire import console_error
from core.errors import RetaskError
from sim2d.task.jsonable import jsonable

log = logging.getLogger("retask.console")


class TaskOps:
    """``op_event``, ``op_modify``, ``op_revert``, ``op_move``, ``op_speed``, ``op_reset``."""

    replay: Any
    session: Any
    loop: Any
    timeline: Any
    who: str

    def _setup_task_ops(self) -> None:
        self._modify_lock = threading.Lock()  # edits are serialised: one modification at a time
        self.busy: str | None = None  # what the console is doing right now ("validating…"), for the GUI

    def op_event(self, name: str, value: bool | None = None) -> dict:
        """An event (``value`` None: a one-step pulse). Handlers take the command layer's typed, checked fields."""
        self._refuse_in_replay("event")
        self.session.event(name, value)
        log.info("event %s%s", name, "" if value is None else f"={value}")
        self._mark("event", name if value is None else f"{name} = {str(value).lower()}")
        snap = self.loop.refresh()
        return {"t": jsonable(snap.get("t")), "event": name, "value": value}

    def op_modify(self, spec: str, dry_run: bool = False, give_way: tuple[str, ...] = ()) -> dict:
        self._refuse_in_replay("modification")
        what = "validating" if dry_run else "applying"
        with self._modify_lock:
            self.busy = f"{what} a modification…"
            t0 = time.perf_counter()
            try:
                r = self.session.modify(spec, dry_run=dry_run, author=self.who, give_way=tuple(give_way))
            except RetaskError as e:
                e = console_error(e)
                log.info("modify%s refused: %s", " (dry run)" if dry_run else "", e.message)
                raise e from None
            finally:
                self.busy = None
            wall_ms = (time.perf_counter() - t0) * 1e3
            res = jsonable(r)
            if isinstance(res, dict):
                res.setdefault("wall_ms", wall_ms)
            self._after_modify(res, dry_run, wall_ms)  # console.edits: Validate's time; Apply ends a hold
            if not dry_run:
                log.info("modification applied: kinds=%s in %.1f ms", res.get("kinds"), wall_ms)
                self._mark("modification", ", ".join(res.get("kinds") or []) or "applied")
        self.loop.refresh()
        return res

    def op_move(self, entity: str, x: float, y: float) -> dict:
        self._refuse_in_replay("move")
        fx, fy = float(x), float(y)
        self.session.move(entity, fx, fy)
        self._mark("move", f"{entity} to ({fx:.2f}, {fy:.2f}) m")
        self.loop.refresh()
        return {"entity": entity, "x": fx, "y": fy}

    def op_speed(self, percent: float) -> dict:
        """Speed limit: the QP's velocity bounds (base and joints) scaled to ``percent`` % (10–100)."""
        self._refuse_in_replay("speed limit")
        p = float(percent)
        scale = self.session.set_speed(p / 100.0)
        log.info("speed limit %.0f %%", p)
        self._mark("speed", f"{p:.0f} %")
        self.loop.refresh()
        return {"speed_percent": round(scale * 100.0, 6), "speed_scale": scale}


    def op_reset(self) -> dict:
        self._refuse_in_replay("reset")
        with self._modify_lock:
            self.loop.reset()
        self.timeline.clear()  # a new run: its own time axis from t = 0
        self._mark("reset", "back to the start")
        return mode_of(self.loop)
