"""Safety first by construction (core/invariants.py, core/control.py, core/runtime.py): a running invariant
G is never given up for a new liveness conjunct. An obligation that cannot be met while a holding G holds
is given up (reported lost, with the reason) when it is added or armed, before the G's barrier binds;
two invariants that clash are refused unless the operator names the one that gives way; the QP never
trades a safety row's slack for a liveness row. The tolerance: a holding G's barrier is h >= SAFETY_MARGIN
and is never violated by more than SAFETY_MARGIN, i.e. the predicate itself (h >= 0) stays true."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.barriers import SAFETY_MARGIN
from core.control import SLACK_TOL, BarrierQP, Row
from core.errors import RetaskError
from core.predict import PredictorConfig
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
QUICK = {"predict": "sync", "predictor_config": PredictorConfig(max_horizon_s=40.0), "predict_period_s": 2.0}
KEEP_OUT = (6.5, 5.0, 1.5)
"""dist(6.5, 5) > 1.5: a keep-out around object 2's spot (lab.toml: obj2 at (6.5, 5), d_obj2 = dist(obj2))."""
TOL = 0.005
"""The stated integration tolerance of a holding G's barrier (h >= SAFETY_MARGIN, 20 mm): never violated by more
than 5 mm (measured: 0.0 mm, bench/safety.py), so its predicate (h >= 0) is never false."""


@pytest.fixture(scope="module")
def lab():
    return load_scenario(LAB)


def _keep_out_h(s: Session) -> float:
    x = s.world.state()
    cx, cy, r = KEEP_OUT
    return float(np.hypot(x[0] - cx, x[1] - cy)) - r


def _run(s: Session, until: float) -> tuple[float, object]:
    """Step to ``until``; the smallest keep-out h seen and the last step's result."""
    low = _keep_out_h(s)
    r = None
    while s.t < until:
        r = s.step(1)
        low = min(low, _keep_out_h(s))
    return low, r


def _status(r, text: str):
    return next(p for p in r.props if p.text == text)


def _session(lab, spec: str, speed: float = 1.0) -> Session:
    s = Session(lab, spec, **QUICK)
    if speed != 1.0:
        s.set_speed(speed)
    return s


@pytest.mark.parametrize("speed", [1.0, 0.3])
def test_an_added_f_that_needs_the_keep_out_is_given_up_before_the_barrier_binds(lab, speed):
    s = _session(lab, "G[0,60](dist(6.5, 5) > 1.5)", speed)
    s.step(40)  # t = 2 s
    res = s.modify("& F[0,25](d_obj2 < 1)")
    f = next(n for n, p in s.executor.props.items() if p.text == "F[0,25](d_obj2 < 1)")
    # given up at once, with the reason, before a single step has pulled toward it
    assert f in s.executor.lost
    assert "cannot be met while G[0,60](dist(6.5, 5) > 1.5) holds" in s.executor.lost_reason(f)
    assert any(fb.kind == "lost" for fb in res.feedback)
    low, r = _run(s, 30.0)
    assert low >= SAFETY_MARGIN - TOL  # the barrier violated by no more than the tolerance
    assert low > 1.0  # and never pressed: no pull toward the keep-out at all
    g = _status(r, "G[0,60](dist(6.5, 5) > 1.5)")
    assert not g.violated
    lost = _status(r, "F[0,25](d_obj2 < 1)")
    assert lost.violated and lost.lost is not None  # the F is the one given up (and judged missed)
    s.close()


def test_the_lost_report_is_a_warning_while_the_obligation_is_open(lab):
    s = _session(lab, "G[0,60](dist(6.5, 5) > 1.5)")
    s.step(2)
    s.modify("& F[0,25](d_obj2 < 1)")
    r = s.step(2)
    w = [w for w in r.warnings if w.kind == "lost"]
    assert w and "reported lost" in w[0].text and "given up for the invariant" in w[0].text
    s.close()


@pytest.mark.parametrize("speed", [1.0, 0.5])
def test_several_conjuncts_keep_the_invariant_and_meet_what_can_be_met(lab, speed):
    """An added F that needs the keep-out is given up while the others are met; at full speed one of them
    is a goal just outside the keep-out behind it, so the robot goes round hugging the barrier (where the
    differential drive's tracking error showed: 7 mm inside without the margin)."""
    s = _session(lab, "G[0,90](dist(6.5, 5) > 1.5) & F[0,80](d_obj < 1)", speed)
    s.step(40)
    goals = ["F[0,80](d_obj < 1)"]
    if speed == 1.0:
        goals.append("F[0,85](dist(4.6, 5.5) < 0.3)")
        s.modify("& F[0,25](d_obj2 < 1) & F[0,85](dist(4.6, 5.5) < 0.3)")
    else:
        s.modify("& F[0,25](d_obj2 < 1)")
    low, r = _run(s, 36.0 if speed == 1.0 else 50.0)
    assert low >= SAFETY_MARGIN - TOL  # the barrier violated by no more than the tolerance
    assert not _status(r, "G[0,90](dist(6.5, 5) > 1.5)").violated
    if speed == 1.0:  # (at half speed the drive's turning blend is off: meeting goals is not this test's subject)
        assert all(_status(r, g).met_at is not None for g in goals)
    assert _status(r, "F[0,25](d_obj2 < 1)").lost is not None
    s.close()


