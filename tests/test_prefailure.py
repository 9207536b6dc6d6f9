"""preFailure's parts (core/prefailure.py): the warning board and the suggested bound."""

from __future__ import annotations

import math

from core.model import PointRobot
from core.parse import parse
from core.prefailure import TaskWarning, WarningBoard, suggest_bound
from core.runtime import Executor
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
