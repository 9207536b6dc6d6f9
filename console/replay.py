"""Replay (issue 14 §3): a recorded run played back in the console's own scene, panels and timeline.

Why a source with the loop's face: the scene, the GUI and the API read the console through
``app.loop`` (``snapshot()``, ``mode``, ``plot_t``/``plot_props``, listeners). ``ReplaySource`` turns an
MCAP run log (``sim2d.task.mcap_log``, written by ``retask sim --log`` or by the console) into the same snapshot
dicts the live ControlLoop publishes, indexed by the logged control steps; ``ReplayLoop`` plays them at
``speed`` x real time with play / pause / seek. Nothing reaches a Session: there is no stepping, and the
console refuses every mutating op while it replays (``ConsoleApp.replay``).

One run of a log is played at a time: the first with control steps, or the one asked for
(``ReplaySource(path, run=k)``; the API's ``seek`` with ``run``, the Replay folder's Run dropdown). A
console's Reset starts a new ``/run`` record; all are counted in ``ReplaySource.runs`` (their steps in
``run_steps``), the one played is ``ReplaySource.shown``.
"""

from __future__ import annotations

import bisect
import logging
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from array import array
from collections import OrderedDict, deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from console.loop import PAUSED, RUNNING, LoopThread, time_slack
from console.wire import TOKEN_ENV
from core.errors import RetaskError
from core.parse import parse
from core.runtime import Executor
from sim2d.task.mcap_log import ChunkRef, LogReader, decode
from sim2d.task.session import TaskView, task_view

log = logging.getLogger("retask.console.replay")

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
"""Playback speeds offered (x real time)."""
WARNING_SHOW_S = 10.0
"""A logged warning is shown for this long after it was raised (as telemetry shows world warnings)."""
HISTORY_S = 60.0
TRAIL_STEPS = 6000
"""Steps of the logged path the scene draws up to the time shown (5 min at 20 Hz)."""
TRAIL_POINTS = 1500
TRAIL_STEP_M = 0.03
"""The path keeps a point once the robot moved this far from the last one (as the live scene's trail)."""


def _number(v: Any, default: float, path: str) -> float:
    """A logged number (``default`` when absent); a located error when it is not a finite number."""
    if v is None:
        return default
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RetaskError(f"{path}: a logged number is {str(v)[:40]!r}", kind="bad_log")
    return float(v)


def _mark_text(topic: str, m: dict) -> tuple[str, str] | None:
    """(timeline kind, text) of a logged record, or None for records the timeline does not show."""
    if topic == "/event":
        v = m.get("value")
        return "event", str(m.get("name")) + ("" if v is None else f" = {str(v).lower()}")
    if topic == "/modification" and m.get("ok", True):
        return "modification", ", ".join(m.get("kinds") or []) or "applied"
    if topic == "/warning":
        return ("run-stop" if m.get("kind") == "runstop" else "warning"), str(m.get("text") or m.get("kind"))
    if topic == "/move":
        return "move", f"{m.get('entity')} to ({m.get('x', 0):.2f}, {m.get('y', 0):.2f}) m"
    if topic == "/speed":
        return "speed", f"{100 * float(m.get('speed_scale') or 0):.0f} %"
    return None


MAX_MARKS = 20_000
"""Records kept per small topic (events, modifications, warnings, feedback, speed, moves) of the run
played; past it the oldest are dropped (counted in ``ReplaySource.dropped``): memory stays bounded."""
CACHE_CHUNKS = 96
"""Decoded chunks kept (the slack plot's 60 s window is ~40 of the writer's 32 KiB chunks)."""
_SMALL = ("/event", "/modification", "/warning", "/feedback", "/speed", "/move")


