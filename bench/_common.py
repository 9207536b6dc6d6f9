"""Shared benchmark helpers: timing, a readable table, and ``--json`` output (one JSON object)."""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence

# bench scripts run as `python bench/x.py`; make the repository importable without an install
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)


def timed(fn: Callable[[], object], n: int) -> list[float]:
    """Run ``fn`` ``n`` times; the wall time of each call in milliseconds."""
    out = []
    clock = time.perf_counter
    for _ in range(n):
        t0 = clock()
        fn()
        out.append((clock() - t0) * 1e3)
    return out


def median(xs: Sequence[float]) -> float:
    s = sorted(xs)
    n = len(s)
    if not n:
        return float("nan")
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def percentile(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return float("nan")
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def print_table(rows: Sequence[Mapping[str, object]], cols: Sequence[str], file=None) -> None:
    """Right-aligned columns ``cols`` of ``rows`` (dicts), with a header line."""
    file = file or sys.stdout
    cells = [[_fmt(r.get(c, "")) for c in cols] for r in rows]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(cols)]
    print("  ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True)), file=file)
    print("  ".join("-" * w for w in widths), file=file)
    for row in cells:
        print("  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True)), file=file)


def emit(figures: Mapping[str, object], argv: Sequence[str] | None = None, cols: Sequence[str] | None = None,
         title: str | None = None) -> None:
    """With ``--json`` in argv print ``figures`` as one JSON object; else a table of ``figures["rows"]``
    (columns ``cols``, default: the first row's keys) and any other figures as ``name: value`` lines."""
    argv = sys.argv[1:] if argv is None else argv
    if "--json" in argv:
        print(json.dumps(figures))
        return
    if title:
        print(title)
    rows = figures.get("rows")
    if rows:
        print_table(rows, cols or list(rows[0].keys()))
    for k, v in figures.items():
        if k != "rows":
            print(f"{k}: {_fmt(v)}")


def free_port() -> int:
    """A TCP port that was free on 127.0.0.1 a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (from /proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
