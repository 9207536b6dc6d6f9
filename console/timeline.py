"""One timeline (issue 14 §2): events, modifications (and who made them), warnings, phase changes, run-stops
and resets on the simulated-time axis the slack plot uses.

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


def timeline_html(marks: list[Mark], t0: float, t1: float, n_list: int = 8) -> str:
    """A bar over [t0, t1] (the slack plot's window) with one tick per mark, and the latest marks listed."""
    span = max(t1 - t0, 1e-6)
    ticks = []
    for m in marks:
        if not t0 <= m.t <= t1:
            continue
        left = 100.0 * (m.t - t0) / span
        colour = KIND_COLOURS.get(m.kind, "#616161")
        title = html.escape(f"t = {m.t:.2f} s · {m.kind}: {m.text}" + (f" ({m.who})" if m.who else ""))
        ticks.append(
            f"<span data-testid='retask-tick' data-kind='{html.escape(m.kind)}' title='{title}' "
            f"style='position:absolute;left:{left:.2f}%;top:2px;width:3px;height:16px;background:{colour}'></span>"
        )
    legend = " ".join(
        f"<span style='color:{c}'>&#9646; {k}</span>" for k, c in KIND_COLOURS.items() if k not in ("move", "speed")
    )
    rows = [
        f"<div data-testid='retask-mark' data-kind='{html.escape(m.kind)}'>"
        f"<span style='color:#777'>t = {m.t:.2f} s</span> "
        f"<b style='color:{KIND_COLOURS.get(m.kind, '#616161')}'>{html.escape(m.kind)}</b> "
        f"{html.escape(m.text)}{(' <i>(' + html.escape(m.who) + ')</i>') if m.who else ''}</div>"
        for m in marks[-n_list:][::-1]
    ]
    return (
        "<div data-testid='retask-timeline' style='font-size:0.78em;font-family:sans-serif'>"
        f"<div style='position:relative;height:20px;background:#f1f3f5;border-radius:3px'>{''.join(ticks)}</div>"
        f"<div style='display:flex;justify-content:space-between;color:#777'><span>t = {t0:.1f} s</span>"
        f"<span>t = {t1:.1f} s</span></div><div>{legend}</div>{''.join(rows)}</div>"
    )


def spec_diff(before: str, after: str) -> str:
    """The running spec before and after a modification, line by line (what a revert would undo)."""
    lines = difflib.unified_diff(before.splitlines(), after.splitlines(), "before", "after", lineterm="", n=0)
    out = [f"{line[0]} {line[1:]}" for line in lines if not line.startswith(("---", "+++", "@@"))]
    return "\n".join(out) or "(no textual change)"
