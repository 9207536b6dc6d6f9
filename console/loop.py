"""The control-loop thread: steps the Session at real time, with pause / resume / step / reset / run-stop.

Why a thread of its own: viser's GUI callbacks run on a thread pool and the API on an asyncio loop; neither
may stall the controller. Everything that changes the world goes through the Session (it holds a lock); the
loop adds only scheduling, the operator's mode (running / paused / run-stopped) and a cached telemetry
snapshot that the scene, the GUI and API subscribers read without touching the Session lock.

RUN-STOP has one owner, the Session's latch (``session.run_stop``): ``run_stop`` engages it and returns at
once — it takes no lock that a step, a modification or a batch holds, and it does not refresh from the
Session (that would wait for the session lock); it publishes the new mode in the cached snapshot and asks
the loop thread for a full snapshot. The World applies u = 0 from the moment the latch is set, a ``step(n)``
batch ends at the next step boundary, and the loop thread starts no step while it is engaged. ``pause``
and ``resume`` do not wait on the Session either.

Real time: step k is due at ``t0 + k * dt`` on the monotonic clock. When the loop falls more than
``max_lag_steps`` behind (a slow modification, a stalled machine) it does not sprint to catch up — it counts
an overrun and re-anchors, so the simulated robot never moves faster than real time.
"""

from __future__ import annotations

import gc
import logging
import math
import statistics
import sys
import threading
import time
from collections import deque
from typing import Any

from core.errors import RetaskError
from sim2d.task.rings import reach_slack as time_slack  # the console's name for it (one copy: sim2d.task.rings)

log = logging.getLogger("retask.console.loop")

RUNNING = "running"
PAUSED = "paused"
RUN_STOPPED = "run-stopped"

MAX_STEP_N = 5000
SWITCH_INTERVAL_S = 0.001
"""The interpreter's thread switch interval while a control loop runs (CPython's default: 5 ms)."""
"""Upper bound on ``step(n)``: 5000 control steps (250 s of simulated time at dt = 0.05)."""


