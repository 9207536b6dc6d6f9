"""Issue 20 §4, one modification's path: the predicate change's step-budget check is a sum (no row is run
or timed), a result is printed once however often it is serialised, and a change of one bound leaves every
statement it does not touch (and the automata) the running ones."""

from __future__ import annotations

import numpy as np
import pytest

from core import findmods
from core import runtime as R
from core.errors import RetaskError
from core.model import PointRobot
from core.parse import parse
from core.runtime import Executor, ExecutorOptions
from core.vocabulary import POINT_ROBOT

SPEC = "G(alarm -> F[0,7](dist(3,4) < 1)) & G(alarm -> F[0,9](x > 1))"
WIDE = " | ".join(f"dist(3,{4 + 0.01 * i}) < 1" for i in range(60))


def _executor(**opts) -> Executor:
    ex = Executor(parse(SPEC), POINT_ROBOT, PointRobot(), ExecutorOptions(**opts))
    ex.step(0.0, np.zeros(2), np.zeros(0), {"alarm"})
    return ex


def test_the_predicate_check_runs_no_row_and_still_refuses_over_the_budget(monkeypatch):
    ok, tight = _executor(), _executor(step_budget_ms=1e-3)

    def no_rows(*_a):
        raise AssertionError("the check of a predicate change is computed, not run")

    monkeypatch.setattr(R, "_row_cost", no_rows)
    res = ok.modify(f"G(alarm -> F[0,7]({WIDE})) & G(alarm -> F[0,9](x > 1))", 0.05)
    assert res.kinds == ("predicate",) and "step_check" in res.ms
    with pytest.raises(RetaskError) as ei:
        tight.modify(f"G(alarm -> F[0,7]({WIDE})) & G(alarm -> F[0,9](x > 1))", 0.05)
    assert ei.value.kind == "budget"
    assert float(ei.value.message.split("step takes ")[1].split(" ms")[0]) > tight._last_cpu_ms  # 60 literals more


def test_a_result_is_printed_once_however_often_it_is_serialised(monkeypatch):
    ex = _executor()
    res = ex.modify("G(alarm -> F[0,7](dist(3,4) < 2)) & G(alarm -> F[0,9](x > 1))", 0.05)
    first = res.to_dict()
    calls = []
    monkeypatch.setattr(findmods, "format_formula", lambda *a: calls.append(a) or "")
    again = res.to_dict()
    assert again == first and not calls
    again["kinds"] = ["mutated"]
    assert res.to_dict()["kinds"] == ["predicate"]  # each caller gets its own copy of the top level


def test_a_change_of_one_bound_keeps_the_other_statement_and_the_automata():
    ex = _executor()
    before = ex.spec.formula.args[1]
    comps = [c for run in ex.runs for c in run.components]
    res = ex.modify("G(alarm -> F[0,8](dist(3,4) < 1)) & G(alarm -> F[0,9](x > 1))  # longer", 0.05)
    assert res.kinds == ("timing",)
    assert ex.spec.formula.args[1] is before  # the untouched statement is the running one's node
    assert [c for run in ex.runs for c in run.components] == comps
    assert sorted(p.bound.hi for p in ex.props.values()) == [8.0, 9.0]
