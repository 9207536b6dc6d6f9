"""The robot backends side by side (issue 22): pymunk (the 2-D lab) and MuJoCo (the 3-D Stretch).

Per backend: the real-time factor of the whole loop (executor + physics, the Session's control step) at the
20 Hz control rate on Ψ_collect in the lab (pick at t = 0), and the control step's time (median, p99; the
physics part = step - executor). For the paper's four demos (static/scripts/demo1-4, as ``retask sim``
runs them): each backend's verdict, completion time (when the last obligation was met) and closest approach
to each barrier the run has (the base's distance to each cone a script moved, minus Ψ_avoid's 0.3 m; to the
nearest wall, minus the base radius), and the MuJoCo - pymunk differences.

    python bench/backends.py [--json] [--quick]      # --quick: 20 s of loop, demos with the predictor off
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

from _common import _ROOT, emit, median, percentile

from sim2d.robot.interface import BACKENDS, arena_walls, seg_point_dist
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import read_log
from sim2d.task.runner import run
from sim2d.task.session import Session

ROOT = Path(_ROOT)
LAB = ROOT / "static" / "scenarios" / "lab.toml"
LAB_FAR = ROOT / "static" / "scenarios" / "lab_far.toml"
SCRIPTS = ROOT / "static" / "scripts"
KEEP_OUT = 0.3  # Ψ_avoid's dist(cone) > 0.3 (demo 3)


def loop_figures(backend: str, until: float) -> dict:
    """Real-time factor and step times of the Session's loop (controller + physics), predictor off."""
    s = Session(load_scenario(LAB), backend=backend, predict="off")
    s.event("pick", True)
    n = int(round(until / s.dt))
    t0 = time.perf_counter()
    s.step(n)
    wall = time.perf_counter() - t0
    step, ex = list(s._step_ms), list(s._exec_ms)
    phys = [a - b for a, b in zip(step, ex, strict=True)]
    return {"backend": backend, "sim_s": n * s.dt, "wall_s": wall, "rtf": n * s.dt / wall,
            "step_median_ms": median(step), "step_p99_ms": percentile(step, 99),
            "physics_median_ms": median(phys), "physics_p99_ms": percentile(phys, 99),
            "executor_median_ms": median(ex)}


def demo_figures(n: int, backend: str, predict: str, tmp: Path) -> dict:
    """One demo on one backend: verdict, completion time, closest approach to its barriers."""
    scen = LAB_FAR if n == 1 else LAB
    log = tmp / f"demo{n}_{backend}.mcap"
    t0 = time.perf_counter()
    sm = run(scen, script=SCRIPTS / f"demo{n}.toml", log_path=str(log), backend=backend, predict=predict)
    wall = time.perf_counter() - t0
    met = [o["met_at"] for o in sm["obligations"] if o["status"] == "met" and o["met_at"] is not None]
    logged = read_log(log)
    states = logged["/state"]
    moved = {m["entity"]: m["t"] for m in logged.get("/move", [])}
    sc = load_scenario(scen)
    walls = arena_walls(sc.arena) + sc.walls
    closest: dict[str, float] = {}
    for c in (e.name for e in sc.entities if e.kind == "cone" and e.name in moved):
        closest[c] = min(math.dist((m["state"]["x"], m["state"]["y"]), m["entities"][c][:2]) for m in states
                         if m["t"] >= moved[c]) - KEEP_OUT
    closest["wall"] = min(seg_point_dist(w.a, w.b, (m["state"]["x"], m["state"]["y"])) for m in states
                          for w in walls) - sc.limits.base_radius
    return {"satisfied": sm["satisfied"], "completion_s": max(met) if met else None, "closest_m": closest,
            "outcome": sm["outcome"]["text"], "wall_s": wall, "physics": sm.get("physics") or {}}


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    loops = [loop_figures(b, 20.0 if quick else 60.0) for b in BACKENDS]
    demos = []
    with tempfile.TemporaryDirectory() as d:
        for n in (1, 2, 3, 4):
            per = {b: demo_figures(n, b, "off" if quick else "sync", Path(d)) for b in BACKENDS}
            p, m = per["pymunk"], per["mujoco"]
            row = {"demo": n, "pymunk_satisfied": p["satisfied"], "mujoco_satisfied": m["satisfied"],
                   "pymunk_completion_s": p["completion_s"], "mujoco_completion_s": m["completion_s"],
                   "completion_diff_s": (m["completion_s"] - p["completion_s"])
                   if None not in (m["completion_s"], p["completion_s"]) else None,
                   "mujoco_outcome": m["outcome"], "mujoco_slip_m": m["physics"].get("slip_m"),
                   "mujoco_base_lag_max_m": m["physics"].get("base_lag_max_m")}
            for k in p["closest_m"]:
                row[f"{k}_closest_pymunk_m"] = p["closest_m"][k]
                row[f"{k}_closest_mujoco_m"] = m["closest_m"][k]
                row[f"{k}_closest_diff_m"] = m["closest_m"][k] - p["closest_m"][k]
            demos.append(row)
    figures = {"rows": loops, "demos": demos,
               **{f"{r['backend']}_rtf": r["rtf"] for r in loops},
               **{f"{r['backend']}_step_median_ms": r["step_median_ms"] for r in loops},
               **{f"{r['backend']}_step_p99_ms": r["step_p99_ms"] for r in loops},
               "predict": "off" if quick else "sync"}
    emit(figures, argv, title="robot backends: the whole loop at 20 Hz (Ψ_collect, lab, predictor off)")
    if "--json" not in argv:
        print("demos (MuJoCo - pymunk):")
        for r in demos:
            print("  " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
