"""Issue 18 §3 and §4: a redefined let is a modification (findMods, executor, monitor and log agree on the
definitions in force), and a disjunction follows its most robust alternative (with the flip-flop guard)."""

from __future__ import annotations

from pathlib import Path

import pytest

from core import ast as A
from core.errors import SpecError
from core.findmods import changed_lets, find_mods
from core.parse import parse, resolved_lets
from core.predict import Outcome, Predictor
from core.printer import format_formula
from sim2d.robot.scenario import load_scenario
from sim2d.task.monitor import check_records
from sim2d.task.runner import _Records
from sim2d.task.session import Session
from tests._lab import LAB as LAB_VOCAB

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text(encoding="utf-8")
COLLECT_DEP2 = "\n".join(ln for ln in (ROOT / "static" / "specs" / "collect_dep2.stl").read_text(
    encoding="utf-8").splitlines() if not ln.startswith("#"))
OBJ2_LETS = "let d_obj = dist(obj2)\nlet theta_obj = bearing(obj2)\n"


@pytest.fixture(scope="module")
def lab():
    return load_scenario(LAB)


def _run_to(s: Session, t: float) -> None:
    while s.t < t - 1e-9:
        s.step()


def _dist(s: Session, name: str) -> float:
    e = s.world.entities_[name]
    st = s.telemetry()["state"]
    return float(((st["x"] - e.x) ** 2 + (st["y"] - e.y) ** 2) ** 0.5)


# ---------------------------------------------------------------- §3 let edits


def test_changed_lets_follow_chains_and_removals():
    x, y = A.Name("x"), A.Name("y")
    old = {"a": x, "b": A.BinOp("*", A.Name("a"), A.Num(2.0)), "c": y, "gone": x}
    new = {"a": y, "b": A.BinOp("*", A.Name("a"), A.Num(2.0)), "c": y}
    assert changed_lets(old, new) == {"a", "b", "gone"}  # b reads a; gone is defined in one only
    assert changed_lets(old, dict(old)) == frozenset()


def test_let_redefinition_is_a_predicate_change_of_every_reader():
    old = parse(COLLECT, LAB_VOCAB)
    new = parse(OBJ2_LETS + COLLECT, LAB_VOCAB)
    changed = changed_lets(resolved_lets(old, LAB_VOCAB), resolved_lets(new, LAB_VOCAB))
    assert changed == {"d_obj", "theta_obj"}
    mods = find_mods(old.formula, new.formula, lets=changed)
    got = {(c.target, c.old_path, c.index, c.lets) for c in mods.changes}
    assert got == {
        ("temporal", (0, 0), -1, ("d_obj",)),  # pick
        ("trigger", (1,), 0, ("d_obj",)), ("temporal", (1, 0), -1, ("theta_obj",)),  # align: near -> aligned
        ("trigger", (2,), 0, ("d_obj",)), ("trigger", (2,), 1, ("theta_obj",)),  # extend's trigger
        ("temporal", (2, 0, 0), -1, ("d_obj",)),  # reach: abs(d - d_obj)
    }  # retract and deposit read only d_dep/theta_dep: unchanged
    assert not mods.additions and all(c.kinds == ("predicate",) for c in mods.changes)
    pick = next(c for c in mods.changes if c.old_path == (0, 0))
    assert pick.describe() == "F[0,30](d_obj < 1) (redefined: d_obj)"
    assert find_mods(old.formula, new.formula).changes == ()  # the text alone: no change (the old answer)


def test_let_edit_is_executed_judged_and_logged_alike(lab):
    """The paper's second demo modification ("we modify d_obj such that a different object is picked up"):
    it answered no-change, the robot kept fetching object 1 and the monitor judged with the new lets."""
    rec = _Records()
    s = Session(lab, None, log=rec)
    s.event("pick")
    _run_to(s, 3.0)
    res = s.modify(OBJ2_LETS + COLLECT)
    assert res.kinds == ("predicate",) and [f.kind for f in res.feedback] == ["applied"]
    assert len(res.mods.changes) == 6
    pick = next(n for n, p in s.executor.props.items() if p.path == (0, 0))
    _run_to(s, 3.1)
    (ps,) = [p for p in s.last.props if p.name == pick]
    assert ps.robustness == pytest.approx(1.0 - _dist(s, "obj2"), abs=0.05)  # h reads object 2 now
    _run_to(s, 33.0)
    w = s.world.entities_
    assert w["obj2"].held and not w["obj1"].held and (w["obj1"].x, w["obj1"].y) == (6.0, 3.0)
    (logged,) = [m for topic, m in rec.messages if topic == "/modification"]
    assert logged["spec"].startswith(OBJ2_LETS) and logged["spec"] == s.executor.spec_text
    mon = check_records(rec.messages)
    assert mon.satisfied_so_far is s.last.satisfied_so_far is True
    assert [o.status for o in mon.obligations if o.prop == "F[0,30](d_obj < 1)"] == ["met"]


