"""How close a holding invariant's barrier comes to breaking: a keep-out G on lab.toml with added
obligations (one that needs the keep-out, goals behind it that make the base hug it), at full and limited
speed, with the in-line predictor on. Prints the smallest h = dist - 1.5 seen per case (the barrier is
h >= SAFETY_MARGIN; the predicate holds while h >= 0). ``--json``: one object, snake_case keys with units.

    .venv/bin/python bench/safety.py [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.barriers import SAFETY_MARGIN  # noqa: E402
from core.predict import PredictorConfig  # noqa: E402
from sim2d.robot.scenario import load_scenario  # noqa: E402
from sim2d.task.session import Session  # noqa: E402

K = "G[0,90](dist(6.5, 5) > 1.5)"
CASES = {
    "needs_keep_out": (K, "& F[0,25](d_obj2 < 1)", 1.0, 30.0),
    "needs_keep_out_slow": (K, "& F[0,25](d_obj2 < 1)", 0.2, 30.0),
    "round_it": (K, "& F[0,60](dist(4.6, 4.4) < 0.3)", 1.0, 40.0),
    "round_it_hugging": (K + " & F[0,80](d_obj < 1)", "& F[0,25](d_obj2 < 1) & F[0,85](dist(4.6, 5.5) < 0.3)",
                         1.0, 40.0),
    "round_it_slow": (K, "& F[0,80](dist(4.6, 4.4) < 0.3)", 0.3, 80.0),
    "needs_keep_out_unproven": (K, "& F[0,25](d_obj2 < 1.45)", 1.0, 40.0),
    "needs_keep_out_edge": (K, "& F[0,25](d_obj2 < 1.52)", 1.0, 40.0),
}


def run(name: str) -> dict:
    spec, add, speed, until = CASES[name]
    s = Session(load_scenario(ROOT / "static" / "scenarios" / "lab.toml"), spec, predict="sync",
                predictor_config=PredictorConfig(max_horizon_s=40.0), predict_period_s=2.0)
    s.set_speed(speed)
    s.step(40)
    s.modify(add)
    low = np.inf
    while s.t < until:
        r = s.step(1)
        x = s.world.state()
        low = min(low, float(np.hypot(x[0] - 6.5, x[1] - 5.0)) - 1.5)
    s.close()
    return {"case": name, "speed_scale": speed, "min_h_m": round(low, 4),
            "barrier_violation_m": round(max(0.0, SAFETY_MARGIN - low), 4),
            "g_violated": any(p.violated for p in r.props if p.kind == "G"),
            "lost": sorted(p.text for p in r.props if p.lost)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = [run(n) for n in CASES]
    if a.json:
        print(json.dumps({"safety_margin_m": SAFETY_MARGIN, "rows": rows}))
        return
    print(f"safety margin {SAFETY_MARGIN} m")
    print(f"{'case':<22} {'speed':>5} {'min h (m)':>10} {'barrier viol. (m)':>18} {'G broken':>8}  lost")
    for r in rows:
        print(f"{r['case']:<22} {r['speed_scale']:>5} {r['min_h_m']:>10.4f} {r['barrier_violation_m']:>18.4f} "
              f"{str(r['g_violated']):>8}  {', '.join(r['lost'])}")


if __name__ == "__main__":
    main()
