"""The predictor (core/predict.py, core/intervals.py): static checks, rollouts, and their use in the session
(warnings with a lead time, fixes only when confirmed, lost obligations, Validate's feasibility)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from core.parse import parse
from core.predict import PredictorConfig, conflicts, impossible_props
from core.runtime import Executor
from sim2d.robot.scenario import load_scenario
from sim2d.robot.stretch import LIMIT_WORDS, state_box
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
LAB_FAR = ROOT / "static" / "scenarios" / "lab_far.toml"
RISK = ("deadline", "predicted-miss", "impossible", "conflict")
QUICK = {"predict": "sync", "predictor_config": PredictorConfig(max_horizon_s=40.0), "predict_period_s": 2.0}
"""In-line forecasts every 2 simulated seconds (and after every action), looking 40 s ahead: what these
tests need, at a third of the cost of the product's defaults."""


@pytest.fixture(scope="module")
def lab():
    return load_scenario(LAB)


def _box(sc):
    s = Session(sc)
    return state_box(s.model.limits, s.world.arena), s


def _name(ex, text_start: str) -> str:
    return next(n for n, p in ex.props.items() if p.text.startswith(text_start))


# ---------------------------------------------------------------- static checks


def test_interval_bounds_prove_a_predicate_beyond_the_limits(lab):
    box, s = _box(lab)
    ex = Executor(parse("F[0,20](d > 1.5) & F[0,20](d > 1.0) & F[0,9](dist(obj1) > 30) & F[0,9](dist(obj1) > 3)"
                        " & F[0,5](beta > 13 | d < 0.5)", lab.vocabulary), lab.vocabulary, s.model)
    env = s._fill(s._env).copy()
    imp = impossible_props(ex, box, env, LIMIT_WORDS)
    texts = {ex.props[n].text: why for n, why in imp.items()}
    assert texts == {"F[0,20](d > 1.5)": "d > 1.5 is beyond the 1.1 m reach",
                     "F[0,9](dist(obj1) > 30)": "dist(obj1) > 30 cannot hold anywhere inside the state limits"}


def test_overlapping_obligations_that_cannot_hold_together_conflict(lab):
    box, s = _box(lab)
    ex = Executor(parse("G[0,100](beta > 3) & F[10,15](beta < 1) & F[0,5](beta < 4) & G[0,50](beta < 5)",
                        lab.vocabulary), lab.vocabulary, s.model)
    env = s._fill(s._env).copy()
    found = {(ex.props[c.a].text, ex.props[c.b].text) for c in conflicts(ex, box, env, 0.0)}
    # beta < 4 and beta < 5 are both possible together with beta > 3; only the grasp is pinned out
    assert found == {("G[0,100](beta > 3)", "F[10,15](beta < 1)")}


def test_a_clone_steps_without_touching_the_running_executor(lab):
    _, s = _box(lab)
    s.step(5)
    s.event("pick")
    s.step(5)
    ex = s.executor
    before = ({n: (st.armed_at, st.met_at, st.violated_at, dict(st.schedules)) for n, st in ex.pstate.items()},
              [list(r.states) for r in ex.runs], ex.t, ex.version)
    c = ex.clone()
    x = s.world.state()
    env = s._fill(s._env).copy()
    for k in range(200):
        r = c.step(s.t + 0.2 * k, x, env)
        x = x + 0.2 * r.u
    c.modify("& F[0,20](d > 0.5)")
    assert c.pstate[_name(c, "F[0,30]")].met_at is not None  # the copy got there
    after = ({n: (st.armed_at, st.met_at, st.violated_at, dict(st.schedules)) for n, st in ex.pstate.items()},
             [list(r.states) for r in ex.runs], ex.t, ex.version)
    assert after == before


# ---------------------------------------------------------------- the seen cases, in a session


def _until(s: Session, cond, limit_s: float):
    end = s.t + limit_s
    while s.t < end:
        r = s.step()
        if cond(r):
            return r
    return None


def test_beyond_reach_is_lost_at_once_and_the_collect_task_still_delivers(lab):
    s = Session(lab, **QUICK)
    s.step(20)
    s.event("pick")
    s.step(40)
    t_mod = s.t
    s.modify("& F[0,20](d > 1.5)")
    r = _until(s, lambda r: any(w.kind == "impossible" for w in r.warnings), 1.0)
    assert r is not None, "warned within a second of the modification"
    w = next(w for w in r.warnings if w.kind == "impossible")
    assert "d > 1.5 is beyond the 1.1 m reach" in w.text and w.suggestion is None and w.t <= t_mod + 0.2
    bad = _name(s.executor, "F[0,20](d > 1.5)")
    assert bad in s.executor.lost
    seen_fix = False
    while s.t < 95:
        r = s.step()
        seen_fix |= any(w.prop == bad and w.suggestion for w in r.warnings)
    assert not seen_fix, "no bound is suggested for an impossible obligation"
    assert s.world.entities_["obj1"].placed_on == "dep1", "the obligations that can be met still are"


