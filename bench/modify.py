"""Time of each of the paper's four modification kinds on Psi_collect, applied mid-run (after pick).
Targets: timing and predicate <= 1 ms, conjunction of Psi_avoid <= 20 ms, disjunction of Psi_collect'
<= 20 ms (<= 1 ms cached). The paper reports 5 / 9 / 230 / 3750 ms.

Warm rows: best (and median; ``cpu_median_ms``: the modifying thread's CPU time) of 5 in this process, each on
a fresh executor. Cold figures
(``first_<kind>_cold_ms`` for timing, predicate, conjunction, disjunction): the first modification of a
fresh process (median of 3 processes; wall time of ``Executor.modify``, translation cache cleared), once
Spot's helper, started with the executor, has warmed up (``automata.wait_warm``, as ``retask sim`` does
before its first modification);
``helper_warm_ms`` is how long that took after the executor was created. ``first_*_cold_cpu_ms``: the CPU
time of the modifying thread (Spot's work is in the helper), the figure a loaded machine does not inflate.

Validate (issue 21 §3): ``Session.modify(dry_run=True)`` with the predictor's feasibility look-ahead, on
Ψ_collect mid-run (pick armed 2 s before). ``validate_cold_ms`` (``_max_ms``): the first Validate of a fresh
process (median of 3 processes); ``validate_warm_ms`` / ``validate_warm_p95_ms``: ``--validates`` Validates
in this process, each a bound not validated before (``validate_warm_cpu_ms``: this thread's CPU, median);
``validate_conjunction_warm_p95_ms``: the same for ``& Ψ_avoid`` (a 100 s invariant: a longer look-ahead).
Target: p95 <= 300 ms at low load, <= 1 s at load 4.

    python bench/modify.py [--json] [--validates N]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
from _common import emit, median, percentile

from core import automata
from core.parse import parse
from core.runtime import Executor
from sim2d.robot.scenario import load_scenario
from sim2d.robot.stretch import StretchModel

COLLECT = open("static/specs/collect.stl").read()
COLLECT2 = open("static/specs/collect_dep2.stl").read()
AVOID = open("static/specs/avoid.stl").read()


def fresh():
    sc = load_scenario("static/scenarios/lab.toml")
    voc = sc.vocabulary
    ex = Executor(parse(COLLECT, voc), voc, StretchModel(sc.limits))
    r0 = sc.robot
    x = np.array([r0.x, r0.y, r0.theta, r0.d, r0.z, r0.beta], float)
    env = voc.env_vector({e.name: {"x": e.x, "y": e.y, "z": e.z} for e in sc.entities})
    ex.step(0.0, x, env, set())
    ex.step(0.05, x, env, {"pick"})
    return ex, x, env


def timed_modify(text: str, clear: bool) -> dict:
    ex, x, env = fresh()
    if clear:  # after building the executor, so the addition's translation is really cold
        automata.clear_cache()
    c0 = time.thread_time()
    res = ex.modify(text, 0.1)
    return {**res.ms, "cpu": (time.thread_time() - c0) * 1e3}  # this thread's CPU: what load does not inflate


def _texts() -> dict[str, str]:
    timing = COLLECT.replace("F[0,30]", "F[0,45]")
    assert timing != COLLECT
    predicate = COLLECT.replace("d_obj", "d_obj2").replace("theta_obj", "theta_obj2").replace("obj1.z", "obj2.z")
    return {"timing": timing, "predicate": predicate, "conjunction": "& " + AVOID, "disjunction": "| " + COLLECT2}


def _new_text(name: str, text: str, i: int) -> str:
    """Run i's text: new where the edit is, as an operator's edit is (the parser reuses unchanged statements
    and ignores comments, so a changed comment alone would not make the edited statement new)."""
    if name == "timing":
        text = text.replace("F[0,45]", f"F[0,{45 + i}]")
    elif name == "predicate":
        text = text.replace("d_obj2 < 1", f"d_obj2 < 1.0{i}")
    return f"{text}\n# {name} run {i}"  # a fresh text each time: the whole-text parse cache never hits


def cold_child(kind: str) -> None:
    """In a fresh process: the first modification of a run (its wall time, the Spot helper warmed)."""
    t0 = time.perf_counter()
    ex, x, env = fresh()
    warm = automata.wait_warm(60)
    warm_ms = (time.perf_counter() - t0) * 1e3
    automata.clear_cache()
    text = _texts()[kind]
    t1, c1 = time.perf_counter(), time.thread_time()
    res = ex.modify(text, 0.1)
    wall, cpu = (time.perf_counter() - t1) * 1e3, (time.thread_time() - c1) * 1e3
    print(json.dumps({"wall_ms": wall, "cpu_ms": cpu, "total_ms": res.ms["total"], "warm": warm,
                      "helper_warm_ms": warm_ms}))


def _session():
    from sim2d.task.session import Session

    s = Session(load_scenario("static/scenarios/lab.toml"), predict="off")  # Validate runs its own look-ahead
    s.step(1)
    s.event("pick")
    s.step(40)
    return s


def _validate(s, text: str) -> tuple[float, float, str]:
    """(wall ms, this thread's CPU ms, the feasibility verdict's kind) of one Validate."""
    t0, c0 = time.perf_counter(), time.thread_time()
    res = s.modify(text, dry_run=True)
    return (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3, res.feedback[-1].kind


def validate_child() -> None:
    s = _session()
    wall, cpu, kind = _validate(s, COLLECT.replace("F[0,30]", "F[0,44]"))
    print(json.dumps({"wall_ms": wall, "cpu_ms": cpu, "kind": kind}))


def validate_figures(n: int) -> dict:
    here = os.path.abspath(__file__)
    cold_runs = []
    for _ in range(3):
        p = subprocess.run([sys.executable, here, "--validate-child"], capture_output=True, text=True, check=True,
                           cwd=os.path.dirname(os.path.dirname(here)))
        cold_runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    s = _session()
    _validate(s, COLLECT.replace("F[0,30]", "F[0,44]"))  # this process's first one is the cold figure
    warm = [_validate(s, COLLECT.replace("F[0,30]", f"F[0,{46 + i}]")) for i in range(n)]
    conj = [_validate(s, f"& {AVOID}\n# run {i}") for i in range(max(3, n // 4))]
    walls = [w for w, _, _ in warm]
    return {"validate_cold_ms": median([r["wall_ms"] for r in cold_runs]),
            "validate_cold_max_ms": max(r["wall_ms"] for r in cold_runs),
            "validate_warm_ms": median(walls), "validate_warm_p95_ms": percentile(walls, 95),
            "validate_warm_cpu_ms": median([c for _, c, _ in warm]),
            "validate_conjunction_warm_ms": median([w for w, _, _ in conj]),
            "validate_conjunction_warm_p95_ms": percentile([w for w, _, _ in conj], 95),
            "validate_verdicts": sorted({k for _, _, k in warm + conj}), "validates": n}


def cold(kind: str, runs: int = 3) -> list[dict]:
    here = os.path.abspath(__file__)
    out = []
    for _ in range(runs):
        p = subprocess.run([sys.executable, here, "--cold-child", kind], capture_output=True, text=True, check=True,
                           cwd=os.path.dirname(os.path.dirname(here)))
        out.append(json.loads(p.stdout.strip().splitlines()[-1]))
    return out


def main(argv: list[str]) -> None:
    if "--cold-child" in argv:
        cold_child(argv[argv.index("--cold-child") + 1])
        return
    if "--validate-child" in argv:
        validate_child()
        return
    texts = _texts()
    cases = [
        ("timing", texts["timing"], False),
        ("predicate", texts["predicate"], False),
        ("conjunction", texts["conjunction"], True),
        ("disjunction", texts["disjunction"], True),
        ("disjunction_cached", texts["disjunction"], False),
    ]
    rows, figures = [], {}
    for name, text, clear in cases:
        best, totals, cpus = None, [], []
        for i in range(5):
            ms = timed_modify(_new_text(name, text, i), clear)
            totals.append(ms["total"])
            cpus.append(ms["cpu"])
            if best is None or ms["total"] < best["total"]:
                best = ms
        rows.append({"kind": name, "total_ms": best["total"], "median_ms": median(totals),
                     "cpu_median_ms": median(cpus),
                     "find_ms": best.get("find", 0.0),
                     "translate_ms": best.get("translate", 0.0), "product_ms": best.get("product", 0.0),
                     "apply_ms": best.get("apply", 0.0), "step_check_ms": best.get("step_check", 0.0)})
        figures[f"{name}_ms"] = best["total"]
        figures[f"{name}_cpu_median_ms"] = median(cpus)
    warm_ms = []
    for kind in ("timing", "predicate", "conjunction", "disjunction"):
        runs = cold(kind)
        walls = [r["wall_ms"] for r in runs]
        figures[f"first_{kind}_cold_ms"] = median(walls)
        figures[f"first_{kind}_cold_max_ms"] = max(walls)
        figures[f"first_{kind}_cold_cpu_ms"] = median([r["cpu_ms"] for r in runs])  # this process, not Spot's
        warm_ms += [r["helper_warm_ms"] for r in runs]
    figures["helper_warm_ms"] = median(warm_ms)
    figures.update(validate_figures(int(argv[argv.index("--validates") + 1]) if "--validates" in argv else 20))
    figures["load_1min"] = os.getloadavg()[0]
    emit({"rows": rows, **figures}, argv, title="modification time by kind (best of 5, mid-run)")


if __name__ == "__main__":
    main(sys.argv[1:])