class ReplaySource:
    """The snapshots of one logged run, by control step, read by streaming (issue 19 §3).

    Opening walks the file once (``sim2d.task.mcap_log.LogReader``: every record, chunk and message bounded,
    every message checked) and keeps only an index: per chunk of the run played, its place in the file,
    its first and last step time and its step count; the small topics (events, modifications, warnings,
    feedback, speed, moves; at most MAX_MARKS each) and the ``/run`` record. A step's ``/state``,
    ``/control`` and ``/obligations`` are read back from their chunk when shown (CACHE_CHUNKS decoded chunks
    kept). Memory is O(chunks), not O(records). Raises RetaskError naming the file (and the byte, for a
    malformed or oversized record) if it is no run log or holds no steps."""

    def __init__(self, path: str | Path, run: int | None = None):
        self.path = str(path)
        if not Path(self.path).is_file():
            raise RetaskError(f"{self.path}: no such log file")
        if run is not None and (isinstance(run, bool) or not isinstance(run, int) or run < 1):
            raise RetaskError(f"{self.path}: run must be a whole number from 1, got {str(run)[:40]!r}",
                              kind="bad_request")
        self._want = run
        self.run: dict | None = None
        self.runs = 0
        self.shown = 0
        """Which run is played (1-based): ``run`` if given, else the first with control steps (a Reset before
        any step leaves an empty run, e.g. a console reset at t = 0)."""
        self.run_steps: list[int] = []
        """Control steps (``/state`` records) of each run of the file, in order (the operator picks one)."""
        self.dropped = 0
        self._reader = LogReader(self.path)
        try:
            self._index()
        except BaseException:
            self._reader.close()
            raise
        self._cache: OrderedDict[int, list[tuple[str, dict]]] = OrderedDict()
        self._cache_lock = threading.Lock()
        self.events = list(self._small["/event"])
        self.modifications = [m for m in self._small["/modification"] if m.get("ok", True)]
        self.warnings = list(self._small["/warning"])
        self.feedback = list(self._small["/feedback"])
        self.speeds = list(self._small["/speed"])
        self.dt = _number(self.run.get("dt"), 0.05, self.path)
        # (t, kind, text, who): a modification's author when the log names it, else "log"
        self.marks: list[tuple[float, str, str, str]] = sorted(
            (float(m["t"]), *kt, str(m.get("author") or "log"))
            for topic in ("/event", "/modification", "/warning", "/move", "/speed")
            for m in self._small[topic]
            if (kt := _mark_text(topic, m)) is not None
        )
        del self._small

    def _index(self) -> None:
        """One pass over the file: the run played, its chunks (place, first/last step time, step count,
        where in the chunk the run starts and ends) and its small topics."""
        self._small: dict[str, deque] = {t: deque(maxlen=MAX_MARKS) for t in _SMALL}
        refs: list[ChunkRef] = []
        first, last = array("d"), array("d")  # per chunk: its first and last step time
        cum = array("q", [0])  # steps before chunk k
        bounds: list[tuple[int, int | None]] = []  # the run's messages in chunk k: [lo, hi)
        t_start = math.nan
        for ref, msgs in self._reader.groups():
            inside = self.run is not None and self.runs == self.shown  # the chunk starts in the run played
            lo, hi, n, t0, t1 = 0, None, 0, math.nan, math.nan
            for j, (topic, ns, data) in enumerate(msgs):
                if topic == "/run":
                    run = decode(self.path, topic, ns, data)
                    self.runs += 1
                    self.run_steps.append(0)
                    if self._want is None:  # the first run, or the one played had no steps
                        take = self.run is None or cum[-1] + n == 0
                    else:
                        take = self.runs == self._want
                    if take:
                        self.run, self.shown, inside = run, self.runs, True
                        refs, bounds, lo, n, t_start = [], [], j + 1, 0, math.nan
                        del first[:], last[:], cum[1:]
                        for d in self._small.values():
                            d.clear()
                    elif hi is None and self.run is not None and self.runs == self.shown + 1:
                        hi = j  # a later run (after a Reset) has its own task time: not played with this one
                    continue
                if topic == "/state" and self.run_steps:
                    self.run_steps[-1] += 1
                if self.run is None or self.runs != self.shown:
                    continue
                msg = decode(self.path, topic, ns, data)  # every message of the run is checked, once
                if topic == "/state":
                    t1 = float(msg["t"])
                    t0 = t1 if n == 0 else t0
                    n += 1
                    t_start = t1 if math.isnan(t_start) else t_start
                elif topic in self._small:
                    d = self._small[topic]
                    self.dropped += len(d) == d.maxlen
                    d.append(msg)
            if inside:
                prev = last[-1] if len(last) else -math.inf
                refs.append(ref)
                bounds.append((lo, hi))
                first.append(t0 if n else prev)
                last.append(t1 if n else prev)
                cum.append(cum[-1] + n)
        if self._want is not None and (self.run is None or cum[-1] == 0):
            raise RetaskError(f"{self.path}: there is no run {self._want} with control steps (the log holds "
                              f"{self.runs} run{'s' if self.runs != 1 else ''})", kind="bad_request")
        if self.run is None or cum[-1] == 0:
            raise RetaskError(f"{self.path}: not a retask run log (no /run record or no /state records)")
        self._refs, self._bounds, self._first, self._last, self._cum = refs, bounds, first, last, cum
        self.steps = int(cum[-1])
        self.t_start = float(t_start)
        self.t_end = float(max(last))

    def close(self) -> None:
        self._reader.close()

    def _chunk(self, k: int) -> list[tuple[str, dict]]:
        """The run's decoded messages of chunk k (cached), ``(topic, message)`` in file order."""
        with self._cache_lock:
            got = self._cache.get(k)
            if got is not None:
                self._cache.move_to_end(k)
                return got
            lo, hi = self._bounds[k]
            msgs = self._reader.read(self._refs[k])[lo:hi]
            got = [(topic, decode(self.path, topic, ns, data)) for topic, ns, data in msgs
                   if topic in ("/state", "/control", "/obligations")]
            self._cache[k] = got
            if len(self._cache) > CACHE_CHUNKS:
                self._cache.popitem(last=False)
            return got

    def _where(self, i: int) -> tuple[int, int]:
        """(chunk, step within it) of step i."""
        i = min(max(0, int(i)), self.steps - 1)
        k = bisect.bisect_right(self._cum, i) - 1
        while self._cum[k + 1] == self._cum[k]:  # a chunk without steps
            k += 1
        return k, i - self._cum[k]

    def step(self, i: int) -> tuple[dict, dict | None, dict | None]:
        """(/state, /control, /obligations) of step i; the latter two None when the log has none for it
        (they follow their /state, possibly in the next chunk)."""
        k, j = self._where(i)
        states = [m for topic, m in self._chunk(k) if topic == "/state"]
        s = states[j]
        t9 = round(float(s["t"]), 9)
        found: dict[str, dict] = {}
        for kk in (k, k + 1):
            if kk >= len(self._refs):
                break
            for topic, m in self._chunk(kk):
                if topic != "/state" and topic not in found and round(float(m["t"]), 9) == t9:
                    found[topic] = m
            if len(found) == 2:
                break
        return s, found.get("/control"), found.get("/obligations")

    def obligations_between(self, lo: int, hi: int) -> Iterator[tuple[float, dict | None]]:
        """(t, /obligations or None) of steps lo .. hi - 1, in order, reading their chunks one after another."""
        if hi <= lo:
            return
        k, j = self._where(lo)
        left = hi - lo
        pending: list[list] = []  # [t9, t, obligations] of steps read, not yet given
        skip = j  # steps of the first chunk before lo
        while k < len(self._refs) and (left > 0 or pending):
            for topic, m in self._chunk(k):
                if topic == "/state":
                    if pending and left <= 0:
                        break
                    if skip:
                        skip -= 1
                        continue
                    if left > 0:
                        pending.append([round(float(m["t"]), 9), float(m["t"]), None])
                        left -= 1
                elif topic == "/obligations" and pending:
                    t9 = round(float(m["t"]), 9)
                    for row in pending:
                        if row[0] == t9:
                            row[2] = m
                while len(pending) > 1:  # a step is complete once the next step's /state is read
                    _t9, t, ob = pending.pop(0)
                    yield t, ob
            k += 1
            if left <= 0 and len(pending) == 1 and k < len(self._refs):
                # the last step's obligations may still be in the next chunk
                for topic, m in self._chunk(k):
                    if topic == "/obligations" and round(float(m["t"]), 9) == pending[0][0]:
                        pending[0][2] = m
                    if topic == "/state":
                        break
                break
        for _t9, t, ob in pending:
            yield t, ob

    def positions_between(self, lo: int, hi: int) -> Iterator[tuple[float, float]]:
        """The robot's logged (x, y) at steps lo .. hi - 1, in order, reading their chunks one after another."""
        if hi <= lo:
            return
        k, j = self._where(lo)
        left = hi - lo
        while k < len(self._refs) and left > 0:
            for topic, m in self._chunk(k):
                if topic != "/state":
                    continue
                if j:
                    j -= 1
                    continue
                st = m.get("state") or {}
                yield _number(st.get("x"), 0.0, self.path), _number(st.get("y"), 0.0, self.path)
                left -= 1
                if left <= 0:
                    return
            k += 1

    def time(self, i: int) -> float:
        return float(self.step(i)[0]["t"])

    def index(self, t: float) -> int:
        """The last logged step at or before ``t`` (the first one before the start)."""
        t = float(t)
        k = bisect.bisect_right(self._first, t) - 1
        if k < 0:
            return 0
        while k > 0 and self._cum[k + 1] == self._cum[k]:  # a chunk without steps: the step is before it
            k -= 1
        times = [float(m["t"]) for topic, m in self._chunk(k) if topic == "/state"]
        return int(self._cum[k]) + max(0, bisect.bisect_right(times, t) - 1)

    def spec_at(self, t: float) -> str:
        spec = str(self.run.get("spec") or "")
        for m in self.modifications:
            if float(m["t"]) <= t and m.get("spec"):
                spec = str(m["spec"])
        return spec

    def _warnings_at(self, t: float, hist: list[dict]) -> list[dict]:
        """Warnings raised in the last WARNING_SHOW_S seconds and not followed by a modification (the log
        records when a warning appears, not when it clears; a modification re-plans the task)."""
        since = max((float(m["t"]) for m in hist), default=-1.0)
        out = []
        for w in self.warnings:
            raised = _number(w.get("raised_at"), float(w["t"]), self.path)
            if raised > since and 0.0 <= t - raised <= WARNING_SHOW_S:
                out.append(w)
        return out

    def snapshot(self, i: int) -> dict:
        """Step ``i`` as a telemetry snapshot (the keys Session.telemetry gives that the console reads)."""
        s, c, ob = self.step(i)
        t = float(s["t"])
        c, ob = c or {}, ob or {}
        vocab = self.run.get("vocabulary") or {}
        latched: dict[str, bool] = {}
        for e in self.events:
            if float(e["t"]) <= t and e.get("value") is not None:
                latched[str(e["name"])] = bool(e["value"])
        declared = sorted({str(e["name"]) for e in self.events} | set(vocab.get("events") or ()))
        hist = [m for m in self.modifications if float(m["t"]) <= t]
        speed = 1.0
        for m in self.speeds:
            if float(m["t"]) <= t:
                speed = float(m.get("speed_scale") or 1.0)
        held = s.get("held")
        return {
            "t": t,
            "dt": self.dt,
            "steps": i,
            "scenario": self.run.get("scenario"),
            "state": s.get("state") or {},
            "tip": s.get("tip") or {},
            "u": c.get("u") or {},
            "base": {"v": c.get("v"), "w": c.get("w")},
            # as World.entities() has them; not movable: a replay has no entity fields to type into
            "entities": {n: {"name": n, "x": p[0], "y": p[1], "z": p[2], "movable": False}
                         for n, p in (s.get("entities") or {}).items()},
            "spec": self.spec_at(t),
            "events": {"declared": declared, "latched": sorted(n for n, v in latched.items() if v), "pending": []},
            "active": list(ob.get("active") or []),
            # every proposition's state at this step (a log without "inactive" has the active ones only)
            "props": list(ob.get("active") or []) + list(ob.get("inactive") or []),
            "warnings": self._warnings_at(t, hist),
            "outcome": {"held": held, "placed_on": {}, "text": f"holding {held}" if held else "nothing grasped"},
            "barriers": [],
            "followed": c.get("followed", 0),
            "qp_status": c.get("qp_status"),
            "satisfied_so_far": c.get("satisfied_so_far", True),
            "feedback": [f for f in self.feedback if float(f["t"]) <= t][-10:],
            "last_modification": hist[-1] if hist else None,
            "history": hist[-50:],
            "automata": [],
            "run_scores": [],
            "step_ms": {"last": c.get("step_ms")},
            "held": held,
            "placed_on": {},
            "contacts": {},
            "forecast": None,
            "stopped": None,
            "speed_scale": speed,
            "log": None,
            "run_stop": None,
        }


