"""The console's run ops (handlers of ``console.commands``), mixed into ``console.app.ConsoleApp``: the
control loop's mode — RUN-STOP, pause, resume — and stepping it by hand. None of them takes the
modification lock: RUN-STOP and pause never wait behind a modification (``console.commands``: safety ops).
"""

from __future__ import annotations

from typing import Any

from core.errors import RetaskError
from sim2d.task.jsonable import jsonable


class RunOps:
    """``op_run_stop``, ``op_pause``, ``op_resume``, ``op_step``."""

    replay: Any
    session: Any
    loop: Any
    who: str

    def op_pause(self) -> dict:
        self.loop.pause()
        return mode_of(self.loop)

    def op_resume(self) -> dict:
        stopped = getattr(self.session, "stopped", None)
        if stopped and self.replay is None:
            raise RetaskError(f"the simulator run-stopped ({stopped}); press Reset to restart", kind="state")
        self.loop.resume()
        return mode_of(self.loop)

    def op_run_stop(self, reason: str | None = None) -> dict:
        """RUN-STOP: engages the Session's latch and returns at once (no lock, no pool, no Session call)."""
        if not reason or not reason.strip():  # Why: a blank reason is no reason to refuse a stop
            reason = "operator pressed run-stop"
        # Why who is in the reason: every viewer may stop (the safe direction), so the log says who did
        given, reason = reason, f"{reason} — by {self.who}"
        self.loop.run_stop(reason)
        if self.replay is not None:  # no robot: the playback pauses, the log's timeline is left as recorded
            return {"mode": self.loop.mode, "run_stop_reason": None, "t": jsonable(self.loop.t), "replay": True}
        self._mark("run-stop", given)  # a deque append: nothing RUN-STOP could wait on
        # t read without the session lock (a float attribute): the simulated time at the engagement
        return {"mode": self.loop.mode, "run_stop_reason": self.loop.run_stop_reason, "t": jsonable(self.session.t)}

    def op_step(self, n: int = 1) -> dict:
        self._refuse_in_replay("step")
        r, done = self.loop.step(n)
        snap = self.loop.snapshot()
        out = {"t": jsonable(snap.get("t")), "steps": done, "mode": self.loop.mode}
        if r is not None:
            out["last"] = step_summary(r)
        if done < n:
            out["run_stop_reason"] = self.loop.run_stop_reason
        return out


def mode_of(loop: Any) -> dict:
    """The reply of an op that changes the loop's mode: the mode, the RUN-STOP reason, the time."""
    snap = loop.snapshot()
    return {"mode": loop.mode, "run_stop_reason": loop.run_stop_reason, "t": jsonable(snap.get("t"))}


def step_summary(r: Any) -> dict:
    """The small JSON view of a StepResult (the full one is in telemetry)."""
    get = (lambda k, d=None: r.get(k, d)) if isinstance(r, dict) else (lambda k, d=None: getattr(r, k, d))
    return jsonable(
        {
            "t": get("t"),
            "u": get("u"),
            "followed": get("followed"),
            "qp_status": get("qp_status"),
            "step_ms": get("step_ms"),
            "satisfied_so_far": get("satisfied_so_far"),
            "active": [
                getattr(p, "name", None) if not isinstance(p, dict) else p.get("name") for p in (get("active") or ())
            ],
            "warnings": get("warnings") or (),
        }
    )
