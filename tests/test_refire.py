"""A trigger that fires again keeps the earlier instance's deadline (issue 18 §2).

G(alpha -> Psi) requires Psi at every instant alpha rises (the paper's Psi_alarm reading): an instance still
open when the trigger fires again is not given up, it binds first (meeting an F inside both windows meets
both). Each case is run through the executor (on scripted samples, so the trace is known) and through the
independent monitor on the same samples; the lab_far run of the issue through the session, the predictor,
the warnings and the phase view."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from console.gui import obligation_tag
from console.phases import build_lanes, lanes_html
from core.model import PointRobot
from core.parse import parse
from core.runtime import Executor
from core.vocabulary import POINT_ROBOT
from sim2d.robot.scenario import load_scenario
from sim2d.task.monitor import Trace, check
from sim2d.task.runner import _Records
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
ENV = np.zeros(0)
DT = 0.5


def _replay(spec: str, until: float, x_of, events: dict[float, str]):
    """Step an executor on scripted samples (every DT s, the state ``x_of(t)``, events at their times);
    returns the executor, every step's result and the same samples as a monitor trace."""
    ex = Executor(parse(spec), POINT_ROBOT, PointRobot(1.0))
    ts = [k * DT for k in range(int(round(until / DT)) + 1)]
    xs = np.array([x_of(t) for t in ts], float)
    evs = [frozenset([events[t]]) if t in events else frozenset() for t in ts]
    results = [ex.step(t, x, ENV, ev) for t, x, ev in zip(ts, xs, evs)]
    names = sorted(set(events.values()))
    trace = Trace(np.array(ts), xs, ("x", "y"), {}, {e: np.array([e in ev for ev in evs]) for e in names})
    return ex, results, trace


def _at(results, t: float):
    return next(r for r in results if abs(r.t - t) < 1e-9)


def _prop(r, text: str, kind: str | None = None):
    (p,) = [p for p in r.props if p.text == text and kind in (None, p.kind)]
    return p


def _verdict(spec: str, trace: Trace):
    r = check(parse(spec), POINT_ROBOT, trace)
    return [(o.armed_at, o.status) for o in r.obligations], r


def test_the_earlier_deadline_binds_and_its_miss_is_reported():
    spec = "G(e -> F[0,10](x > 5))"
    ex, res, trace = _replay(spec, 20.0, lambda t: (6.0 if t >= 12.0 else 0.0, 0.0), {1.0: "e", 5.0: "e"})
    p = _prop(_at(res, 6.0), "F[0,10](x > 5)")
    assert (p.armed_at, p.deadline) == (1.0, 11.0)  # main: armed 5, due 15
    assert p.queued == ((5.0, 15.0),)
    r = _at(res, 11.5)  # the first sample past the first deadline
    p = _prop(r, "F[0,10](x > 5)")
    assert p.violated and (p.armed_at, p.deadline) == (5.0, 15.0) and not r.satisfied_so_far
    assert [w.text for w in r.warnings if w.kind == "violation"] == [
        "F[0,10](x > 5) missed its deadline (the instance armed at t = 1.0 s; the one armed at t = 5.0 s runs on)"]
    r = _at(res, 12.0)  # the second instance is met; the first one's miss stays on the record
    assert _prop(r, "F[0,10](x > 5)").met_at == 12.0 and not r.satisfied_so_far
    assert not ex.task.satisfied()
    obls, mr = _verdict(spec, trace)
    assert obls == [(1.0, "violated"), (5.0, "met")] and not mr.satisfied and not mr.satisfied_so_far


def test_meeting_inside_both_windows_meets_both_and_a_later_edge_arms_afresh():
    spec = "G(e -> F[0,10](x > 5))"
    ex, res, trace = _replay(spec, 30.0, lambda t: (6.0 if t >= 8.0 else 0.0, 0.0),
                             {1.0: "e", 5.0: "e", 20.0: "e"})
    p = _prop(_at(res, 8.0), "F[0,10](x > 5)")
    assert p.met_at == 8.0 and p.queued == () and _at(res, 8.0).satisfied_so_far
    p = _prop(_at(res, 20.0), "F[0,10](x > 5)")  # the edge after both were met: a fresh instance, met at once
    assert (p.armed_at, p.met_at, p.queued) == (20.0, 20.0, ())
    assert res[-1].satisfied_so_far
    obls, mr = _verdict(spec, trace)
    assert obls == [(1.0, "met"), (5.0, "met"), (20.0, "met")] and mr.satisfied