class ReplayTask:
    """What the scene asks a Session for (``world``, ``scenario``, ``task``) with the task of the spec
    running at the replayed time, so the rings follow the logged modifications. Each spec's task is built
    once (an executor: parsing and translation, never stepped); a spec that does not build falls back to
    the Session's own."""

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
            s = self._session
            try:
                vocab = s.scenario.vocabulary
                ex = Executor(parse(spec, vocab, source="replayed spec"), vocab, s.model, s.options, t0=0.0)
                view = task_view(ex)
            except Exception:  # noqa: BLE001 - e.g. a spec of an older vocabulary: the initial rings
                view = s.task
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


# ---------------------------------------------------------------------------------------------- a replay process

START_TIMEOUT_S = 300.0
"""How long a replay console may take to come up (imports, the lab, reading the log's index)."""
STOP_TIMEOUT_S = 10.0
_STARTED = "Ctrl-C to quit"
_ROOT = str(Path(__file__).resolve().parents[1])


PARENT_PIPE_ENV = "RETASK_REPLAY_PARENT_PIPE"
"""Set in a replay process's environment: its stdin is a pipe from the console that started it, and its
end (that console exited or was killed, whichever thread started the replay) ends the replay too."""


def watch_parent_pipe(on_end: Any) -> None:
    """In a replay process (``PARENT_PIPE_ENV`` set): call ``on_end()`` once stdin reaches its end."""
    if os.environ.get(PARENT_PIPE_ENV) != "1":
        return

    def watch() -> None:
        try:
            while sys.stdin.buffer.read(4096):
                pass
        except (OSError, ValueError):
            pass
        on_end()

    threading.Thread(target=watch, name="retask-replay-parent", daemon=True).start()


