"""The control-loop thread: steps the Session at real time, with pause / resume / step / reset / run-stop.

Why a thread of its own: viser's GUI callbacks run on a thread pool and the API on an asyncio loop; neither
may stall the controller. Everything that changes the world goes through the Session (it holds a lock); the
loop adds only scheduling, the operator's mode (running / paused / run-stopped) and a cached telemetry
snapshot that the scene, the GUI and API subscribers read without touching the Session lock.

Real time: step k is due at ``t0 + k * dt`` on the monotonic clock. When the loop falls more than
``max_lag_steps`` behind (a slow modification, a stalled machine) it does not sprint to catch up — it counts
an overrun and re-anchors, so the simulated robot never moves faster than real time.
"""

from __future__ import annotations

import logging
import math
import statistics
import threading
import time
from collections import deque
from typing import Any

from core.errors import RetaskError

log = logging.getLogger("retask.console.loop")

RUNNING = "running"
PAUSED = "paused"
RUN_STOPPED = "run-stopped"

MAX_STEP_N = 5000
"""Upper bound on ``step(n)``: 5000 control steps (250 s of simulated time at dt = 0.05)."""


def _finite(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def time_slack(p: Any) -> float | None:
    """Seconds to spare of a reach obligation (F or the reach side of U) that is not met yet, else None.

    The core's ``PropStatus.slack`` is always seconds (None when there is no pending deadline); this keeps
    the console to reach obligations, the ones a deadline warning is about.
    """
    sl = _finite(_get(p, "slack"))
    if sl is None or _get(p, "kind") not in ("F", "U-reach") or _get(p, "met_at") is not None:
        return None
    return sl


def _get(obj: Any, name: str, default: Any = None) -> Any:
    """Field of a dataclass-like object or a dict (the core returns dataclasses, telemetry holds dicts)."""
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


class ControlLoop:
    """Owns the stepping thread. All public methods are thread-safe."""

    def __init__(
        self,
        session: Any,
        *,
        paused: bool = False,
        realtime: bool = True,
        telemetry_hz: float = 30.0,
        max_lag_steps: int = 5,
        history_s: float = 60.0,
    ):
        self.session = session
        self.dt = float(getattr(session, "dt", 0.05) or 0.05)
        self.realtime = realtime
        self.telemetry_period = 1.0 / telemetry_hz
        self.max_lag_steps = max_lag_steps
        self._mode = PAUSED if paused else RUNNING
        self.run_stop_reason: str | None = None
        self._cv = threading.Condition()
        self._step_lock = threading.Lock()  # one stepper at a time: the thread or an explicit step(n)
        self._closed = False
        self._thread: threading.Thread | None = None
        self._snap: dict = {}
        self._snap_at = 0.0
        self._step_snap_at = 0.0
        self._version = 0
        self.steps = 0
        self.overruns = 0
        self.errors = 0
        self.step_ms: deque[float] = deque(maxlen=400)
        self.last_result: Any = None
        n_hist = max(10, int(history_s / self.dt))
        self.plot_t: deque[float] = deque(maxlen=n_hist)
        self.plot_props: dict[str, deque] = {}  # name -> deque of (t, slack, robustness)
        self.prop_text: dict[str, str] = {}
        self.trail: deque[tuple[float, float]] = deque(maxlen=3000)
        self._rate_window: deque[float] = deque(maxlen=64)
        self._listeners: list = []
        self.refresh()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> ControlLoop:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="retask-control-loop", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    # ------------------------------------------------------------------ operator mode

    @property
    def mode(self) -> str:
        return self._mode

    def pause(self) -> None:
        with self._cv:
            if self._mode == RUNNING:
                self._mode = PAUSED
            self._cv.notify_all()
        self._mark_changed()

    def resume(self) -> None:
        """Run at real time again; also releases a run-stop (the operator's explicit decision)."""
        with self._cv:
            if self._mode == RUN_STOPPED:
                log.warning("run-stop released by operator (was: %s)", self.run_stop_reason)
            self._mode = RUNNING
            self.run_stop_reason = None
            self._cv.notify_all()
        self._mark_changed()

    def run_stop(self, reason: str = "operator pressed run-stop") -> None:
        """Stop the robot now and latch until ``resume``. Waits for an in-flight step to finish."""
        with self._cv:
            self._mode = RUN_STOPPED
            self.run_stop_reason = reason
            self._cv.notify_all()
        log.warning("RUN-STOP: %s", reason)
        with self._step_lock:  # the step in progress (if any) completes; no further step starts
            pass
        self._mark_changed()

    def step(self, n: int = 1) -> Any:
        """Advance exactly n control steps; only while paused (deterministic tests, single-stepping)."""
        if isinstance(n, bool) or not isinstance(n, int):
            raise RetaskError("n must be an integer", kind="bad_request")
        if not 1 <= n <= MAX_STEP_N:
            raise RetaskError(f"n must be between 1 and {MAX_STEP_N}, got {n}", kind="bad_request")
        if self._mode == RUNNING:
            raise RetaskError("the loop is running: pause first, then step", kind="state")
        if self._mode == RUN_STOPPED:
            raise RetaskError(f"run-stop is engaged ({self.run_stop_reason}); resume to release it", kind="state")
        result = None
        with self._step_lock:
            for _ in range(n):
                result = self._step_once()
                if result is None:  # failed: run-stopped
                    break
        self.refresh()
        return result

    def reset(self) -> None:
        """Back to the scenario's initial state and spec; the loop is left paused at t = 0."""
        with self._cv:
            if self._mode == RUNNING:
                self._mode = PAUSED
        with self._step_lock:
            self.session.reset()
            self.plot_t.clear()
            self.plot_props.clear()
            self.trail.clear()
            self.step_ms.clear()
            self.last_result = None
        self.refresh()

    # ------------------------------------------------------------------ snapshots

    def refresh(self) -> dict:
        """Take a fresh telemetry snapshot from the Session now (after a mutation)."""
        try:
            tel = self.session.telemetry()
        except Exception as e:  # a broken telemetry must never take the loop down
            log.exception("telemetry failed")
            tel = dict(self._snap) if self._snap else {}
            tel["telemetry_error"] = f"{type(e).__name__}: {e}"
        tel = dict(tel)
        tel["console"] = self.loop_status()
        tel["console"]["wall"] = time.monotonic()
        with self._cv:
            self._snap = tel
            self._snap_at = time.monotonic()
            self._version += 1
            self._cv.notify_all()
        for fn in list(self._listeners):
            try:
                fn()
            except Exception:
                log.exception("snapshot listener failed")
        return tel

    def add_listener(self, fn) -> None:
        """``fn()`` is called (on the refreshing thread; keep it short) after every new snapshot."""
        self._listeners.append(fn)

    def remove_listener(self, fn) -> None:
        if fn in self._listeners:
            self._listeners.remove(fn)

    def _mark_changed(self) -> None:
        self.refresh()

    def snapshot(self) -> dict:
        """The latest cached snapshot (at most one telemetry period old while running)."""
        with self._cv:
            return self._snap

    @property
    def version(self) -> int:
        return self._version

    def wait_newer(self, version: int, timeout: float) -> tuple[int, dict]:
        with self._cv:
            self._cv.wait_for(lambda: self._version != version or self._closed, timeout)
            return self._version, self._snap

    def loop_status(self) -> dict:
        ms = list(self.step_ms)
        rate = None
        if len(self._rate_window) >= 2:
            span = self._rate_window[-1] - self._rate_window[0]
            if span > 0:
                rate = (len(self._rate_window) - 1) / span
        return {
            "mode": self._mode,
            "run_stop_reason": self.run_stop_reason,
            "dt": self.dt,
            "steps": self.steps,
            "overruns": self.overruns,
            "errors": self.errors,
            "step_ms_last": ms[-1] if ms else None,
            "step_ms_median": statistics.median(ms) if ms else None,
            "step_ms_max": max(ms) if ms else None,
            "step_rate_hz": rate,
        }

    # ------------------------------------------------------------------ the thread

    def _step_once(self) -> Any:
        """One Session step with bookkeeping; on failure, run-stop with the reason (never silent)."""
        t0 = time.perf_counter()
        try:
            r = self.session.step(1)
        except Exception as e:
            self.errors += 1
            log.exception("control step failed")
            reason = f"control step failed: {type(e).__name__}: {e}"
            with self._cv:
                self._mode = RUN_STOPPED
                self.run_stop_reason = reason
            return None
        ms = (time.perf_counter() - t0) * 1e3
        self.steps += 1
        self.step_ms.append(_finite(_get(r, "step_ms")) or ms)
        self._rate_window.append(time.monotonic())
        self.last_result = r
        self._record(r)
        return r

    def _record(self, r: Any) -> None:
        t = _finite(_get(r, "t"))
        if t is None:
            return
        self.plot_t.append(t)
        for p in _get(r, "active", ()) or ():
            name = str(_get(p, "name", "?"))
            dq = self.plot_props.get(name)
            if dq is None:
                dq = self.plot_props[name] = deque(maxlen=self.plot_t.maxlen)
                self.prop_text[name] = str(_get(p, "text", name))
            dq.append((t, time_slack(p), _finite(_get(p, "robustness"))))
        # forget propositions that left the plotted window
        if self.plot_t:
            t_min = self.plot_t[0]
            for name in [n for n, dq in self.plot_props.items() if dq and dq[-1][0] < t_min]:
                del self.plot_props[name]

    def _run(self) -> None:
        next_due = time.monotonic()
        while True:
            with self._cv:
                while self._mode != RUNNING and not self._closed:
                    self._cv.wait(0.25)
                    next_due = time.monotonic()
                if self._closed:
                    return
            if self.realtime:
                delay = next_due - time.monotonic()
                if delay > 0:
                    with self._cv:  # interruptible sleep: pause/close take effect immediately
                        self._cv.wait_for(lambda: self._mode != RUNNING or self._closed, delay)
                        if self._mode != RUNNING or self._closed:
                            continue
            with self._step_lock:
                if self._mode != RUNNING:
                    continue
                self._step_once()
            if not self.realtime:
                time.sleep(0)  # let an operator's modify/telemetry take the session lock between steps
            next_due += self.dt
            lag = time.monotonic() - next_due
            if lag > self.max_lag_steps * self.dt:
                self.overruns += 1
                next_due = time.monotonic()
            # every step's result is published (throttled to telemetry_hz when dt is shorter); a refresh
            # made by an operator action in between does not count, or the step's reaction would wait
            # a whole control period to be seen
            now = time.monotonic()
            if now - self._step_snap_at >= self.telemetry_period * 0.9 or self._mode != RUNNING:
                self._step_snap_at = now
                self.refresh()