def _finite(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _get(obj: Any, name: str, default: Any = None) -> Any:
    """Field of a dataclass-like object or a dict (the core returns dataclasses, telemetry holds dicts)."""
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


class LoopThread:
    """What the live ControlLoop and the ReplayLoop share: the thread's lifecycle (``start`` runs
    ``self._run`` on a daemon thread once; ``close`` sets ``_closed``, wakes ``_cv`` and joins) and the
    published snapshot (``snapshot``, ``version``, listeners called after each ``_publish``). Subclasses
    define ``_run``."""

    _thread_name = "retask-loop"

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._snap: dict = {}
        self._version = 0
        self._listeners: list = []

    def _publish(self, snap: dict) -> None:
        """Make ``snap`` the latest snapshot, then tell the listeners (outside ``_cv``)."""
        with self._cv:
            self._store(snap)
        self._notify_listeners()

    def _store(self, snap: dict) -> None:
        """The snapshot swap itself; the caller holds ``_cv`` (and calls ``_notify_listeners`` after it)."""
        self._snap = snap
        self._version += 1
        self._cv.notify_all()

    def _notify_listeners(self) -> None:
        for fn in list(self._listeners):
            try:
                fn()
            except Exception:  # a listener's bug must not stop the loop
                log.exception("snapshot listener failed")

    def add_listener(self, fn) -> None:
        """``fn()`` is called (on the publishing thread; keep it short) after every new snapshot."""
        self._listeners.append(fn)

    def remove_listener(self, fn) -> None:
        if fn in self._listeners:
            self._listeners.remove(fn)

    def snapshot(self) -> dict:
        """The latest published snapshot (at most one telemetry period old while running)."""
        with self._cv:
            return self._snap

    @property
    def version(self) -> int:
        return self._version

    def _run(self) -> None:
        raise NotImplementedError

    def start(self):
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=self._thread_name, daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None


class ControlLoop(LoopThread):
    """Owns the stepping thread. All public methods are thread-safe."""

    _thread_name = "retask-control-loop"

    def start(self):
        """Start stepping. Two process-wide settings first, both for RUN-STOP's thread (the API's or
        viser's loop, or the robot's stop queryable), which needs the GIL a few times between reading the
        request and replying:

        - a 1 ms thread switch interval: at CPython's 5 ms each take can wait 5 ms behind a step's Python;
        - the objects made until now (Spot, viser, numpy, the URDF: ~125 k) frozen out of the cyclic GC:
          a full collection scanned them all, 80-110 ms with every thread stopped (170-370 ms under
          load); now it scans only what was made since (< 1 ms). ``close`` unfreezes them."""
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        gc.collect()
        gc.freeze()
        return super().start()

    def close(self, timeout: float = 5.0) -> None:
        super().close(timeout)
        gc.unfreeze()  # a stopped console's objects (made before its start) can be collected again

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
        super().__init__()
        self.session = session
        self.dt = float(getattr(session, "dt", 0.05) or 0.05)
        self.realtime = realtime
        self.telemetry_period = 1.0 / telemetry_hz
        self.max_lag_steps = max_lag_steps
        self._mode = PAUSED if paused else RUNNING  # running / paused; run-stopped is the session's latch
        self._latch = session.run_stop
        self._refresh_wanted = False  # a full snapshot for the loop thread to take (after run-stop/pause)
        self._step_lock = threading.Lock()  # one stepper at a time: the thread or an explicit step(n)
        self._step_snap_at = 0.0
        self.steps = 0
        self.overruns = 0
        self.errors = 0
        self.step_ms: deque[float] = deque(maxlen=400)
        self.last_result: Any = None
        n_hist = 2 * max(5, int(history_s / self.dt / 2))  # even: a full history thins to every other sample
        self.plot_t: deque[float] = deque(maxlen=n_hist)
        """The plot's sample times: the whole run, every ``_plot_stride``-th step (issue 21 §6: the timeline
        covered only the last minute). Full, every other sample goes and the stride doubles."""
        self._plot_stride = 1
        self._plot_n = 0
        self.plot_props: dict[str, deque] = {}  # name -> deque of (t, slack, robustness)
        self.prop_text: dict[str, str] = {}
        self.trail: deque[tuple[float, float]] = deque(maxlen=3000)
        self._rate_window: deque[float] = deque(maxlen=64)
        self.refresh()

    # ------------------------------------------------------------------ operator mode

    @property
    def mode(self) -> str:
        return RUN_STOPPED if self._latch.engaged else self._mode

    @property
    def run_stop_reason(self) -> str | None:
        return self._latch.reason if self._latch.engaged else None

    def pause(self, wait_s: float | None = None) -> None:
        """No new step starts. Waits at most ``wait_s`` (default one control period) for a step in progress
        and the session lock, then publishes the paused state; a slow step is not waited for (the loop
        publishes it when it ends)."""
        with self._cv:
            if self._mode == RUNNING:
                self._mode = PAUSED
            self._cv.notify_all()
        wait = self.dt if wait_s is None else wait_s
        if self._step_lock.acquire(timeout=wait):
            try:
                lock = self.session.lock
                if lock.acquire(timeout=wait):
                    try:
                        self.refresh()  # the Session's own view, with the last step in it
                        return
                    finally:
                        lock.release()
            finally:
                self._step_lock.release()
        self._publish_mode()

    def resume(self) -> None:
        """Run at real time again; also releases a run-stop (the operator's explicit decision)."""
        reason = self.run_stop_reason
        with self._cv:
            self._mode = RUNNING
            self._cv.notify_all()
        if self._latch.release():
            log.warning("run-stop released by operator (was: %s)", reason)
        self._publish_mode()

    def resume_paused(self) -> bool:
        """Run again if paused, never releasing a run-stop (the end of a hold for an edit); True if it runs.
        A stop engaged at the same moment still wins: ``mode`` reads the latch first."""
        with self._cv:
            if self._latch.engaged or self._mode != PAUSED:
                return False
            self._mode = RUNNING
            self._cv.notify_all()
        self._publish_mode()
        return True

    def run_stop(self, reason: str = "operator pressed run-stop") -> None:
        """Stop the robot now and latch until ``resume``; returns at once, whatever is running or queued.

        The World applies u = 0 from now on (also inside a step being applied), a ``step(n)`` batch ends at
        the next step boundary, and no new step starts.
        """
        if self._latch.engage(reason):
            log.warning("RUN-STOP: %s", reason)
        with self._cv:
            self._cv.notify_all()
        self._publish_mode()

    def _publish_mode(self) -> None:
        """Put the new mode into the cached snapshot now (no Session lock) and ask for a full snapshot."""
        with self._cv:  # read and swap in one hold: a refresh in between is not overwritten by older data
            snap = dict(self._snap)
            con = self.loop_status()
            con["wall"] = time.monotonic()
            snap["console"] = con
            self._refresh_wanted = True
            self._store(snap)
        self._notify_listeners()

    def step(self, n: int = 1) -> tuple[Any, int]:
        """Advance n control steps; only while paused (deterministic tests, single-stepping).

        Returns (the last StepResult or None, steps done): fewer than n when RUN-STOP or a failure ended
        the batch at a step boundary. Subscribers see a long batch at the telemetry rate.
        """
        if isinstance(n, bool) or not isinstance(n, int):
            raise RetaskError("n must be an integer", kind="bad_request")
        if not 1 <= n <= MAX_STEP_N:
            raise RetaskError(f"n must be between 1 and {MAX_STEP_N}, got {n}", kind="bad_request")
        mode = self.mode
        if mode == RUNNING:
            raise RetaskError("the loop is running: pause first, then step", kind="state")
        if mode == RUN_STOPPED:
            raise RetaskError(f"run-stop is engaged ({self.run_stop_reason}); resume to release it", kind="state")
        result, done = None, 0
        with self._step_lock:
            published = time.monotonic()
            for _ in range(n):
                if self._latch.engaged:  # RUN-STOP ends the batch at this step boundary
                    break
                r = self._step_once()
                if r is None:  # failed (now run-stopped) or run-stopped while it ran
                    break
                result = r
                done += 1
                if time.monotonic() - published >= self.telemetry_period:  # a long batch is watched live
                    published = time.monotonic()
                    self.refresh()
            self.refresh()
        return result, done

    def reset(self) -> None:
        """Back to the scenario's initial state and spec; the loop is left paused at t = 0."""
        with self._cv:
            if self._mode == RUNNING:
                self._mode = PAUSED
        with self._step_lock:
            self.session.reset()
            self.plot_t.clear()
            self.plot_props.clear()
            self._plot_stride, self._plot_n = 1, 0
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
        self._publish(tel)
        return tel

    def loop_status(self) -> dict:
        ms = list(self.step_ms)
        rate = None
        if len(self._rate_window) >= 2:
            span = self._rate_window[-1] - self._rate_window[0]
            if span > 0:
                rate = (len(self._rate_window) - 1) / span
        return {
            "mode": self.mode,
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
            if self._latch.engaged and getattr(e, "kind", None) == "state":
                return None  # run-stopped between our check and the Session's: not a failure
            self.errors += 1
            log.exception("control step failed")
            self._latch.engage(f"control step failed: {type(e).__name__}: {e}")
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
        n, self._plot_n = self._plot_n, self._plot_n + 1
        if n % self._plot_stride:
            return
        if len(self.plot_t) == self.plot_t.maxlen:
            self._thin_plot()
        self.plot_t.append(t)
        for p in _get(r, "active", ()) or ():
            name = str(_get(p, "name", "?"))
            dq = self.plot_props.get(name)
            if dq is None:
                dq = self.plot_props[name] = deque(maxlen=self.plot_t.maxlen)
            text = _get(p, "text", name)
            if self.prop_text.get(name) is not text:  # new, or changed in place by a modification (an attribute read)
                self.prop_text[name] = str(text)
            dq.append((t, time_slack(p), _finite(_get(p, "robustness"))))
        # forget propositions that left the plotted window
        if self.plot_t:
            t_min = self.plot_t[0]
            for name in [n for n, dq in self.plot_props.items() if dq and dq[-1][0] < t_min]:
                del self.plot_props[name]

    def _thin_plot(self) -> None:
        """Every other sample of the plot's history kept, the stride doubled: the history still starts at the
        run's start, evenly spaced. New deques (the GUI thread copies the old ones meanwhile)."""
        kept = list(self.plot_t)[::2]
        keep = set(kept)
        self._plot_stride *= 2
        self.plot_t = deque(kept, maxlen=self.plot_t.maxlen)
        for name, dq in list(self.plot_props.items()):
            self.plot_props[name] = deque((r for r in dq if r[0] in keep), maxlen=dq.maxlen)

    def _take_refresh_request(self) -> bool:
        with self._cv:
            wanted, self._refresh_wanted = self._refresh_wanted, False
            return wanted

    def _run(self) -> None:
        next_due = time.monotonic()
        while True:
            if self._take_refresh_request():  # after run-stop / pause / resume: the Session's own view
                self.refresh()
            with self._cv:
                if self._closed:
                    return
                if self.mode != RUNNING:
                    self._cv.wait_for(lambda: self.mode == RUNNING or self._closed or self._refresh_wanted, 0.25)
                    next_due = time.monotonic()
                    continue
            if self.realtime:
                delay = next_due - time.monotonic()
                if delay > 0:
                    with self._cv:  # interruptible sleep: pause/run-stop/close take effect immediately
                        self._cv.wait_for(lambda: self.mode != RUNNING or self._closed, delay)
                        if self.mode != RUNNING or self._closed:
                            continue
            with self._step_lock:
                if self.mode != RUNNING:
                    continue
                self._step_once()
                if self.mode != RUNNING:  # paused / stopped meanwhile: published before pause() returns
                    self._step_snap_at = time.monotonic()
                    self.refresh()
                    continue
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
            if now - self._step_snap_at >= self.telemetry_period * 0.9:
                self._step_snap_at = now
                self.refresh()
