"""A logged run, read by streaming with an index (issue 19 §3): ``ReplaySource`` turns an MCAP run log
(``sim2d.task.mcap_log``, written by ``retask sim --log`` or by the console) into the snapshot dicts the live
ControlLoop publishes, indexed by the logged control steps. It owns the file's reader, the index and the
decoded-chunk cache; nothing here plays (console.replay.playback) or starts a process (console.replay.process).
"""

from __future__ import annotations

import bisect
import math
import threading
from array import array
from collections import OrderedDict, deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from core.errors import RetaskError
from sim2d.task.mcap_log import ChunkRef, LogReader, decode

WARNING_SHOW_S = 10.0
"""A logged warning is shown for this long after it was raised (as telemetry shows world warnings)."""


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