def test_an_f_met_before_the_later_window_opens_leaves_the_later_instance_binding():
    spec = "G(e -> F[3,10](x > 5))"  # windows [4, 11] and [9, 16]: x > 5 only at 5 meets the first alone
    ex, res, trace = _replay(spec, 20.0, lambda t: (6.0 if 5.0 <= t < 6.0 else 0.0, 0.0), {1.0: "e", 6.0: "e"})
    p = _prop(_at(res, 7.0), "F[3,10](x > 5)")
    assert (p.armed_at, p.met_at, p.deadline) == (6.0, None, 16.0)
    assert _prop(_at(res, 16.5), "F[3,10](x > 5)").violated and not res[-1].satisfied_so_far
    obls, mr = _verdict(spec, trace)
    assert obls == [(1.0, "met"), (6.0, "violated")] and not mr.satisfied


def test_a_g_body_keeps_the_earlier_window():
    # windows [2, 4] and [3.5, 5.5]: x = 2 at 2.5 breaks the first only (main moved the window to [3.5, 5.5])
    spec = "G(e -> G[2,4](x < 1))"
    ex, res, trace = _replay(spec, 8.0, lambda t: (2.0 if t == 2.5 else 0.0, 0.0), {0.0: "e", 1.5: "e"})
    r = _at(res, 2.5)
    assert _prop(r, "G[2,4](x < 1)").violated and not r.satisfied_so_far
    assert any(w.kind == "violation" for w in r.warnings)
    assert _prop(_at(res, 2.0), "G[2,4](x < 1)").queued == ((1.5, 5.5),)
    assert _prop(_at(res, 3.0), "G[2,4](x < 1)").armed_at == 1.5  # the second instance binds from here
    assert not res[-1].satisfied_so_far
    obls, mr = _verdict(spec, trace)
    assert obls == [(0.0, "violated"), (1.5, "met")] and not mr.satisfied_so_far


def test_an_until_body_keeps_the_earlier_deadline():
    spec = "G(e -> (y < 1) U[0,10] (x > 5))"
    ex, res, trace = _replay(spec, 16.0, lambda t: (6.0 if t >= 12.0 else 0.0, 0.0), {1.0: "e", 5.0: "e"})
    u = "(y < 1) U[0,10] (x > 5)"
    assert _prop(_at(res, 11.5), u, "U-reach").violated and not res[-1].satisfied_so_far
    reach = _prop(_at(res, 6.0), u, "U-reach")
    assert (reach.armed_at, reach.deadline, reach.queued) == (1.0, 11.0, ((5.0, 15.0),))
    hold = _prop(_at(res, 12.0), u, "U-hold")
    assert hold.armed_at == 5.0 and hold.truth  # the hold side follows its reach side to the second instance
    obls, mr = _verdict(spec, trace)
    assert obls == [(1.0, "violated"), (5.0, "met")] and not mr.satisfied


def test_a_body_with_several_obligations_keeps_each_one_open_on_its_own():
    # at 5 the F[0,3] of the first instance was met (at 2): it is armed afresh; the F[0,10] is still open:
    # queued behind the first one, and x > 5 at 8 meets both of its instances
    spec = "G(e -> F[0,10](x > 5) & F[0,3](y > 1))"
    ex, res, trace = _replay(spec, 12.0, lambda t: (6.0 if t >= 8.0 else 0.0, 2.0 if t == 2.0 else 0.0),
                             {1.0: "e", 5.0: "e"})
    r = _at(res, 5.0)
    assert _prop(r, "F[0,10](x > 5)").queued == ((5.0, 15.0),) and _prop(r, "F[0,10](x > 5)").armed_at == 1.0
    assert (_prop(r, "F[0,3](y > 1)").armed_at, _prop(r, "F[0,3](y > 1)").queued) == (5.0, ())
    r = _at(res, 8.0)
    assert _prop(r, "F[0,10](x > 5)").met_at == 8.0 and _prop(r, "F[0,10](x > 5)").queued == ()
    assert _prop(_at(res, 8.5), "F[0,3](y > 1)").violated  # the second instance's F[0,3] was never met
    obls, mr = _verdict(spec, trace)
    assert obls == [(1.0, "met"), (1.0, "met"), (5.0, "met"), (5.0, "violated")] and not mr.satisfied


