"""Time-varying CBF templates (core/barriers.py): schedules, time needed, rows and circulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.barriers import LEAD, PAD, Schedule, barrier_row, circulate, make_schedule, time_needed
from core.control import KAPPA

BOX = np.array([1.0, 1.0])


def test_gamma_holds_then_ramps_linearly_then_stays_at_the_margin():
    s = Schedule(t_start=2.0, t_goal=6.0, h0=-2.0, eps=0.2)
    assert s.gamma(0.0) == (-2.0, 0.0) and s.gamma(2.0) == (-2.0, 0.0)
    g, rate = s.gamma(4.0)
    assert rate == pytest.approx(2.2 / 4.0) and g == pytest.approx(-2.0 + 2.2 / 2)
    assert s.gamma(6.0) == (0.2, 0.0) and s.gamma(99.0) == (0.2, 0.0)
    assert Schedule(0.0, 1.0, 0.5, 0.2).gamma(0.5) == (0.0, 0.0)  # already inside: no ramp needed


def test_time_needed_at_full_control():
    a = np.array([0.5, 0.0])
    assert time_needed(-1.0, 0.0, a, 0.0, -BOX, BOX) == pytest.approx(2.0)  # 1 / (0.5 * 1)
    assert time_needed(-1.0, 0.0, a, 0.25, -BOX, BOX) == pytest.approx(1 / 0.75)  # drift helps
    assert time_needed(0.3, 0.0, a, 0.0, -BOX, BOX) == 0.0
    assert time_needed(-1.0, 0.0, np.zeros(2), 0.0, -BOX, BOX) == math.inf  # the control cannot change h


def test_schedule_aims_after_the_lead_time_but_before_the_deadline():
    s = make_schedule(t=10.0, h=-1.0, eps=0.1, need=2.0, lo=10.0, hi=30.0)
    assert s.t_goal == pytest.approx(10.0 + LEAD * 2.0 + PAD)
    assert s.t_start == pytest.approx(s.t_goal - LEAD * 2.0)  # holds for PAD first
    assert (s.h0, s.eps) == (-1.0, 0.1)
    tight = make_schedule(t=10.0, h=-1.0, eps=0.1, need=20.0, lo=10.0, hi=15.0)
    assert tight.t_goal == pytest.approx(15.0 - 0.5) and tight.t_start == 10.0  # margin before the deadline
    late = make_schedule(t=0.0, h=-1.0, eps=0.1, need=1.0, lo=8.0, hi=math.inf)
    assert late.t_goal == 8.0  # not before the window opens


def test_barrier_row_is_the_exponential_cbf_condition():
    a = np.array([1.0, -2.0])
    free = barrier_row("p0", h=0.5, a=a, drift_term=0.1, sched=None, t=0.0, safety=True)
    assert free.prop == "p0" and free.safety and free.a is a
    assert free.rhs == pytest.approx(-KAPPA * 0.5 - 0.1)
    s = Schedule(0.0, 4.0, -2.0, 0.0)
    row = barrier_row("p1", h=-1.0, a=a, drift_term=0.0, sched=s, t=2.0)
    g, gdot = s.gamma(2.0)
    assert row.rhs == pytest.approx(gdot - KAPPA * (-1.0 - g)) and not row.safety


def test_circulate_turns_a_push_into_the_barrier_into_motion_along_it():
    a = np.array([1.0, 0.0, 0.0])  # the barrier's gradient points along +x
    out = circulate(np.array([-1.0, 0.0, 0.3]), a, (0, 1))
    assert a @ out == pytest.approx(0.0)  # no longer pushes in
    assert math.hypot(out[0], out[1]) == pytest.approx(1.0) and out[2] == 0.3  # same planar speed
    glancing = circulate(np.array([-1.0, 0.5, 0.0]), a, (0, 1))
    assert glancing[1] > 0.5  # keeps the side it was already sliding to
    away = np.array([1.0, 0.0, 0.0])
    assert circulate(away, a, (0, 1)) is away  # moving out of the barrier: unchanged
