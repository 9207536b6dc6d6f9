"""Per-step time of the executor (pickT + chooseProps + CBF-QP + preFailure) on Psi_collect with the
Stretch model, along a closed-loop kinematic trajectory of the lab scenario (pick at t = 1 s).
Target: median <= 1 ms, p99 <= 3 ms. The authors' toolbox: median 103 ms per step on this machine kind."""

from __future__ import annotations

import sys

import numpy as np
from _common import emit, median, percentile

from core.parse import parse
from core.runtime import Executor
from sim2d.robot.scenario import load_scenario
from sim2d.robot.stretch import StretchModel

DT = 0.05


def run(spec_path: str, until: float) -> list[float]:
    sc = load_scenario("static/scenarios/lab.toml")
    voc = sc.vocabulary
    spec = parse(open(spec_path).read(), voc)
    model = StretchModel(sc.limits)
    ex = Executor(spec, voc, model)
    r0 = sc.robot
    x = np.array([r0.x, r0.y, r0.theta, r0.d, r0.z, r0.beta], float)
    env = voc.env_vector({e.name: {"x": e.x, "y": e.y, "z": e.z} for e in sc.entities})
    lo, hi = np.array([-1e9, -1e9, -1e9, 0, 0, 0]), np.array([1e9, 1e9, 1e9, 1.1, 1.1, 12.5])
    times = []
    for k in range(int(until / DT)):
        t = k * DT
        r = ex.step(t, x, env, {"pick"} if abs(t - 1.0) < 1e-9 else set())
        times.append(r.step_ms)
        x = np.clip(x + DT * r.u, lo, hi)
    return times


def main(argv: list[str]) -> None:
    until = 30.0 if "--quick" in argv else 90.0
    rows = []
    figures = {}
    for name, path in (("collect", "static/specs/collect.stl"),):
        ts = run(path, until)
        rows.append({"spec": name, "steps": len(ts), "step_median_ms": median(ts),
                     "step_p99_ms": percentile(ts, 99), "step_max_ms": max(ts)})
        figures.update({"step_median_ms": median(ts), "step_p99_ms": percentile(ts, 99), "steps": len(ts)})
    emit({"rows": rows, **figures}, argv, title="executor step (Stretch model, lab scenario)")


if __name__ == "__main__":
    main(sys.argv[1:])
