"""preFailure (core/prefailure.py): the warning board, the suggested bound, and pre_failure on a typed StepView."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from core.model import PointRobot
from core.parse import parse
from core.prefailure import (
    SLACK_PERSIST_S,
    StepView,
    TaskWarning,
    WarningBoard,
    pre_failure,
    suggest_bound,
    window_text,
)
from core.runtime import Executor
from core.taskstate import PropStatus
from core.vocabulary import POINT_ROBOT


def _w(kind: str, prop: str | None, t: float, text: str = "x") -> TaskWarning:
    return TaskWarning(kind, prop, text, None, t)


def test_the_board_keeps_first_seen_times_and_clears_what_is_no_longer_raised():
    b = WarningBoard()
    assert b.update([_w("deadline", "p0", 1.0, "needs 2 s"), _w("solver", None, 1.0)]) == b.current()
    again = b.update([_w("deadline", "p0", 1.5, "needs 3 s")])
    assert [(w.kind, w.t, w.text) for w in again] == [("deadline", 1.0, "needs 3 s")]  # first time, new text
    assert [w.kind for w in b.log] == ["deadline", "solver"]  # logged once each, when they appeared
    assert b.update([]) == () and b.current() == ()
    b.update([_w("deadline", "p0", 4.0)])
    assert b.current()[0].t == 4.0 and len(b.log) == 3  # came back: a new warning


def test_warnings_are_keyed_by_kind_and_proposition():
    b = WarningBoard()
    cur = b.update([_w("deadline", "p0", 0.0), _w("deadline", "p1", 0.0), _w("qp-slack", "p0", 0.0),
                    _w("deadline", "p0", 0.5)])
    assert sorted((w.kind, w.prop) for w in cur) == [("deadline", "p0"), ("deadline", "p1"), ("qp-slack", "p0")]


def test_to_dict_is_plain_data():
    d = TaskWarning("what-if", "p3", "if alarm happened now ...", "G(alarm -> F[0,9](x > 1))", 1.23456789).to_dict()
    assert d == {"kind": "what-if", "prop": "p3", "text": "if alarm happened now ...",
                 "suggestion": "G(alarm -> F[0,9](x > 1))", "t": 1.234568}


def _executor(text: str) -> Executor:
    return Executor(parse(text), POINT_ROBOT, PointRobot(1.0))


def _prop(ex: Executor, prefix: str) -> str:
    return next(n for n, p in ex.props.items() if p.text.startswith(prefix))


def test_suggest_bound_raises_the_upper_end_by_the_missing_time_with_a_margin():
    ex = _executor("G(alarm -> F[0,7](x > 3)) & F[1,2](y < 1)")
    text, bound = suggest_bound(ex, _prop(ex, "F[0,7]"), 2.5)
    assert (bound.lo, bound.hi) == (0.0, 11.0)  # ceil(7 + 1.2 * 2.5 + 1)
    assert text == "G(alarm -> F[0,11](x > 3)) & F[1,2](y < 1)"
    assert parse(text) != ex.spec  # a ready-to-apply spec
    text, bound = suggest_bound(ex, _prop(ex, "F[1,2]"), 0.1)
    assert (bound.lo, bound.hi) == (1.0, 4.0) and text.endswith("& F[1,4](y < 1)")


def test_no_bound_helps_when_the_time_needed_is_infinite():
    ex = _executor("F[0,5](x > 3)")
    assert suggest_bound(ex, _prop(ex, "F[0,5]"), math.inf) == (None, None)


def _status(ex: Executor, name: str, **kw) -> PropStatus:
    p = ex.props[name]
    base = dict(armed_at=0.0, window=(p.bound.lo, p.bound.hi), deadline=p.bound.hi, robustness=-1.0, slack=None,
                active=False, met_at=None, truth=False, violated=False)
    base.update(kw)
    return PropStatus(name, p.text, p.kind, **base)


def _view(ex: Executor, t: float = 1.0, **kw) -> StepView:
    base = dict(statuses=(), slack_rows=(), qp_ok=True, qp_status="solved", bad_rows=frozenset(), satisfied=True,
                followed_props=frozenset(ex.props), forecast=None, need=lambda name: 0.0)
    base.update(kw)
    return StepView(t, ex.task, **base)


def _kinds(ws) -> list[tuple[str, str | None]]:
    return [(w.kind, w.prop) for w in ws]


def test_a_violation_outside_the_followed_alternative_is_a_branch_while_the_task_still_holds():
    ex = _executor("F[0,5](x > 3) | F[0,5](y > 3)")
    a, b = _prop(ex, "F[0,5](x"), _prop(ex, "F[0,5](y")
    st = (_status(ex, a, violated=True),)
    assert _kinds(pre_failure(_view(ex, statuses=st, followed_props=frozenset({b})), WarningBoard())) == [("branch", a)]
    assert _kinds(pre_failure(_view(ex, statuses=st, followed_props=frozenset({a})), WarningBoard())) == [
        ("violation", a)]
    assert _kinds(pre_failure(_view(ex, statuses=st, followed_props=frozenset({b}), satisfied=False),
                              WarningBoard())) == [("violation", a)]


def test_an_active_obligation_behind_its_deadline_gets_a_ready_to_apply_bound():
    ex = _executor("F[0,5](x > 3)")
    (p,) = ex.props
    (w,) = pre_failure(_view(ex, statuses=(_status(ex, p, active=True, slack=-2.0),)), WarningBoard())
    assert (w.kind, w.prop) == ("deadline", p) and "needs 2.0 s more; suggest [0, 9]" in w.text
    assert w.suggestion == "F[0,9](x > 3)"  # ceil(5 + 1.2 * 2 + 1)
    assert pre_failure(_view(ex, statuses=(_status(ex, p, active=False, slack=-2.0),)), WarningBoard()) == ()


@dataclass(frozen=True)
class _Forecast:
    version: int
    warnings: tuple[TaskWarning, ...]


def test_a_forecast_speaks_only_for_the_version_it_was_made_for():
    ex = _executor("F[0,5](x > 3)")
    (p,) = ex.props
    st = (_status(ex, p, active=True, slack=-2.0),)
    predicted = _Forecast(ex.version, (TaskWarning("predicted-miss", p, "predicted", None, 0.5),))
    assert _kinds(pre_failure(_view(ex, statuses=st, forecast=predicted), WarningBoard())) == [("predicted-miss", p)]
    stale = replace(predicted, version=ex.version - 1)  # made before a modification: the first-order estimate
    assert _kinds(pre_failure(_view(ex, statuses=st, forecast=stale), WarningBoard())) == [("deadline", p)]


def test_what_if_warns_about_an_event_that_would_arm_an_obligation_too_short_for_it():
    ex = _executor("G(alarm -> F[0,3](x > 3))")
    (p,) = ex.props
    (w,) = pre_failure(_view(ex, need=lambda name: 4.5), WarningBoard())
    assert (w.kind, w.prop) == ("what-if", p)
    assert w.text.startswith("if alarm happened now") and "would need 4.5 s (window 3 s)" in w.text
    assert w.suggestion == "G(alarm -> F[0,6](x > 3))" and w.text.endswith("suggest [0, 6]")  # ceil(3 + 1.2*1.5 + 1)
    assert pre_failure(_view(ex, need=lambda name: 2.0), WarningBoard()) == ()


def test_qp_slack_is_reported_once_it_persists_and_clears_when_it_stops():
    ex = _executor("G[0,50](x > 3)")
    (p,) = ex.props
    board = WarningBoard()
    assert pre_failure(_view(ex, t=1.0, slack_rows=((p, 0.4),)), board) == ()
    (w,) = pre_failure(_view(ex, t=1.0 + SLACK_PERSIST_S, slack_rows=((p, 0.3), (p, 0.6))), board)
    assert (w.kind, w.prop, w.t) == ("qp-slack", p, 1.0) and "(now 0.60)" in w.text
    assert pre_failure(_view(ex, t=2.0, slack_rows=()), board) == ()
    assert pre_failure(_view(ex, t=2.0 + SLACK_PERSIST_S, slack_rows=((p, 0.4),)), board) == ()  # starts again


def test_a_failed_qp_and_a_non_finite_barrier_are_reported():
    ex = _executor("F[0,5](x > 3)")
    (p,) = ex.props
    ws = pre_failure(_view(ex, qp_ok=False, qp_status="primal infeasible", bad_rows=frozenset({p})), WarningBoard())
    assert _kinds(ws) == [("barrier", p), ("solver", None)] and "primal infeasible" in ws[1].text


def test_a_window_in_a_sentence_has_the_numbers_of_the_suggested_spec():
    """The sentence's [a, b] reads as the spec text the suggestion carries (the printer's numbers)."""
    assert window_text(0.0, 26.0) == "[0, 26]"
    assert window_text(2.5, 1234567.5) == "[2.5, 1234567.5]"  # not 1.23457e+06: the spec says 1234567.5
    assert window_text(0, math.inf) == "[0, inf]"