@pytest.mark.parametrize("goal", ["d_obj2 < 1.45", "d_obj2 < 1.52"])
def test_pressing_head_on_into_the_keep_out_does_not_break_its_barrier(lab, goal):
    """An F the static check cannot give up (d_obj2 < 1.45: too close to 1.5 for its cells; < 1.52: outside
    the keep-out but inside its margin) pulls the base straight at the keep-out's centre: the differential
    drive, turning while it is pushed, broke through by 3 cm when the barrier held only for the commanded
    velocity; it holds for the motion the base really makes too."""
    s = _session(lab, "G[0,60](dist(6.5, 5) > 1.5)")
    s.step(40)
    s.modify(f"& F[0,25]({goal})")
    low, r = _run(s, 32.0)
    assert low >= SAFETY_MARGIN - TOL
    assert not _status(r, "G[0,60](dist(6.5, 5) > 1.5)").violated
    s.close()


def test_a_triggered_f_armed_later_is_given_up_when_it_arms(lab):
    s = _session(lab, "G[0,60](dist(6.5, 5) > 1.5) & G(pick -> F[0,20](d_obj2 < 1))")
    s.step(10)
    assert not s.executor.lost
    s.event("pick")
    s.step(1)
    f = next(n for n, p in s.executor.props.items() if p.text == "F[0,20](d_obj2 < 1)")
    assert f in s.executor.lost  # at the step that armed it
    low, _ = _run(s, 25.0)
    assert low > 1.0
    s.close()


# ---------------------------------------------------------------- two invariants that clash


CLASH = "& G[20,60](dist(6.5, 5) < 1.2)"
"""A second invariant (inside 1.2 m of the keep-out's centre from t = 21 s) that cannot hold with the first."""


def test_validate_says_two_invariants_clash_and_apply_refuses_without_give_way(lab):
    s = _session(lab, "G[0,60](dist(6.5, 5) > 1.5)")
    s.step(20)
    dry = s.modify(CLASH, dry_run=True)
    conflict = [fb for fb in dry.feedback if fb.kind == "conflict"]
    assert conflict and "cannot hold together" in conflict[0].text and "give_way" in conflict[0].text
    v = s.executor.version
    with pytest.raises(RetaskError) as e:
        s.modify(CLASH)
    assert e.value.kind == "conflict" and "give_way" in e.value.message
    assert s.executor.version == v  # nothing changed
    with pytest.raises(RetaskError) as e:
        s.modify(CLASH, give_way=["p9"])  # names nothing in the task
    assert e.value.kind == "bad_request" and s.executor.version == v
    s.close()


def test_the_invariant_the_operator_names_gives_way_and_the_other_holds(lab):
    s = _session(lab, "G[0,60](dist(6.5, 5) > 1.5)")
    s.step(20)
    dry = s.modify(CLASH, dry_run=True, give_way=["G[20,60](dist(6.5, 5) < 1.2)"])
    assert any(fb.kind == "given-way" for fb in dry.feedback)
    assert not any(fb.kind == "conflict" for fb in dry.feedback)
    res = s.modify(CLASH, give_way=["G[20,60](dist(6.5, 5) < 1.2)"])
    assert any(fb.kind == "given-way" for fb in res.feedback)
    new = next(n for n, p in s.executor.props.items() if p.text == "G[20,60](dist(6.5, 5) < 1.2)")
    assert new in s.executor.lost and new in s.executor.given_way
    low, r = _run(s, 15.0)
    assert low > 1.0 and not _status(r, "G[0,60](dist(6.5, 5) > 1.5)").violated
    s.close()


def test_naming_the_running_invariant_lets_the_new_one_be_enforced(lab):
    s = _session(lab, "G[0,60](dist(6.5, 5) > 1.5)")
    s.step(20)
    s.modify(CLASH, give_way=["p0"])
    assert "p0" in s.executor.lost
    _, r = _run(s, 30.0)
    assert _keep_out_h(s) < -0.3  # the robot went to where the new invariant holds
    assert not _status(r, "G[20,60](dist(6.5, 5) < 1.2)").violated
    assert _status(r, "G[0,60](dist(6.5, 5) > 1.5)").lost is not None
    s.close()


# ---------------------------------------------------------------- the QP itself


def test_a_liveness_row_never_buys_slack_on_a_safety_row_that_can_hold():
    """A liveness row with a huge right-hand side (an F ramped in near its deadline) against a safety row
    that holds at u_x >= 0: slack weights alone let the QP trade safety for the liveness row's slack."""
    qp = BarrierQP(np.array([-0.2, -0.2]), np.array([0.2, 0.2]))
    rows = [Row("g", np.array([1.0, 0.0]), 0.0, safety=True), Row("f", np.array([-1.0, 0.0]), 1e4)]
    res = qp.solve(rows, np.array([-0.2, 0.0]))
    assert res.ok
    assert float(rows[0].a @ res.u) >= rows[0].rhs - SLACK_TOL  # the safety row holds at the control given
    assert res.slack[0] <= SLACK_TOL


def test_the_api_refuses_a_clash_and_takes_give_way(make_console, api_client):
    app = make_console(LAB, spec_text="G[0,60](dist(6.5, 5) > 1.5)", viser=False)
    c = api_client(app)
    c.ok("step", n=5)
    dry = c.ok("modify", spec=CLASH, dry_run=True)
    assert any(f["kind"] == "conflict" for f in dry["feedback"]), dry["feedback"]
    spec = c.ok("state")["spec"]
    rep = c.call("modify", spec=CLASH)
    assert rep["ok"] is False and rep["error"]["kind"] == "conflict" and "give_way" in rep["error"]["message"]
    assert c.ok("state")["spec"] == spec
    bad = c.call("modify", spec=CLASH, give_way="p0")
    assert bad["ok"] is False and bad["error"]["kind"] == "bad_request" and bad["error"].get("field") == "give_way"
    res = c.ok("modify", spec=CLASH, give_way=["G[20,60](dist(6.5, 5) < 1.2)"])
    assert any(f["kind"] == "given-way" for f in res["feedback"]), res["feedback"]
