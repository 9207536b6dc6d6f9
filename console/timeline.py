"""One timeline (issue 14 §2): events, modifications (and who made them), warnings, phase changes, run-stops
and resets on the simulated-time axis the slack plot uses: each kind is a point-only series of that uPlot
(its own lane near the top, its colour, its name in the plot's legend), so a mark and the slack curves
share one x axis and one cursor.

Why a list of its own: the Session keeps events and modifications but not who sent them, nor run-stops
(the loop's), nor when a warning first appeared or a phase was reached; the console sees all of those as
they happen. Bounded, thread-safe (ops arrive from viser's loop, the action queue and the API threads).
"""

from __future__ import annotations

import difflib
import html
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
from viser import uplot

from core.errors import RetaskError

KIND_COLOURS = {
    "event": "#6a1b9a",
    "modification": "#1565c0",
    "warning": "#ef6c00",
    "phase": "#2e7d32",
    "run-stop": "#c62828",
    "reset": "#424242",
    "move": "#00838f",
    "speed": "#5d4037",
}
KEEP = 2000
MARK_KINDS = tuple(KIND_COLOURS)
"""The plot's mark series, in this order after the slack series (one lane each, the first on top)."""
MARK_SCALE = "marks"
_LANE_SPAN = 2.0
"""The marks scale spans this many times the lanes: the lanes take the top half of the plot (a third left
too little room between lanes for the names the lane axis writes beside them)."""


@dataclass(frozen=True)
class Mark:
    t: float
    kind: str
    text: str
    who: str = ""


class Timeline:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._marks: deque[Mark] = deque(maxlen=KEEP)

    def add(self, t: float, kind: str, text: str, who: str = "") -> None:
        with self._lock:
            self._marks.append(Mark(float(t), kind, text, who))

    def clear(self) -> None:
        with self._lock:
            self._marks.clear()

    def marks(self) -> list[Mark]:
        with self._lock:
            return list(self._marks)


def mark_series() -> tuple[uplot.Series, ...]:
    """One point-only series per mark kind on the marks scale (no axis of its own): the legend names it.
    No line (width 0: uPlot draws a line across NaN, joining two marks); its fill (the legend's swatch)
    runs to its own lane (fillTo), so no area is drawn under the points either."""
    return tuple(
        uplot.Series(
            label=kind, scale=MARK_SCALE, stroke=KIND_COLOURS[kind], width=0, fill=KIND_COLOURS[kind],
            fillTo=lane(kind),
            points=uplot.Series_Points(show=True, size=9, width=1, stroke=KIND_COLOURS[kind], fill=KIND_COLOURS[kind]),
        )
        for kind in MARK_KINDS
    )


def mark_scale() -> uplot.Scale:
    n = len(MARK_KINDS)
    return uplot.Scale(auto=False, range=(n + 1 - _LANE_SPAN * (n + 1), n + 1))


def lane_axis() -> uplot.Axis:
    """An axis on the plot's right naming each lane at its height (issue 21 §6: the dots were unlabelled)."""
    return uplot.Axis(scale=MARK_SCALE, side=1, splits=tuple(lane(k) for k in MARK_KINDS), values=MARK_KINDS,
                      grid={"show": False}, ticks={"show": False}, font="10px sans-serif", size=78, gap=4)


def lane(kind: str) -> float:
    """The y of a kind's lane on the marks scale (the first kind highest)."""
    return float(len(MARK_KINDS) - MARK_KINDS.index(kind))


MARK_AHEAD_S = 1.0
"""A mark up to this far past the plot's last sample is still drawn (a phase is seen a step before the
plot's next sample)."""


def with_marks(t: np.ndarray, cols: list[np.ndarray], marks: list[Mark]) -> tuple[np.ndarray, ...]:
    """The plot's data with the marks from t[0] on (to MARK_AHEAD_S past t[-1]) on its x axis: x is t with
    each mark's time added, the slack columns interpolated there (NaN where either neighbour is, so a gap
    stays a gap, and past t[-1]), then one column per mark kind: its lane's y at its marks, NaN elsewhere."""
    x0 = np.round(np.asarray(t, float), 6)
    mt = [(round(m.t, 6), m.kind) for m in marks
          if m.kind in KIND_COLOURS and x0[0] <= m.t <= x0[-1] + MARK_AHEAD_S]
    x = np.union1d(x0, np.array([tm for tm, _ in mt], float)) if mt else x0
    out = [x]
    for c in cols:  # np.interp returns a sample's own value at its x, and NaN next to a NaN neighbour
        out.append(np.where(x <= x0[-1], np.interp(x, x0, c), np.nan) if mt else np.asarray(c, float))
    lanes = {k: np.full(len(x), np.nan) for k in MARK_KINDS}
    for tm, kind in mt:
        lanes[kind][np.searchsorted(x, tm)] = lane(kind)
    return (*out, *(lanes[k] for k in MARK_KINDS))


def timeline_html(marks: list[Mark], n_list: int = 8) -> str:
    """The latest marks listed, newest first (the plot above shows them all on its time axis)."""
    rows = [
        f"<div data-testid='retask-mark' data-kind='{html.escape(m.kind)}' data-t='{m.t:.6f}'>"
        f"<span style='color:#777'>t = {m.t:.2f} s</span> "
        f"<b style='color:{KIND_COLOURS.get(m.kind, '#616161')}'>{html.escape(m.kind)}</b> "
        f"{html.escape(m.text)}{(' <i>(' + html.escape(m.who) + ')</i>') if m.who else ''}</div>"
        for m in marks[-n_list:][::-1]
    ]
    body = "".join(rows) or "<div style='color:#777'>Nothing on the timeline yet.</div>"
    return f"<div data-testid='retask-timeline' style='font-size:0.78em;font-family:sans-serif'>{body}</div>"


def spec_diff(before: str, after: str) -> str:
    """The running spec before and after a modification, line by line (what a revert would undo)."""
    lines = difflib.unified_diff(before.splitlines(), after.splitlines(), "before", "after", lineterm="", n=0)
    out = [f"{line[0]} {line[1:]}" for line in lines if not line.startswith(("---", "+++", "@@"))]
    return "\n".join(out) or "(no textual change)"


def spec_before(mods: list[dict], n: int, start_spec: str) -> str:
    """The spec running before modification #n (records with ``n`` as sim2d.task.session keeps them); the run's
    starting spec before #1. RetaskError (bad_request) naming what is kept when there is no such #n."""
    numbers = [m.get("n") for m in mods if isinstance(m, dict)]
    if n not in numbers:
        kept = f"#{numbers[0]}–#{numbers[-1]}" if numbers else "none yet"
        raise RetaskError(f"no modification #{n} in this run (kept: {kept})", kind="bad_request")
    if n == 1:
        return start_spec
    prev = next((m for m in mods if isinstance(m, dict) and m.get("n") == n - 1), None)
    if prev is None or not prev.get("spec"):
        raise RetaskError(f"the spec before modification #{n} is no longer kept", kind="bad_request")
    return str(prev["spec"])
