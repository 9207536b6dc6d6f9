"""Scale of the automaton layer: k independent obligations G(e_i -> F p_i), k = 2, 4, ..., 20.

prep: translate every conjunct cold (cache cleared), the components of one implicit product (median of 5).
executor_*: the same k obligations as Event-based STL on the point robot, through the whole Executor.
step: what the runtime does per control step on the automata -- component masks from the observed events,
the edges consistent with them (what each still needs from the controlled p_i), one full valuation,
``step`` and ``distance`` -- median over 2000 random steps. Targets at k = 20: prep <= 100 ms, step <= 2 ms.
k = 50 as well: the executor's step grows at most linearly in k (``executor_step_k50_over_linear_from_k20``:
its CPU time at k = 50 over 2.5 times that at k = 20, <= 1 when it is; wall times on a loaded machine are not).
A monolithic translation has 2^k states: Spot took 19 ms at k = 4, 213 ms at k = 6 and 12.6 s at k = 8
when this layer was designed (the reason the product is implicit).

    python bench/scale.py [--json] [--steps N]
"""

from __future__ import annotations

import random
import sys
import time

import numpy as np
from _common import emit, median, percentile, timed

from core import automata as A
from core.model import PointRobot
from core.parse import parse
from core.runtime import Executor
from core.vocabulary import POINT_ROBOT


def prep(k: int) -> tuple[A.Automaton, ...]:
    A.clear_cache()
    return tuple(A.translate(f"G(e{i} -> F p{i})") for i in range(k))


def run(k: int, steps: int, rng: random.Random) -> dict:
    prep_ms = median(timed(lambda: prep(k), 5))
    comps = prep(k)
    events = [f"e{i}" for i in range(k)]
    # observed bits per component: the events are known, the p_i are the controller's to choose
    known = tuple(c.mask(events) for c in comps)
    frames = []
    for _ in range(steps):
        on = {e for e in events if rng.random() < 0.1}
        want = {f"p{i}" for i in range(k) if rng.random() < 0.3}
        frames.append((on, on | want))
    state = [tuple(frozenset((c.initial,)) for c in comps)]
    it = iter(frames)

    def one_step():
        on, full = next(it)
        cur = state[0]
        options = 0
        for c, states, kn in zip(comps, cur, known, strict=True):
            ob = c.mask(on)
            for s in states:
                options += len(c.consistent(s, kn, ob))
        nxt = tuple(c.step(s, c.mask(full)) for c, s in zip(comps, cur, strict=True))
        sum(c.min_distance(s) for c, s in zip(comps, nxt, strict=True))
        state[0] = nxt
        return options

    ts = timed(one_step, steps)
    ex_prep, ex_step, ex_cpu = executor_figures(k, rng)
    return {
        "k": k,
        "components": len(comps),
        "implicit_states": 2**k,
        "prep_ms": round(prep_ms, 3),
        "step_median_ms": round(median(ts), 4),
        "step_p95_ms": round(percentile(ts, 95), 4),
        "executor_prep_ms": round(ex_prep, 3),
        "executor_step_median_ms": round(median(ex_step), 4),
        "executor_step_p99_ms": round(percentile(ex_step, 99), 4),
        "executor_step_cpu_median_ms": round(median(ex_cpu), 4),  # this thread's CPU: what load does not inflate
    }


def executor_figures(k: int, rng: random.Random, steps: int = 400) -> tuple[float, list[float], list[float]]:
    """The whole control step (truth, automata, pickT, CBF-QP, preFailure) with k armed-able obligations
    G(e_i -> F[0,40](dist(i, 1) < 0.5)) on the point robot; prep = parse + abstract + translate, cold."""
    text = " & ".join(f"G(e{i} -> F[0,40](dist({i}, 1) < 0.5))" for i in range(k))
    A.clear_cache()
    t0 = time.perf_counter()
    ex = Executor(parse(text), POINT_ROBOT, PointRobot(1.0))
    prep_ms = (time.perf_counter() - t0) * 1e3
    x = np.zeros(2)
    env = np.zeros(0)
    out, cpu = [], []
    for j in range(steps):
        ev = {f"e{i}" for i in range(k) if rng.random() < 0.01}
        c0 = time.thread_time()
        r = ex.step(j * 0.05, x, env, ev)
        cpu.append((time.thread_time() - c0) * 1e3)
        out.append(r.step_ms)
        x = x + 0.05 * r.u
    return prep_ms, out, cpu


def main(argv: list[str]) -> None:
    steps = 2000
    if "--steps" in argv:
        steps = int(argv[argv.index("--steps") + 1])
    rng = random.Random(0)
    A.translate("G(warm -> F up)")  # load Spot's translator once, outside the figures
    rows = [run(k, steps, rng) for k in [*range(2, 21, 2), 50]]
    by_k = {r["k"]: r for r in rows}
    # at most linear in k: the step at k = 50 against 2.5 times the step at k = 20 (<= 1: sublinear)
    growth = by_k[50]["executor_step_cpu_median_ms"] / (2.5 * by_k[20]["executor_step_cpu_median_ms"])
    title = f"k independent G(e_i -> F p_i): cold per-conjunct prep, per-step automaton work ({steps} steps)"
    figures = {"rows": rows, "executor_step_k50_over_linear_from_k20": round(growth, 3)}
    emit(figures, argv, cols=["k", "implicit_states", "prep_ms", "step_median_ms", "step_p95_ms",
                                     "executor_prep_ms", "executor_step_median_ms", "executor_step_p99_ms",
                                     "executor_step_cpu_median_ms"],
         title=title)


if __name__ == "__main__":
    main(sys.argv[1:])
