"""A let chain of k links (each reads the previous one twice) through the predictor and Validate.

Prints, per k: interval-bound evaluations of one static check (``core.intervals.Bounder``: each let once per
box, so linear in k; it was 2^k), and the wall time of one Validate (``Session.modify(dry_run=True)``: findMods,
Spot, the step-budget check and the predictor's feasibility) and one applied modification, in a session
whose background predictor runs. ``--json``: one object with snake_case keys carrying units.

    .venv/bin/python bench/letchain.py --ks 8,12,16,24 [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core import intervals  # noqa: E402
from core.predict import PredictorConfig, impossible_props  # noqa: E402
from sim2d.robot.scenario import load_scenario  # noqa: E402
from sim2d.robot.stretch import LIMIT_WORDS, state_box  # noqa: E402
from sim2d.task.session import Session  # noqa: E402

CAP = 2_000_000
"""Evaluations after which a static check is abandoned (2^k code would take hours at k = 24)."""


class _Counted(Exception):
    pass


def chain(k: int) -> str:
    lines = ["let a0 = x + 0.5 * y"] + [f"let a{i} = 0.5 * a{i - 1} + 0.5 * a{i - 1}" for i in range(1, k + 1)]
    return "\n".join(lines) + f"\nG[0,100](a{k} > 1)"


def evals(s: Session) -> int | None:
    """Expression nodes the static check (impossible_props) bounds, counted by wrapping Bounder.expr."""
    real = intervals.Bounder.expr
    n = [0]

    def counted(self, e):
        n[0] += 1
        if n[0] > CAP:
            raise _Counted
        return real(self, e)

    intervals.Bounder.expr = counted
    try:
        box = state_box(s.model.limits, s.world.arena)
        impossible_props(s.executor, box, s._fill(s._env).copy(), LIMIT_WORDS)
        return n[0]
    except _Counted:
        return None
    finally:
        intervals.Bounder.expr = real


def run(k: int, validate: bool) -> dict:
    sc = load_scenario(ROOT / "static" / "scenarios" / "lab.toml")
    s = Session(sc, chain(k), predict="thread", predictor_config=PredictorConfig(max_horizon_s=40.0))
    try:
        s.step(20)
        out = {"k": k, "bound_evals": evals(s)}
        if validate:
            t0 = time.perf_counter()
            s.modify(f"& F[0,30](a{k} > 12)", dry_run=True)
            out["validate_ms"] = (time.perf_counter() - t0) * 1e3
            t0 = time.perf_counter()
            s.modify(f"& F[0,30](a{k} > 12)")
            out["modify_ms"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        s.close()
        out["close_ms"] = (time.perf_counter() - t0) * 1e3
        return out
    finally:
        s.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", default="8,12,16,24")
    ap.add_argument("--no-validate", action="store_true", help="only count the static check's evaluations")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = [run(int(k), not a.no_validate) for k in a.ks.split(",")]
    if a.json:
        print(json.dumps({"rows": rows, "eval_cap": CAP}))
        return
    print(f"{'k':>3} {'bound evals':>12} {'validate ms':>12} {'modify ms':>10} {'close ms':>9}")
    for r in rows:
        ev = f"> {CAP}" if r["bound_evals"] is None else str(r["bound_evals"])
        v, m = r.get("validate_ms", float("nan")), r.get("modify_ms", float("nan"))
        print(f"{r['k']:>3} {ev:>12} {v:>12.0f} {m:>10.0f} {r['close_ms']:>9.0f}")


if __name__ == "__main__":
    main()
