"""Synthesis runtime (issue 3): the paper's alarm example, obstacles, U, re-arming, > predicates, slack values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.model import PointRobot
from core.parse import parse
from core.runtime import Executor
from core.vocabulary import POINT_ROBOT

DT = 0.05


def run(spec_text, x0, speed=1.0, until=20.0, events=None, modify=None):
    """Closed loop on the single integrator; ``events`` maps a time to the set of events true then."""
    ex = Executor(parse(spec_text), POINT_ROBOT, PointRobot(speed))
    x = np.array(x0, float)
    env = np.zeros(0)
    trace = []
    results = []
    steps = int(round(until / DT))
    for k in range(steps + 1):
        t = k * DT
        ev = set()
        for (t0, t1), names in (events or {}).items():
            if t0 <= t + 1e-9 < t1:
                ev |= set(names)
        if modify:
            for tm, text in list(modify.items()):
                if abs(t - tm) < 1e-9:
                    ex.modify(text, t)
        r = ex.step(t, x, env, ev)
        results.append(r)
        trace.append((t, x.copy()))
        x = x + DT * r.u
    return ex, trace, results


def prop(results, text_part):
    last = results[-1]
    return next(p for p in last.props if text_part in p.text)


def test_alarm_example_met_with_unit_speed():
    ex, trace, res = run("G(alarm -> F[0,7](dist(3,4) < 1))", (-3.0, 4.0), speed=1.0, until=10,
                         events={(1.0, 1.05): ["alarm"]})
    p = prop(res, "F[0, 7]") if any("F[0, 7]" in q.text for q in res[-1].props) else res[-1].props[0]
    assert p.armed_at == pytest.approx(1.0)
    assert p.met_at is not None and p.met_at <= 8.0
    # the robot really is within 1 of (3,4) at met_at (independent check on the trace)
    x_at = dict((round(t, 6), x) for t, x in trace)[round(p.met_at, 6)]
    assert math.hypot(x_at[0] - 3, x_at[1] - 4) < 1.0
    assert res[-1].satisfied_so_far
    assert not any(w.kind in ("deadline", "violation") for r in res for w in r.warnings)
    # nothing moves before the alarm (no obligation armed)
    assert all(np.allclose(r.u, 0) for r in res if r.t < 1.0)


def test_alarm_slow_robot_warns_and_suggested_bound_works():
    spec = "G(alarm -> F[0,7](dist(3,4) < 1))"
    ex, trace, res = run(spec, (-3.0, 4.0), speed=0.5, until=10, events={(1.0, 1.05): ["alarm"]})
    deadline_w = [w for r in res for w in r.warnings if w.kind == "deadline"]
    assert deadline_w, "pre-failure warning expected"
    first = min(w.t for w in deadline_w)
    assert first < 8.0  # before the deadline
    w = deadline_w[0]
    assert "needs" in w.text and w.suggestion
    # the needed time: 5 m at 0.5 m/s = 10 s > 7 s window -> about 3 s more
    assert "3.0 s more" in w.text
    suggested = parse(w.suggestion)
    hi = suggested.formula.body.bound.hi
    assert hi > 10
    assert not res[-1].satisfied_so_far  # the original run misses it
    ex2, trace2, res2 = run(w.suggestion, (-3.0, 4.0), speed=0.5, until=hi + 2, events={(1.0, 1.05): ["alarm"]})
    p2 = res2[-1].props[0]
    assert p2.met_at is not None and p2.met_at <= 1.0 + hi
    assert res2[-1].satisfied_so_far


def test_obstacle_never_violated_goal_reached():
    spec = "G[0,50](dist(1,1) > 0.5) & F[0,20](dist(2,2) < 0.2)"
    ex, trace, res = run(spec, (0.0, 0.0), speed=1.0, until=22)
    dmin = min(math.hypot(x[0] - 1, x[1] - 1) for _, x in trace)
    assert dmin > 0.5 - 1e-3
    assert not any(w.kind == "solver" for r in res for w in r.warnings)  # the QP never failed
    goal = next(p for p in res[-1].props if p.kind == "F")
    assert goal.met_at is not None
    assert res[-1].satisfied_so_far


def test_greater_than_eventually_moves_away():
    ex, trace, res = run("F[0,10](dist(0,0) > 3)", (0.5, 0.0), speed=1.0, until=12)
    p = res[-1].props[0]
    assert p.met_at is not None and p.met_at <= 10
    assert math.hypot(*trace[-1][1]) > 3


def test_until_holds_left_until_right():
    # stay in the strip y < 0.5 until reaching x > 4; the direct path would be fine, but start near y=0.4
    spec = "(y < 0.5) U[0,10](x > 4)"
    ex, trace, res = run(spec, (0.0, 0.4), speed=1.0, until=12)
    reach = next(p for p in res[-1].props if p.kind == "U-reach")
    assert reach.met_at is not None and reach.met_at <= 10
    assert all(x[1] < 0.5 + 1e-6 for t, x in trace if t <= reach.met_at)
    assert res[-1].satisfied_so_far


def test_trigger_rearms():
    spec = "G(go -> F[0,4](x > 2)) & G(back -> F[0,4](x < 0))"
    events = {(0.5, 0.55): ["go"], (5.0, 5.05): ["back"], (10.0, 10.05): ["go"]}
    ex, trace, res = run(spec, (1.0, 0.0), until=15, events=events)
    go = next(p for p in res[-1].props if "x > 2" in p.text)
    assert go.armed_at == pytest.approx(10.0)  # re-armed by the second 'go'
    assert go.met_at is not None and 10.0 <= go.met_at <= 14.0
    xs = {round(t, 2): x for t, x in trace}
    assert xs[4.5][0] > 2 and xs[9.0][0] < 0 and xs[14.5][0] > 2


def test_two_simultaneous_obligations():
    spec = "G(go -> (F[0,6](x > 2) & F[0,6](y > 2)))"
    ex, trace, res = run(spec, (0.0, 0.0), until=8, events={(0.5, 0.55): ["go"]})
    fs = [p for p in res[-1].props if p.kind == "F"]
    assert len(fs) == 2 and all(p.met_at is not None and p.met_at <= 6.5 for p in fs)
    assert trace[-1][1][0] > 2 and trace[-1][1][1] > 2


def test_robustness_and_slack_hand_computed():
    ex = Executor(parse("G(alarm -> F[0,7](dist(3,4) < 1))"), POINT_ROBOT, PointRobot(1.0))
    env = np.zeros(0)
    # state 1: before the alarm: h = 1 - dist = 1 - 6 = -5; not armed, no slack
    r = ex.step(0.0, np.array([-3.0, 4.0]), env, set())
    p = r.props[0]
    assert p.robustness == pytest.approx(-5.0)
    assert p.armed_at is None and p.slack is None
    # state 2: alarm at t=1 at the same place: window [1, 8]; the need is 5 m at |grad.u|max = 1 m/s
    r = ex.step(1.0, np.array([-3.0, 4.0]), env, {"alarm"})
    p = r.props[0]
    assert p.window == (1.0, 8.0)
    assert p.slack == pytest.approx(7.0 - 5.0)
    # state 3: t=2, moved diagonally: at (0, 1): dist = sqrt(9+9) = 4.243; grad = (3,3)/4.243
    # max rate = (|3|+|3|)/4.243 * 1 = 1.414; need = (4.243-1)/1.414 = 2.293; slack = 8 - 2 - 2.293
    r = ex.step(2.0, np.array([0.0, 1.0]), env, set())
    p = r.props[0]
    d = math.hypot(3, 3)
    assert p.robustness == pytest.approx(1 - d)
    assert p.slack == pytest.approx(6.0 - (d - 1) / (6 / d))


def _closed_loop(ex, x0, steps, events_at=None):
    x = np.array(x0, float)
    out = []
    for k in range(steps):
        t = k * DT
        r = ex.step(t, x, np.zeros(0), (events_at or {}).get(k, set()))
        out.append((r.followed, r.u.copy()))
        x = x + DT * r.u
    return out, x


def test_disjunction_reevaluate_follows_the_more_robust_branch_and_commit_drops_the_other():
    from core.runtime import ExecutorOptions

    spec = "G(go -> F[0,10](dist(4,0) < 0.5)) | G(go -> F[0,10](dist(-2,0) < 0.5))"
    ex = Executor(parse(spec), POINT_ROBOT, PointRobot(1.0))
    assert len(ex.runs) == 2
    out, x = _closed_loop(ex, (0.0, 0.0), 120, {2: {"go"}})
    assert out[10][0] == 1  # the nearer goal (-2, 0) has more slack
    assert math.hypot(x[0] + 2, x[1]) < 0.5 and len(ex.runs) == 2
    exc = Executor(parse(spec), POINT_ROBOT, PointRobot(1.0), ExecutorOptions(disjunction="commit"))
    outc, xc = _closed_loop(exc, (0.0, 0.0), 120, {2: {"go"}})
    assert len(exc.runs) == 1  # committed to one branch at the first choice
    assert exc.events == ("go",)


def test_deterministic_for_equal_inputs():
    spec = "G(go -> F[0,6](dist(3,1) < 0.5)) & G[0,50](dist(1.5,0.5) > 0.4)"
    a, xa = _closed_loop(Executor(parse(spec), POINT_ROBOT, PointRobot()), (0.0, 0.0), 150, {3: {"go"}})
    b, xb = _closed_loop(Executor(parse(spec), POINT_ROBOT, PointRobot()), (0.0, 0.0), 150, {3: {"go"}})
    assert all(fa == fb and np.array_equal(ua, ub) for (fa, ua), (fb, ub) in zip(a, b))
    assert np.array_equal(xa, xb)


def test_what_if_warning_for_an_event_not_yet_seen():
    ex = Executor(parse("G(pick -> F[0,5](dist(10,0) < 1))"), POINT_ROBOT, PointRobot(1.0))
    r = ex.step(0.0, np.zeros(2), np.zeros(0), set())
    w = [w for w in r.warnings if w.kind == "what-if"]
    assert len(w) == 1 and "pick" in w[0].text and "9.0 s" in w[0].text
    assert parse(w[0].suggestion).formula.body.bound.hi >= 9
    # near the goal the what-if clears
    r = ex.step(0.05, np.array([8.0, 0.0]), np.zeros(0), set())
    assert not any(w.kind == "what-if" for w in r.warnings)


def test_nan_state_is_a_runstop_not_silent():
    from core.errors import RetaskError

    ex = Executor(parse("F[0,5](x > 1)"), POINT_ROBOT, PointRobot())
    with pytest.raises(RetaskError) as ei:
        ex.step(0.0, np.array([np.nan, 0.0]), np.zeros(0), set())
    assert ei.value.kind == "runstop"


def test_qp_failure_falls_back_to_stop_with_a_warning(monkeypatch):
    import core.control as control

    ex = Executor(parse("F[0,5](x > 1)"), POINT_ROBOT, PointRobot())
    r = ex.step(0.0, np.zeros(2), np.zeros(0), set())
    assert np.abs(r.u).max() > 0.1

    def boom(self, *a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(control._Solver, "solve", boom)
    r = ex.step(0.05, np.zeros(2), np.zeros(0), set())
    assert np.array_equal(r.u, np.zeros(2))
    assert [w.kind for w in r.warnings] == ["solver"] and "solver exploded" in r.warnings[0].text
    monkeypatch.undo()
    r = ex.step(0.1, np.zeros(2), np.zeros(0), set())  # the loop goes on and recovers
    assert np.abs(r.u).max() > 0.1 and not any(w.kind == "solver" for w in r.warnings)


def test_a_missed_deadline_stays_on_record_after_the_trigger_rearms():
    ex = Executor(parse("G(go -> F[0,1](x > 5))"), POINT_ROBOT, PointRobot(1.0))
    x = np.zeros(2)
    for k in range(60):  # go at 0: 5 m in 1 s is impossible -> violated at ~1 s
        r = ex.step(k * DT, x, np.zeros(0), {"go"} if k in (0, 40) else set())
        x = x + DT * r.u
        if k == 30:
            assert r.props[0].violated and not r.satisfied_so_far
    assert r.props[0].armed_at == pytest.approx(2.0) and not r.props[0].violated  # fresh arming
    assert not r.satisfied_so_far  # but the earlier miss is not forgotten


def test_barriers_are_reported_with_a_rising_gamma():
    ex, trace, res = run("G(alarm -> F[0,7](dist(3,4) < 1))", (-3.0, 4.0), speed=1.0, until=8,
                         events={(1.0, 1.05): ["alarm"]})
    before = [r for r in res if r.t < 1.0]
    assert all(r.barriers == () for r in before)  # nothing armed, nothing to enforce
    rows = [(r.t, r.barriers[0]) for r in res if r.barriers]
    assert rows and all(b.prop == res[-1].props[0].name for _, b in rows)
    gammas = [b.gamma for _, b in rows]
    assert gammas[0] == pytest.approx(1 - 6.0, abs=1e-6)  # starts at h(x) when the alarm arms it
    assert all(g2 >= g1 - 1e-12 for g1, g2 in zip(gammas, gammas[1:]))  # and only rises
    assert all(b.h >= b.gamma - 0.05 for _, b in rows)  # the robot keeps inside the shrinking safe set
    p = [q for q in res[30].props][0]
    assert p.slack is not None and p.score is not None  # pending: seconds to spare and the pick score
    done = res[-1].props[0]
    assert done.met_at is not None and done.slack is None  # met: no time slack any more


def test_a_non_finite_predicate_is_left_out_of_the_qp_with_a_warning(capfd):
    ex = Executor(parse("F[0,9](x > 2) & F[0,5](10 ^ 300 * 10 ^ 300 < x)"), POINT_ROBOT, PointRobot())
    x = np.zeros(2)
    for k in range(40):
        r = ex.step(k * DT, x, np.zeros(0), set())
        x = x + DT * r.u
    assert any(w.kind == "barrier" and "not finite" in w.text for w in r.warnings)
    assert not any(w.kind == "solver" for w in r.warnings)
    assert x[0] > 0.5  # the finite obligation is still pursued
    assert "ERROR" not in capfd.readouterr().err  # OSQP never saw the bad row