# ---------------------------------------------------------------- the run: lab_far, pick at 1 and 12


@pytest.fixture(scope="module")
def far_run():
    """lab_far, G(pick -> F[0,30](d_obj < 1)), pick at 1 s and at 12 s (about 35 s of driving), with the
    predictor in line; what the console shows at 20 s, and the log at 37 s."""
    sc = load_scenario(ROOT / "static" / "scenarios" / "lab_far.toml")
    rec = _Records()
    s = Session(sc, "G(pick -> F[0,30](d_obj < 1))", log=rec, predict="sync")
    seen = {}
    for k in range(1, 741):
        if any(abs(s.t - te) < 1e-9 for te in (1.0, 12.0)):  # a pulse for the step at 1 s and at 12 s
            s.event("pick")
        s.step()
        if k == 400:
            tel = s.telemetry()
            seen["tel"] = tel
            seen["fc"] = s.executor.forecast
            tree = parse(tel["spec"], sc.vocabulary).formula
            seen["lanes"] = build_lanes(tree, tel["props"], tel["t"], obligation_tag)
    seen["last"] = s.last
    seen["board"] = list(s.executor.board.log)
    seen["records"] = rec.messages
    s.close()
    return seen


def test_far_run_predicts_and_reports_the_first_instance_miss(far_run):
    tel = far_run["tel"]
    assert tel["t"] == pytest.approx(20.0)
    (p,) = tel["props"]
    assert (p["armed_at"], p["deadline"]) == (1.0, 31.0) and p["queued"] == [[12.0, 42.0]]  # main: 12, 42
    fc = far_run["fc"]
    o = fc.outcome(p["name"])
    assert o.armed_at == 1.0 and o.deadline == 31.0 and o.missed_at is not None  # the predictor's view
    later = [q for q in fc.outcomes if q.name == p["name"] and q.armed_at == 12.0]
    assert len(later) == 1 and later[0].deadline == 42.0 and later[0].met_at is not None  # the queued one
    assert any(w["kind"] == "deadline" and "t = 31.0 s" in w["text"] for w in tel["warnings"])
    viol = [w for w in far_run["board"] if w.kind == "violation"]
    assert viol and 31.0 <= viol[0].t <= 31.1
    last = far_run["last"]
    assert not last.satisfied_so_far and last.props[0].met_at is not None  # the second instance was met
    from sim2d.task.monitor import check_records

    r = check_records(far_run["records"])
    assert [(o.armed_at, o.status) for o in r.obligations] == [(1.0, "violated"), (12.0, "met")]
    assert not r.satisfied and not r.satisfied_so_far


def test_far_run_phase_view_shows_the_binding_deadline_and_the_next(far_run):
    (lane,) = far_run["lanes"]
    (node,) = lane.nodes
    assert node.deadline == 31.0 and node.state == "AT RISK"  # main: due 42 (and no word of the first pick)
    assert "then 1 more armed (due t = 42.00 s)" in node.detail
    page = lanes_html(far_run["lanes"])
    assert "due t = 31.00 s" in page and "then 1 more armed (due t = 42.00 s)" in page


BODIES = ("F[{a},{b}](x > 1)", "G[{a},{b}](y < 1)", "(y < 1) U[{a},{b}] (x > 5)",
          "F[{a},{b}](x > 5) & G[{a},{b}](y < 1)")


@pytest.mark.parametrize("seed", range(40))
def test_executor_and_monitor_agree_on_random_refires(seed):
    """Random bodies and bounds (point windows included), triggers fired 1-4 times at random steps, random
    piecewise-constant states: the executor's verdict equals the monitor's on the same samples."""
    import random

    rng = random.Random(seed)
    a = rng.choice((0, 1, 2))
    b = a + rng.choice((0, 1, 3))
    spec = f"G(e -> {rng.choice(BODIES).format(a=a, b=b)})"
    levels = [(rng.choice((0.0, 2.0, 6.0)), rng.choice((0.0, 2.0))) for _ in range(17)]
    events = {DT * k: "e" for k in rng.sample(range(0, 21), rng.randint(1, 4))}
    ex, res, trace = _replay(spec, 16.0, lambda t: levels[int(t)], events)
    obls, mr = _verdict(spec, trace)
    assert res[-1].satisfied_so_far == mr.satisfied_so_far, (spec, sorted(events), levels, obls)