class ReplayProcess:
    """A replay console in a process of its own (issue 19 §3): ``retask console --replay FILE`` on the
    given ports, with the live console's token (in its environment, never on its command line) or
    ``--no-token``. The live console's process never reads the log: its control loop, memory and
    descriptors are not the replay's. ``start()`` waits until the child's page and API are up, or raises
    the child's own error (a RetaskError naming the file); ``stop()`` ends it. Its output is drained all
    along (the last lines kept in ``lines``)."""

    def __init__(self, path: str, *, host: str, port: int, api_port: int, token: str | None,
                 allow_origins: tuple[str, ...] = (), urdf: bool = True, start_timeout_s: float = START_TIMEOUT_S):
        self.path = str(path)
        self.host = host
        self.port, self.api_port = int(port), int(api_port)
        self.url = self.api_url = ""
        self.t_start = self.t_end = 0.0
        self.runs = 0
        self._token = token
        self._origins = tuple(allow_origins)
        self._urdf = urdf
        self._timeout = float(start_timeout_s)
        self.lines: deque[str] = deque(maxlen=200)
        self._started = threading.Event()
        self.proc: subprocess.Popen | None = None

    def _command(self) -> tuple[list[str], dict]:
        cmd = [sys.executable, "-m", "console.cli", "console", f"--replay={self.path}", "--host", self.host,
               "--port", str(self.port), "--api-port", str(self.api_port)]
        if not self._urdf:
            cmd.append("--no-urdf")
        for o in self._origins:
            cmd += ["--allow-origin", o]
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_PIPE_ENV: "1"})
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_ROOT, env.get("PYTHONPATH")) if p)
        env.pop(TOKEN_ENV, None)
        if self._token is not None:
            env[TOKEN_ENV] = self._token
        else:
            cmd.append("--no-token")
        return cmd, env

    def start(self) -> ReplayProcess:
        cmd, env = self._command()
        try:
            # stdin: a pipe only this process holds; the child ends when it closes (console.app main)
            self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT, text=True, errors="replace", close_fds=True)
        except OSError as e:
            raise RetaskError(f"cannot start the replay console: {e.strerror or e}", kind="state") from None
        threading.Thread(target=self._drain, name="retask-replay-output", daemon=True).start()
        deadline = time.monotonic() + self._timeout
        while not self._started.wait(0.1):
            ended = self.proc.poll() is not None
            if ended or time.monotonic() > deadline:
                self.stop()
                self.proc.wait(STOP_TIMEOUT_S)
                time.sleep(0.05)  # the drain thread's last lines
                raise self._failure(timed_out=not ended)
        return self

    def _failure(self, timed_out: bool) -> RetaskError:
        if timed_out:
            return RetaskError(f"the replay console for {self.path} did not start within {self._timeout:g} s",
                               kind="state")
        said = [ln[len("retask console: "):] for ln in self.lines if ln.startswith("retask console: ")]
        if not said:
            return RetaskError(f"the replay console for {self.path} ended at start-up (status "
                               f"{self.proc.returncode if self.proc else '?'})", kind="state")
        msg = said[-1][len("--replay "):] if said[-1].startswith("--replay ") else said[-1]
        return RetaskError(msg, kind="bad_log" if msg.startswith(self.path) else "state")

    def _drain(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            log.debug("replay %s: %s", self.proc.pid, line)
            if not self._started.is_set():
                self._parse(line)
        self.proc.stdout.close()

    def _parse(self, line: str) -> None:
        if m := re.match(r"retask console: open (http\S+)", line):
            self.url = m.group(1)
            self.port = int(re.search(r":(\d+)/?$", self.url).group(1))
        elif m := re.search(r"websocket API at (ws\S+)", line):
            self.api_url = m.group(1)
            self.api_port = int(re.search(r":(\d+)/?$", self.api_url).group(1))
        elif m := re.search(r"replaying .* \(t = (\S+) to (\S+) s, (\d+) runs?", line):
            self.t_start, self.t_end, self.runs = float(m.group(1)), float(m.group(2)), int(m.group(3))
        elif _STARTED in line:
            self._started.set()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        """Ctrl-C to the child (it closes its page and API), killed after STOP_TIMEOUT_S."""
        p = self.proc
        if p is None or p.poll() is not None:
            return
        try:
            p.stdin.close()  # the child's parent-pipe watcher ends it (Ctrl-C), as if this process had gone
            if not self._started.is_set():
                p.send_signal(signal.SIGINT)  # still starting: its watcher is not up yet
            p.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(STOP_TIMEOUT_S)
        except OSError:
            pass
