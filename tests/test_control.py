"""generateControl (core/control.py): the barrier QP's answers on problems solvable by hand."""

from __future__ import annotations

import numpy as np
import pytest

from core.control import BarrierQP, Row, generate_control, max_rate

U_MAX = np.array([1.0, 1.0])


def _qp(weights=None) -> BarrierQP:
    return BarrierQP(-U_MAX, U_MAX, weights)


def test_no_rows_gives_the_nominal_control_clipped_to_the_box():
    res = generate_control([], np.array([3.0, -0.2]), _qp())
    assert res.ok and res.status == "unconstrained"
    assert res.u.tolist() == [1.0, -0.2] and res.slack.size == 0


def test_one_row_moves_the_control_the_least_that_meets_it():
    res = _qp().solve([Row("p0", np.array([1.0, 0.0]), 0.5)], np.array([0.0, 0.3]))
    assert res.ok
    assert res.u == pytest.approx([0.5, 0.3], abs=1e-3)  # only the constrained column moves
    assert res.slack == pytest.approx([0.0], abs=1e-3)


def test_a_row_beyond_the_box_uses_its_slack_and_stays_in_the_box():
    res = _qp().solve([Row("p0", np.array([1.0, 0.0]), 5.0)], np.zeros(2))
    assert res.ok
    assert res.u[0] == pytest.approx(1.0, abs=1e-3)
    assert res.slack[0] == pytest.approx(4.0, abs=1e-2)  # reported: the bounded control cannot follow it


def test_safety_outranks_liveness_when_both_cannot_hold():
    rows = [Row("p_live", np.array([1.0, 0.0]), 1.0), Row("p_safe", np.array([-1.0, 0.0]), 0.0, safety=True)]
    res = _qp().solve(rows, np.zeros(2))
    assert res.ok
    assert res.u[0] == pytest.approx(0.0, abs=0.02)  # the safety row holds (u0 <= 0) ...
    assert res.slack[0] == pytest.approx(1.0, abs=0.02) and res.slack[1] < 0.02  # ... progress gives


def test_heavier_columns_move_less():
    row = [Row("p0", np.array([1.0, 1.0]), 1.0)]
    res = _qp(weights=np.array([1.0, 10.0])).solve(row, np.zeros(2))
    assert res.ok
    assert res.u == pytest.approx([10 / 11, 1 / 11], abs=1e-2)  # argmin u0^2 + 10 u1^2 on u0 + u1 = 1


def test_the_same_qp_answers_again_after_a_shape_change():
    qp = _qp()
    one = [Row("p0", np.array([1.0, 0.0]), 0.5)]
    two = one + [Row("p1", np.array([0.0, -1.0]), 0.25, safety=True)]
    assert qp.solve(one, np.zeros(2)).u == pytest.approx([0.5, 0.0], abs=1e-3)
    assert qp.solve(two, np.zeros(2)).u == pytest.approx([0.5, -0.25], abs=1e-3)
    assert qp.solve(one, np.array([0.0, 0.7])).u == pytest.approx([0.5, 0.7], abs=1e-3)


def test_max_rate_takes_each_column_at_its_best_bound():
    a = np.array([2.0, -1.0, 0.0])
    lo, hi = np.array([-1.0, -3.0, -1.0]), np.array([0.5, 1.0, 1.0])
    assert max_rate(a, 0.25, lo, hi) == pytest.approx(0.25 + 2.0 * 0.5 + 3.0)
