"""The generated random-edit campaign in its reduced form (issue 18, "Done when"; the full one is
bench/campaign.py): on every run the monitor's verdict from the log agrees with the executor's at each
checkpoint, and no G that holds when its window opens dips below -BARRIER_TOL."""

from __future__ import annotations

import pytest

from sim2d.robot.scenario import load_scenario
from tests._campaign import BARRIER_TOL, LAB, OPS, run_case

SEEDS = range(20)
"""Deterministic: a seed is a run (tests/_campaign.py)."""
UNTIL_S = 30.0
"""Checkpoints at 10, 20 and 30 s: two thirds of the bench's run, to stay well under a minute at load."""
CLEAR_PATHS = False
"""Keep-outs anywhere, on the robot's routes too (True: off them, bench/campaign.py --clear-paths). Before issue
18 §1 (safety first) was merged, a liveness F behind its deadline pulled the robot through a holding keep-out on
its route (-0.0205 m, bench seeds 43 and 161); these seeds now hold either way."""


@pytest.fixture(scope="module")
def outcomes():
    sc = load_scenario(LAB)
    return [run_case(seed, sc, until=UNTIL_S, clear_paths=CLEAR_PATHS) for seed in SEEDS]


def test_monitor_and_executor_agree_and_holding_invariants_hold(outcomes):
    bad = [o.describe() for o in outcomes if not o.agree or o.dips]
    assert not bad, f"BARRIER_TOL = {BARRIER_TOL}\n" + "\n".join(bad)


def test_the_campaign_exercises_every_kind_of_edit(outcomes):
    """What the agreement above is about: each edit kind applied (not refused) somewhere, point windows,
    a repeated pick, invariants in force, and verdicts of both signs."""
    applied = [e for o in outcomes for e in o.edits if not e[3].startswith("refused")]
    assert {e[1] for e in applied} == set(OPS)
    assert any(e[1] == "let" and "let " in e[2] for e in applied)
    assert any("[2,2]" in e[2] or "[5,5]" in e[2] or "[8,8]" in e[2] for e in applied)  # point windows
    assert any(len(o.picks) > 1 for o in outcomes)
    assert sum(o.holding_g for o in outcomes) >= 5
    verdicts = {m for o in outcomes for _, m, _ in o.checks}
    assert verdicts == {True, False}
