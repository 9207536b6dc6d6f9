"""What a fleet robot (``console.robot``) tells the consoles about itself: its status message (``status``
on Zenoh, published when due or changed, and the ``status`` op's answer) — one word for its phase, the banner a
console shows, warnings, obligations, spec, events. Pure functions of one snapshot: no Zenoh, no lock.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from console.loop import time_slack


def robot_status(snap: dict, *, robot: str, fleet: str, inc: str, stale: Mapping[str, str], busy: str | None,
                 log: str | None) -> dict:
    """What a console lists for a robot: banner, phase, warnings, obligations, spec, events, from one
    snapshot of its loop (``snap``), its stale peers (name -> warning text) and what it is busy with."""
    con = snap.get("console") or {}
    warnings = [
        {"kind": w.get("kind"), "text": w.get("text"), "t": w.get("t"), "suggestion": w.get("suggestion")}
        for w in snap.get("warnings") or []
    ]
    warnings += [{"kind": "peer-stale", "text": text, "t": snap.get("t")} for text in stale.values()]
    active = [
        {"name": p.get("name"), "text": p.get("text"), "slack": time_slack(p), "deadline": p.get("deadline")}
        for p in snap.get("active") or []
    ]
    phase, banner = phase_of(snap, con, warnings, active, busy)
    last = snap.get("last_modification")
    return {
        "robot": robot,
        "fleet": fleet,
        "inc": inc,
        "t": snap.get("t"),
        "wall": time.time(),
        "mode": con.get("mode"),
        "run_stop_reason": con.get("run_stop_reason"),
        "stopped": snap.get("stopped"),
        "phase": phase,
        "banner": banner,
        "warnings": warnings,
        "active": active,
        "spec": snap.get("spec"),
        "events": snap.get("events"),
        "entities": {
            n: {k: e.get(k) for k in ("kind", "x", "y", "z")} for n, e in (snap.get("entities") or {}).items()
        },
        "last_modification": {k: last.get(k) for k in ("t", "text", "ok", "kinds")} if last else None,
        "modifications": len(snap.get("history") or []),
        "step_ms_median": con.get("step_ms_median"),
        "step_ms_p99": (snap.get("step_ms") or {}).get("p99"),
        "step_rate_hz": con.get("step_rate_hz"),
        "overruns": con.get("overruns"),
        "peers_stale": sorted(stale),
        "log": log,
    }



def phase_of(snap: dict, con: dict, warnings: list, active: list, busy: str | None) -> tuple[str, dict]:
    """One word for the robot's situation and the banner a console shows (most urgent first)."""
    order = {"violation": 0, "solver": 1, "deadline": 2, "qp-slack": 3, "peer-stale": 4, "what-if": 5}
    top = min(warnings, key=lambda w: order.get(w.get("kind"), 9), default=None)
    mode = con.get("mode")
    if snap.get("stopped"):
        return "stopped", {"colour": "red", "title": f"SIMULATOR RUN-STOP: {snap.get('stopped')}"}
    if mode == "run-stopped":
        return "run-stopped", {"colour": "red", "title": f"RUN-STOP: {con.get('run_stop_reason') or ''}"}
    if top is not None and top.get("kind") in ("violation", "solver"):
        return "failing", {"colour": "red", "title": f"{top['kind'].upper()}: {top.get('text')}"}
    if top is not None and top.get("kind") in ("deadline", "qp-slack", "peer-stale"):
        return "warning", {"colour": "orange", "title": f"WARNING: {top.get('text')}"}
    if busy:
        return "modifying", {"colour": "blue", "title": busy}
    if mode == "paused":
        return "paused", {"colour": "grey", "title": f"Paused at t = {snap.get('t') or 0:.1f} s"}
    if active:
        n = len(active)
        return "working", {"colour": "green", "title": f"On track: {n} active obligation{'s' * (n != 1)}"}
    return "idle", {"colour": "green", "title": "Running: no active obligation, waiting for an event"}