def test_a_contradicting_invariant_is_warned_as_a_conflict_without_a_useless_bound(lab):
    s = Session(lab, **QUICK)
    s.step(20)
    s.event("pick")
    s.modify("& G[0,100](beta > 3)")
    ex = s.executor
    grasp = _name(ex, "F[10,15](beta < 1)")
    armed = _until(s, lambda r: ex.pstate[grasp].armed_at is not None, 60.0)
    assert armed is not None
    t_armed = ex.pstate[grasp].armed_at
    r = _until(s, lambda r: any(w.kind == "conflict" for w in r.warnings), 1.5)
    assert r is not None, "the conflict is warned when the grasp is armed"
    w = next(w for w in r.warnings if w.kind == "conflict")
    assert w.prop == grasp and "G[0,100](beta > 3)" in w.text and w.t <= t_armed + 1.0
    while ex.pstate[grasp].violated_at is None and s.t < t_armed + 20:
        r = s.step()
        assert not [w for w in r.warnings if w.prop == grasp and w.suggestion], r.warnings


@pytest.mark.parametrize("depot, missed", [((0.6, 2.5), True), ((1.0, 6.0), False)])
def test_a_moved_depot_is_predicted_with_the_real_driving_time(lab, depot, missed):
    """After the grasp the depot moves: 25 s of U[0,25] are not enough to reach (0.6, 2.5) (warned at once,
    then missed) and just enough for (1.0, 6.0) (no warning, met with about a second to spare)."""
    s = Session(lab, **QUICK)
    s.step(20)
    s.event("pick")
    assert _until(s, lambda r: s.world.held is not None, 60.0) is not None
    s.step(20)
    s.move("dep1", *depot)
    ex = s.executor
    reach = next(n for n, p in ex.props.items() if p.kind == "U-reach")
    warned = None
    while s.t < 62:
        r = s.step()
        if warned is None and any(w.prop == reach and w.kind in RISK for w in r.warnings):
            warned = r.t
    st = ex.pstate[reach]
    assert (st.violated_at is not None) is missed
    if missed:
        assert warned is not None and warned <= st.violated_at - 5.0
    else:
        assert warned is None and st.met_at is not None


# ---------------------------------------------------------------- Validate


def test_validate_says_infeasible_for_a_bound_the_robot_cannot_meet():
    s = Session(load_scenario(LAB_FAR), predict="off")
    s.step(20)
    s.event("pick")
    s.step(40)
    spec = s.executor.spec_text
    before = (spec, s.executor.version, s.executor.pstate[_name(s.executor, "F[0,30]")].armed_at)
    r = s.modify(spec.replace("F[0,30](d_obj < 1)", "F[0,20](d_obj < 1)"), dry_run=True)
    fb = r.feedback[-1]
    assert fb.kind == "infeasible" and "F[0,20](d_obj < 1) predicted to miss" in fb.text
    need = int(fb.text.split("needs >= [0, ")[1].split("]")[0])
    assert 33 <= need <= 40  # the robot needs ~35 s from the pick (lab_far.toml)
    assert fb.suggestion is not None and "F[0,20](d_obj < 1)" not in fb.suggestion
    ok = s.modify(spec.replace("F[0,30](d_obj < 1)", "F[0,45](d_obj < 1)"), dry_run=True)
    assert ok.feedback[-1].kind == "feasible"
    s.step(300)  # t = 18 s
    past = s.modify(spec.replace("F[0,30](d_obj < 1)", "F[0,10](d_obj < 1)"), dry_run=True)
    assert past.feedback[-1].kind == "infeasible" and "already past" in past.feedback[-1].text
    assert (s.executor.spec_text, s.executor.version,
            s.executor.pstate[_name(s.executor, "F[0,30]")].armed_at) == before
    applied = s.modify(spec.replace("F[0,30](d_obj < 1)", "F[0,20](d_obj < 1)"))  # Apply is still allowed
    assert applied.ok and "F[0,20](d_obj < 1)" in s.executor.spec_text


def test_the_background_predictor_refreshes_while_the_session_steps(lab):
    s = Session(lab, predict="thread")
    s.step(20)
    s.event("pick")
    s.step(2)
    s.modify("& F[0,20](d > 1.5)")
    end = time.monotonic() + 60
    while time.monotonic() < end and (s.forecast_ is None or s.forecast_.version != s.executor.version):
        time.sleep(0.05)  # the thread wakes on the modification; nothing steps meanwhile
    assert s.forecast_ is not None and s.forecast_.version == s.executor.version
    r = s.step()
    assert [w for w in r.warnings if w.kind == "impossible"]
    assert math.isfinite(s.forecast_.ms)


def test_the_api_returns_validates_verdict_in_the_feedback(make_console, api_client):
    app = make_console(LAB_FAR, viser=False)
    c = api_client(app)
    c.ok("event", name="pick")
    c.ok("step", n=20)
    st = c.ok("state")
    new = st["spec"].replace("F[0,30](d_obj < 1)", "F[0,20](d_obj < 1)")
    dry = c.ok("modify", spec=new, dry_run=True)
    fb = [f for f in dry["feedback"] if f["kind"] == "infeasible"]
    assert fb and "needs >= [0, " in fb[0]["text"] and fb[0]["suggestion"], dry["feedback"]
    assert c.ok("state")["spec"] == st["spec"]
    ok = c.ok("modify", spec=st["spec"].replace("F[0,30](d_obj < 1)", "F[0,50](d_obj < 1)"), dry_run=True)
    assert [f for f in ok["feedback"] if f["kind"] == "feasible"], ok["feedback"]


def test_close_ends_the_background_predictor(lab):
    s = Session(lab, predict="thread")
    th = s._pred_thread
    s.step(3)
    s.event("pick")
    s.close()
    assert th is not None and not th.is_alive() and s._pred_thread is None
    s.step(3)  # the session itself still steps; only the look-ahead stopped
