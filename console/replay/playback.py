"""Playing a ReplaySource with the live loop's reading face (``ReplayLoop``), and the task the scene draws
at the replayed time (``ReplayTask``). Nothing reaches a Session: there is no stepping, and the console
refuses every mutating op while it replays (``ConsoleApp.replay``)."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any

from console.loop import PAUSED, RUNNING, LoopThread, time_slack
from console.replay.source import ReplaySource
from core.errors import RetaskError
from core.parse import parse
from sim2d.task.session import TaskView, spec_view

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
"""Playback speeds offered (x real time)."""
HISTORY_S = 60.0
TRAIL_STEPS = 6000
"""Steps of the logged path the scene draws up to the time shown (5 min at 20 Hz)."""
TRAIL_POINTS = 1500
TRAIL_STEP_M = 0.03
"""The path keeps a point once the robot moved this far from the last one (as the live scene's trail)."""


class ReplayTask:
    """What the scene asks a Session for (``world``, ``scenario``, ``task``) with the task of the spec
    running at the replayed time, so the rings follow the logged modifications. Each spec's task is
    computed once, from its parse and abstraction alone (``sim2d.task.session.spec_view``: no automaton,
    no QP, no executor); a spec that does not parse falls back to the Session's own."""

    def __init__(self, session: Any, loop: ReplayLoop):
        self._session = session
        self._loop = loop
        self._built: dict[str, TaskView] = {}
        self.world = session.world
        self.scenario = session.scenario

    @property
    def trail(self) -> list[tuple[float, float]]:
        """The logged path up to the replayed time (the scene draws it instead of the path it saw)."""
        return self._loop.trail_points()

    @property
    def task(self) -> TaskView:
        spec = str(self._loop.snapshot().get("spec") or "")
        view = self._built.get(spec)
        if view is None:
            vocab = self._session.scenario.vocabulary
            try:
                view = spec_view(parse(spec, vocab, source="replayed spec"), vocab)
            except Exception:  # noqa: BLE001 - e.g. a spec of an older vocabulary: the initial rings
                view = self._session.task
            self._built[spec] = view
        return view


class ReplayLoop(LoopThread):
    """Plays a ReplaySource with the ControlLoop's reading interface; never touches a Session.

    ``resume`` plays, ``pause`` pauses, ``seek(t)`` jumps, ``set_speed(x)`` sets x real time. ``step``
    and ``reset`` refuse (a replay sends nothing to a robot); ``run_stop`` pauses the playback."""

    _thread_name = "retask-replay"

    def __init__(self, source: ReplaySource, *, paused: bool = True, telemetry_hz: float = 30.0):
        super().__init__()
        self.source = source
        self.dt = source.dt
        self.telemetry_period = 1.0 / telemetry_hz
        self.speed = 1.0
        self._playing = not paused
        self._t = source.t_start
        self._anchor = (time.monotonic(), self._t)  # (wall, replay t) playback is measured from
        self.steps = 0
        self.overruns = 0
        self.errors = 0
        self.run_stop_reason: str | None = None
        n_hist = max(10, int(HISTORY_S / self.dt))
        self.plot_t: deque[float] = deque(maxlen=n_hist)
        self.plot_props: dict[str, deque] = {}
        self.prop_text: dict[str, str] = {}
        self.trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        """The logged path up to the step shown (the scene draws it: ``ReplayTask.trail``)."""
        self._trail_i = -1  # the last step in ``trail``
        self._trail_lock = threading.Lock()
        self.refresh()

    # ------------------------------------------------------------------ playback

    @property
    def mode(self) -> str:
        return RUNNING if self._playing else PAUSED

    @property
    def t(self) -> float:
        return self._t

    def pause(self, wait_s: float | None = None) -> None:
        with self._cv:
            self._playing = False
        self.refresh()

    def resume(self) -> None:
        with self._cv:
            if self._t >= self.source.t_end:  # played to the end: Play starts again
                self._t = self.source.t_start
            self._anchor = (time.monotonic(), self._t)
            self._playing = True
            self._cv.notify_all()
        self.refresh()

    def run_stop(self, reason: str = "") -> None:
        """Nothing to stop in a replay: RUN-STOP pauses the playback (and never waits)."""
        with self._cv:
            self._playing = False
        self.refresh()

    def seek(self, t: float) -> float:
        """Jump to sim time ``t`` (clamped to the run); returns the time of the step shown."""
        src = self.source
        t = min(max(float(t), src.t_start), src.t_end)
        with self._cv:
            self._t = t
            self._anchor = (time.monotonic(), t)
        return float(self.refresh().get("t"))

    def set_speed(self, speed: float) -> float:
        if speed not in SPEEDS:
            raise RetaskError(f"replay speed must be one of {', '.join(f'{s:g}' for s in SPEEDS)}, got {speed!r}",
                              kind="bad_request")
        with self._cv:
            self._anchor = (time.monotonic(), self._t)
            self.speed = float(speed)
        self.refresh()  # Why: paused, nothing else publishes, and the page kept showing the old speed
        return self.speed

    def load(self, source: ReplaySource) -> None:
        """Play another log from its start (paused)."""
        with self._cv:
            self.source = source
            self.dt = source.dt
            self._playing = False
            self._t = source.t_start
            self._anchor = (time.monotonic(), self._t)
            self.prop_text.clear()
        with self._trail_lock:
            self.trail.clear()
            self._trail_i = -1
        self.refresh()

    def step(self, n: int = 1) -> tuple[Any, int]:
        raise RetaskError("replay: there is no robot to step (use the replay time slider)", kind="state")

    def reset(self) -> None:
        raise RetaskError("replay: there is no robot to reset (seek to the start instead)", kind="state")

    # ------------------------------------------------------------------ snapshots

    def refresh(self) -> dict:
        src = self.source
        i = src.index(self._t)
        snap = src.snapshot(i)
        self._fill_plot(i)
        self._fill_trail(i)
        snap["console"] = self.loop_status()
        snap["console"]["wall"] = time.monotonic()
        snap["replay"] = self.replay_status()
        self._publish(snap)
        return snap

    def _fill_plot(self, i: int) -> None:
        """The slack plot's window (the last HISTORY_S seconds up to step i), rebuilt from the log."""
        src = self.source
        lo = max(0, i + 1 - self.plot_t.maxlen)
        self.plot_t.clear()
        props: dict[str, deque] = {}
        for t, ob in src.obligations_between(lo, i + 1):
            self.plot_t.append(t)
            for p in (ob or {}).get("active") or ():
                name = str(p.get("name", "?"))
                props.setdefault(name, deque(maxlen=self.plot_t.maxlen)).append((t, time_slack(p), p.get("robustness")))
                self.prop_text[name] = str(p.get("text", name))  # the latest: a modification may change it
        self.plot_props = props

    def _fill_trail(self, i: int) -> None:
        """The robot's path over the last TRAIL_STEPS steps up to step i, from the log: extended while the
        playback goes on, rebuilt after a seek. Why: the scene drew the path it had seen, so a seek drew a
        straight line from the start to the time shown instead of the logged detours (issue 21 §4)."""
        with self._trail_lock:
            if i == self._trail_i:
                return
            lo = max(0, i + 1 - TRAIL_STEPS)
            if not (self._trail_i < i and self._trail_i + 1 >= lo):
                self.trail.clear()
                self._trail_i = lo - 1
            for x, y in self.source.positions_between(self._trail_i + 1, i + 1):
                if not self.trail or math.hypot(x - self.trail[-1][0], y - self.trail[-1][1]) > TRAIL_STEP_M:
                    self.trail.append((x, y))
            self._trail_i = i

    def trail_points(self) -> list[tuple[float, float]]:
        with self._trail_lock:
            return list(self.trail)

    def replay_status(self) -> dict:
        src = self.source
        return {"path": src.path, "t": self._t, "t_start": src.t_start, "t_end": src.t_end, "speed": self.speed,
                "playing": self._playing, "runs": src.runs, "run": src.shown, "run_steps": list(src.run_steps)}

    def loop_status(self) -> dict:
        return {"mode": self.mode, "run_stop_reason": None, "dt": self.dt, "steps": self.source.index(self._t),
                "overruns": 0, "errors": 0, "step_ms_last": None, "step_ms_median": None, "step_ms_max": None,
                "step_rate_hz": None, "replay": True}

    def _run(self) -> None:
        while True:
            with self._cv:
                if self._closed:
                    return
                if not self._playing:
                    self._cv.wait_for(lambda: self._playing or self._closed, 0.25)
                    continue
                self._cv.wait_for(lambda: self._closed or not self._playing, self.telemetry_period)
                if self._closed or not self._playing:
                    continue
                wall0, t0 = self._anchor
                self._t = min(t0 + (time.monotonic() - wall0) * self.speed, self.source.t_end)
                if self._t >= self.source.t_end:
                    self._playing = False
            self.refresh()
