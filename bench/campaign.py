"""The generated random-edit campaign in full (issue 18, "Done when"; tests/test_campaign.py runs 20 of it).

Each run (tests/_campaign.py): the lab scenario, a base spec, one to three pick events and one to three
online modifications of a random kind (conjunction, disjunction, predicate, timing with point windows, let
edit) at random times. Checked per run: the monitor's satisfied_so_far from the log records equals the
executor's at t = 10, 20, 30, 40 s (agreement), and no G that holds when its window opens dips below
-BARRIER_TOL while the followed alternative needs it (invariants). A seed is a run: ``--seed S --runs N``
runs seeds S .. S+N-1, and a failing seed is reproduced by ``--seed <it> --runs 1 --verbose``.
``--clear-paths``: keep-outs off the robot's routes (so no liveness obligation has to pass one).

    .venv/bin/python bench/campaign.py [--runs N] [--seed S] [--clear-paths] [--json] [--verbose]
"""

from __future__ import annotations

import sys
import time

from _common import emit, median  # _common also puts the repository on sys.path

from sim2d.robot.scenario import load_scenario
from tests._campaign import BARRIER_TOL, LAB, OPS, run_case

NEAR_M = 0.1
"""A run whose holding invariant came within this of its barrier (h < NEAR_M): one where the barrier bound."""


def _arg(argv: list[str], name: str, default: int) -> int:
    return int(argv[argv.index(name) + 1]) if name in argv else default


def main(argv: list[str]) -> None:
    runs, seed = _arg(argv, "--runs", 200), _arg(argv, "--seed", 0)
    sc = load_scenario(LAB)
    per_op = {op: {"op": op, "runs": 0, "applied": 0, "refused": 0, "agree": 0, "disagree": 0, "dips": 0}
              for op in OPS}
    walls, dips, failing = [], [], []
    agreements = holding = applied = refused = 0
    worst_h, near = float("inf"), 0
    t0 = time.perf_counter()
    for s in range(seed, seed + runs):
        t1 = time.perf_counter()
        o = run_case(s, sc, clear_paths="--clear-paths" in argv)
        walls.append(time.perf_counter() - t1)
        agreements += o.agree
        holding += o.holding_g
        worst_h = min(worst_h, o.worst_h)
        near += o.worst_h < NEAR_M
        dips += [d[2] for d in o.dips]
        for op in {e[1] for e in o.edits}:
            row = per_op[op]
            row["runs"] += 1
            row["agree" if o.agree else "disagree"] += 1
            row["dips"] += bool(o.dips)
        for e in o.edits:
            ok = not e[3].startswith("refused")
            per_op[e[1]]["applied" if ok else "refused"] += 1
            applied += ok
            refused += not ok
        if not o.agree or o.dips:
            failing.append(s)
            if "--verbose" in argv:
                print(o.describe(), file=sys.stderr)
    figures = {
        "rows": list(per_op.values()),
        "runs": runs,
        "seed_first": seed,
        "clear_paths": "--clear-paths" in argv,
        "agreements": agreements,
        "disagreements": runs - agreements,
        "edits_applied": applied,
        "edits_refused": refused,
        "holding_invariants": holding,
        "barrier_violations": len(dips),
        "holding_worst_h_m": worst_h if worst_h != float("inf") else None,
        "runs_near_barrier": near,
        "near_barrier_m": NEAR_M,
        "barrier_tol_m": BARRIER_TOL,
        "failing_seeds": failing,
        "run_median_s": median(walls),
        "wall_s": time.perf_counter() - t0,
    }
    emit(figures, argv, title=f"random-edit campaign: {runs} runs from seed {seed} (per edit kind: runs with it)")


if __name__ == "__main__":
    main(sys.argv[1:])