def test_let_edit_leaves_decided_obligations_and_applies_to_later_instances(lab):
    rec = _Records()
    spec = "F[0,40](d_obj < 1) & G(pick -> F[0,60](d_obj < 1))"
    s = Session(lab, spec, log=rec)
    _run_to(s, 25.0)  # object 1 reached at about 19 s: the F is met
    res = s.modify("let d_obj = dist(obj2)\n" + spec)
    (nlr,) = [f for f in res.feedback if f.kind == "no-longer-relevant"]
    assert "F[0,40](d_obj < 1) (redefined: d_obj)" in nlr.text and nlr.suggestion == "& F[0,40](d_obj < 1)"
    s.event("pick")  # the trigger's instance armed now reads the new definition
    _run_to(s, 40.0)
    assert _dist(s, "obj2") < 1.0
    mon = check_records(rec.messages)
    assert [(o.prop, o.status) for o in mon.obligations] == [("F[0,40](d_obj < 1)", "met"),
                                                            ("F[0,60](d_obj < 1)", "met")]
    assert mon.obligations[0].met_at < 25.0 < mon.obligations[1].met_at  # judged with the lets of its time
    assert mon.satisfied_so_far is s.last.satisfied_so_far is True


def test_shorthand_may_not_redefine_a_let_in_force(lab):
    s = Session(lab, None)
    s.step()
    before = s.executor.spec_text, s.executor.version
    with pytest.raises(SpecError) as ei:  # d_obj is the scenario's let: it was accepted, and read by the
        s.modify("& let d_obj = dist(obj2)\nF[0,9](d_obj < 1)")  # monitor for the running spec too
    assert ei.value.kind == "let" and (ei.value.line, ei.value.column) == (1, 7)
    assert "send the whole spec" in ei.value.message
    assert (s.executor.spec_text, s.executor.version) == before
    ok = s.modify("& let d_near = dist(obj2)\nF[0,9](d_near < 1)")  # a new name is an addition
    assert ok.kinds == ("conjunction",)


# ---------------------------------------------------------------- §4 the disjunction's switch


def test_disjunction_follows_the_more_robust_depot_without_noise(lab):
    """Depot 2 about 2 m from object 1, depot 1 4.4 m: with both offered after the pick, the robot delivers
    to depot 2 (it kept carrying to depot 1), and the depot-1 branch it does not need raises no warning."""
    rec = _Records()
    s = Session(lab, None, log=rec, predict="sync")
    s.move("dep2", 7.6, 1.8)
    s.event("pick")
    _run_to(s, 2.0)
    res = s.modify("| " + COLLECT_DEP2)
    assert res.kinds == ("disjunction",)
    dep1 = {n for n, p in s.executor.props.items() if "d_dep <" in p.text or "d_dep)" in p.text}
    noisy, followed = [], set()
    while s.t < 62.0 - 1e-9:
        s.step()
        followed.add(s.last.followed)
        noisy += [(s.t, w.kind, w.text) for w in s.last.warnings if w.prop in dep1 and w.kind != "branch"]
        assert not [w for w in s.last.warnings if "still misses" in w.text and "needs >=" in w.text]
    assert followed == {0, 1} and s.last.followed == 1
    assert s.world.entities_["obj1"].placed_on == "dep2"
    assert not noisy, noisy[:3]
    mon = check_records(rec.messages)
    assert mon.satisfied_so_far is s.last.satisfied_so_far is True


def test_a_fix_search_never_says_a_window_needs_less_than_it_has(monkeypatch):
    """The rollout with a looser bound meets the obligation 20 s after arming, the one with the suggested
    bound misses: "needs >= [0, 20] ... still misses" of a [0, 40] window contradicted itself."""
    ex = Session(load_scenario(LAB), "F[0,40](d_obj < 1)").executor
    (name,) = ex.props
    pr = Predictor([(-1.0, 1.0)] * 6, lambda x, u, dt: x)
    o = Outcome(name, "F[0,40](d_obj < 1)", "F", 0.0, 40.0, None, 41.0)
    monkeypatch.setattr(pr, "_met_with", lambda ex, o, b, *a: 20.0 if b.hi >= 100 else None)
    sugg, why = pr._search_fix(ex, o, 0.0, None, None, ())
    assert sugg is None and "needs" not in why and "[0, 40] is long enough" in why, why
    assert format_formula(ex.spec.formula) == "F[0,40](d_obj < 1)"
