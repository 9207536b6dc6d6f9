"""Online modifications (issue 4): findMods on the paper's example, intersectB, modifyProp relevance, errors."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from core import ast as A
from core.automata import are_equivalent, from_hoa, product, translate
from core.errors import SpecError
from core.findmods import find_mods, shorthand
from core.model import PointRobot
from core.parse import parse
from core.printer import format_formula
from core.runtime import Executor
from core.vocabulary import POINT_ROBOT

ALARM = "G(alarm -> F[0,7](dist(3,4) < 1))"
ALARM_NEW = ("(G(alarm -> F[0,15](dist(3,5) < 0.5)) & G[0,50](dist(1,1) > 0.5)) "
             "| G(alarm -> F[0,15](dist(0,4) < 1))")
ENV = np.zeros(0)


def test_find_mods_paper_example():
    m = find_mods(parse(ALARM).formula, parse(ALARM_NEW).formula)
    assert [format_formula(p) for p in m.psi] == [
        format_formula(parse("G[0,50](dist(1,1) > 0.5)").formula),
        format_formula(parse("G(alarm -> F[0,15](dist(0,4) < 1))").formula),
    ]
    assert m.ops == ("&", "|")
    assert len(m.changes) == 1
    ch = m.changes[0]
    assert ch.target == "temporal" and set(ch.kinds) == {"timing", "predicate"}
    assert ch.old == parse("F[0,7](dist(3,4) < 1)").formula
    assert ch.new == parse("F[0,15](dist(3,5) < 0.5)").formula


@pytest.mark.parametrize("edited, change", [
    ("G(!(a | x > 3) & b -> F[0,5](y > 1))", ("x > 1", "x > 3")),  # a predicate of the trigger: a pi change
    ("G(!(a | x > 1) & c -> F[0,5](y > 1))", None),  # another event
    ("G((a | x > 1) & b -> F[0,5](y > 1))", None),  # the negation dropped
    ("G(!(a | x > 1 | y > 0) & b -> F[0,5](y > 1))", None),  # one more operand
    ("G(b & !(a | x > 1) -> F[0,5](y > 1))", None),  # operands swapped
])
def test_find_mods_matches_a_trigger_only_up_to_its_predicates(edited, change):
    old = parse("G(!(a | x > 1) & b -> F[0,5](y > 1))").formula
    if change is None:
        with pytest.raises(SpecError, match="beyond its predicates") as ei:
            find_mods(old, parse(edited).formula)
        assert ei.value.kind == "mismatch" and ei.value.line == 1 and ei.value.column in (3, 4)  # the condition
        return
    (ch,) = find_mods(old, parse(edited).formula).changes
    assert ch.target == "trigger" and ch.index == 0 and (format_formula(ch.old), format_formula(ch.new)) == change


def test_paper_example_gives_B_x_B1_and_B2():
    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.array([0.0, 0.0]), ENV, set())
    res = ex.modify(ALARM_NEW, 0.05)
    assert res.kinds == ("conjunction", "disjunction", "timing", "predicate") or set(res.kinds) == {
        "conjunction", "disjunction", "timing", "predicate"}
    assert len(ex.runs) == 2
    first, second = ex.runs
    assert len(first.components) == 2 and len(second.components) == 1  # [B x B1, B2], not [B x B1, B2 x B1]
    assert "G p" in first.components[1].conj.ltl
    # the pi change was applied in place: the original proposition now targets (3,5) within [0,15]
    p = next(p for p in ex.props.values() if p.path == (0, 0, 0))
    assert p.bound.hi == 15 and "dist(3, 5)" in p.text
    assert ex.spec == parse(ALARM_NEW)


def test_conjunction_at_t0_equivalent_to_direct_translation():
    base, extra = "G(a -> F[0,5](x > 1))", "G(b -> F[0,5](y > 1))"
    ex = Executor(parse(base), POINT_ROBOT, PointRobot())
    ex.modify("& " + extra, 0.0)
    run = ex.runs[0]
    # explicit product of the running components from their current states vs translating Psi & Psi'
    auts = [from_hoa(_real_hoa(c)) for c in run.components]
    prod = product(auts[0], auts[1], min(run.states[0]), min(run.states[1]))
    direct = translate(f"({run.components[0].conj.ltl}) & ({run.components[1].conj.ltl})")
    assert are_equivalent(prod, direct)


def _real_hoa(comp):
    """The component's automaton with its canonical AP names replaced by the real ones."""
    hoa = comp.aut.hoa()
    for i, name in enumerate(comp.conj.names):
        hoa = hoa.replace(f'"c{i}"', f'"{name}"')
    return hoa


def test_conjunction_mid_run_starts_from_current_state():
    ex = Executor(parse("G(a -> F[0,5](x > 1))"), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.array([0.0, 0.0]), ENV, {"a"})  # armed, not met -> waiting state
    waiting = ex.runs[0].states[0]
    assert ex.runs[0].components[0].aut.distance(min(waiting)) > 0
    ex.modify("& F[0,5](y > 1)", 0.05)
    assert ex.runs[0].states[0] == waiting  # the old component keeps its state
    new = ex.runs[0].components[1]
    assert ex.runs[0].states[1] == frozenset([new.aut.initial])
    # the new obligation is armed at the time of the modification
    newp = next(p for p in ex.props.values() if "y > 1" in p.text)
    assert ex.pstate[newp.name].armed_at == pytest.approx(0.05)


def test_room_visited_already_is_no_longer_relevant():
    spec = "F[0,15](dist(2,0) < 0.3)"
    # before the visit: the change retargets the robot
    ex = Executor(parse(spec), POINT_ROBOT, PointRobot())
    x = np.zeros(2)
    r = ex.step(0.0, x, ENV, set())
    res = ex.modify("F[0,15](dist(0,2) < 0.3)", 0.0)
    assert not any(f.kind == "no-longer-relevant" for f in res.feedback)
    for k in range(1, 200):
        r = ex.step(k * 0.05, x, ENV, set())
        x = x + 0.05 * r.u
        if r.props[0].met_at is not None:
            break
    assert abs(x[0]) < 0.35 and abs(x[1] - 2) < 0.35  # went to the new room
    # after the visit: moving the room is no longer relevant; the suggestion is a conjunction
    res = ex.modify("F[0,15](dist(-2,0) < 0.3)", k * 0.05)
    fb = [f for f in res.feedback if f.kind == "no-longer-relevant"]
    assert fb and "modification no longer relevant, add via conjunction" in fb[0].text
    assert fb[0].suggestion.startswith("&")
    assert parse(fb[0].suggestion[1:]) == parse("F[0,15](dist(-2,0) < 0.3)")
    ex.modify(fb[0].suggestion, k * 0.05 + 0.05)  # the suggestion applies as-is
    assert len(ex.runs[0].components) == 2


def test_timing_extension_moves_armed_deadline():
    ex = Executor(parse("G(pick -> F[0,30](dist(20,0) < 1))"), POINT_ROBOT, PointRobot(0.3))
    ex.step(0.0, np.zeros(2), ENV, set())
    r = ex.step(2.0, np.zeros(2), ENV, {"pick"})
    assert r.props[0].deadline == pytest.approx(32.0)
    assert any(w.kind == "deadline" for w in r.warnings)  # 19 m at 0.3 m/s: 63 s > 30 s
    res = ex.modify("G(pick -> F[0,80](dist(20,0) < 1))", 2.5)
    assert res.kinds == ("timing",)
    r = ex.step(3.0, np.zeros(2), ENV, set())
    p = r.props[0]
    assert p.armed_at == pytest.approx(2.0) and p.deadline == pytest.approx(82.0)
    assert not any(w.kind == "deadline" for w in r.warnings)


def _fingerprint(ex):
    return (
        ex.spec, ex.version, len(ex.history),
        [(c.conj.ltl, s) for run in ex.runs for c, s in zip(run.components, run.states)],
        {n: (p.text, p.bound, p.path) for n, p in ex.props.items()},
        {n: (s.armed_at, s.met_at) for n, s in ex.pstate.items()},
    )


@pytest.mark.parametrize("bad, line, col", [
    ("G(alarm -> F[0,7](dist(3,4) < ))", 1, None),  # syntax error
    ("G(alarm -> F[0,7](dist(3,4) < 1)) & G[0,5](zz > 1)", 1, None),  # unknown name
    ("G(alarm -> F[9,7](dist(3,4) < 1))", 1, None),  # a > b
    ("F[0,7](dist(3,4) < 1)", 1, 1),  # does not contain the running spec
])
def test_bad_modification_located_and_task_unchanged(bad, line, col):
    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.zeros(2), ENV, {"alarm"})
    before = copy.deepcopy(_fingerprint(ex))
    with pytest.raises(SpecError) as ei:
        ex.modify(bad, 0.05)
    assert ei.value.line == line
    if col is not None:
        assert ei.value.column == col
    assert _fingerprint(ex) == before


@pytest.mark.parametrize("running", [
    "F[0,5](x > 1)", "F[0,5](x > 1) & G[0,9](y < 2)", "F[0,5](x > 1) | G[0,9](y < 2)",
    "G(alarm -> F[0,5](x > 1) & G[0,3](y > 0)) & F[0,2](y > 1)",
    "(F[0,5](x > 1) | F[0,4](y > 1)) & G(alarm -> ((x > 1) U[0,3] (y > 0)))"])
@pytest.mark.parametrize("added", ["F[0,7](y > 3)", "F[0,7](y > 3) & G[0,1](x < 9)",
                                   "F[0,7](y > 3) | G[0,1](x < 9)", "G(beep -> F[0,2](x > 0))"])
@pytest.mark.parametrize("op", ["&", "|"])
def test_shorthand_gives_what_find_mods_finds(running, added, op):
    """The shorthand's result by construction is findMods' on the spec it builds (additions with their
    paths and operators, no change, every proposition's and trigger's old path mapped)."""
    old = parse(running).formula
    new, mods = shorthand(old, op, parse(added).formula)
    assert mods == find_mods(old, new)
    assert all(a.op == op for a in mods.additions) and mods.additions


def test_shorthand_uses_the_running_lets_and_is_found_by_construction():
    """``& Psi'`` may use the running spec's lets; findMods' result is the added operand, nothing changed,
    the running proposition at its old path; a let redefined in the added part, or an unknown name, is
    refused and located in the operator's text."""
    ex = Executor(parse("let r = x\nF[0,5](r > 1)"), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.zeros(2), ENV, set())
    (old,) = ex.props
    res = ex.modify("& G[0,9](r < 5)", 0.05)
    assert res.kinds == ("conjunction",) and res.mods.ops == ("&",) and res.mods.changes == ()
    assert [format_formula(p) for p in res.mods.psi] == ["G[0,9](r < 5)"]
    assert ex.props[old].path == (0,) and ex.spec == parse("let r = x\nF[0,5](r > 1) & G[0,9](r < 5)")
    new = next(n for n in ex.props if n != old)
    assert ex.props[new].function.robustness(np.array([2.0, 0.0]), ENV) == pytest.approx(3.0)  # r read as x
    before = copy.deepcopy(_fingerprint(ex))
    with pytest.raises(SpecError) as ei:
        ex.modify("& let r = y\nF[0,9](r > 2)", 0.1)
    assert ei.value.kind == "let" and ei.value.line == 1
    with pytest.raises(SpecError) as ei:
        ex.modify("&  F[0,9](zz > 2)", 0.1)
    assert (ei.value.line, ei.value.column) == (1, 11)
    assert _fingerprint(ex) == before


def test_several_modifications_disjunction_then_conjunction():
    ex = Executor(parse("G(a -> F[0,9](x > 1))"), POINT_ROBOT, PointRobot())
    x = np.zeros(2)
    ex.step(0.0, x, ENV, set())
    ex.modify("| G(a -> F[0,9](x < -1))", 0.05)
    assert len(ex.runs) == 2
    ex.modify("& G[0,100](y > -0.5)", 0.1)
    assert all(len(r.components) == 2 for r in ex.runs)
    assert isinstance(ex.spec.formula, A.SpecAnd) and isinstance(ex.spec.formula.args[0], A.SpecOr)
    # a further timing change still finds its proposition through the composed spec
    res = ex.modify("(G(a -> F[0,12](x > 1)) | G(a -> F[0,9](x < -1))) & G[0,100](y > -0.5)", 0.15)
    assert res.kinds == ("timing",)
    assert len(ex.history) == 3
    # the robot follows one of the disjuncts and satisfies it
    for k in range(4, 260):
        r = ex.step(k * 0.05, x, ENV, {"a"} if k == 5 else set())
        x = x + 0.05 * r.u
    assert abs(x[0]) > 1 and x[1] > -0.5
    assert r.satisfied_so_far


def test_dry_run_changes_nothing():
    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.zeros(2), ENV, set())
    before = copy.deepcopy(_fingerprint(ex))
    res = ex.modify(ALARM_NEW, 0.05, dry_run=True)
    assert res.dry_run and set(res.kinds) == {"conjunction", "disjunction", "timing", "predicate"}
    assert _fingerprint(ex) == before


def test_oversized_conjunction_is_refused_within_budget_and_task_untouched():
    from core.errors import RetaskError
    from core.runtime import ExecutorOptions

    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot(), ExecutorOptions(translate_timeout_s=1.0, max_states=500))
    ex.step(0.0, np.zeros(2), ENV, {"alarm"})
    before = copy.deepcopy(_fingerprint(ex))
    body = " & ".join(f"F[0,{5 + i}](x > {i})" for i in range(12))
    with pytest.raises(RetaskError) as ei:
        ex.modify(f"& G(go -> ({body}))", 0.05)
    assert ei.value.kind == "budget"
    assert "within 1 s" in ei.value.message or "over the cap of 500" in ei.value.message
    assert _fingerprint(ex) == before
    r = ex.step(0.05, np.zeros(2), ENV, set())  # the running task carries on
    assert r.props[0].armed_at == 0.0 and np.abs(r.u).max() > 0


def test_replace_restarts_with_the_new_spec():
    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.zeros(2), ENV, {"alarm"})
    with pytest.raises(SpecError) as ei:
        ex.modify("F[0,9](x > 2)", 0.05)  # not a modification of the running spec
    assert "replace" in ei.value.message
    res = ex.modify("F[0,9](x > 2)", 0.05, replace_spec=True)
    assert res.kinds == ("replace",) and ex.spec == parse("F[0,9](x > 2)")
    assert len(ex.runs) == 1 and len(ex.props) == 1
    p = next(iter(ex.props.values()))
    assert ex.pstate[p.name].armed_at == pytest.approx(0.05)
    assert ex.events == ()


def test_prepared_modification_is_refused_after_the_spec_changed():
    from core.errors import RetaskError

    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.zeros(2), ENV, set())
    p1 = ex.prepare("& G[0,50](x > -5)")
    ex.modify("G(alarm -> F[0,9](dist(3,4) < 1))", 0.05)
    with pytest.raises(RetaskError) as ei:
        ex.apply(p1)
    assert ei.value.kind == "stale"
    assert ex.spec == parse("G(alarm -> F[0,9](dist(3,4) < 1))")


def test_disjunction_added_after_the_event_inherits_the_pending_obligation():
    base = "G(go -> F[0,10](dist(4,0) < 0.5))"
    ex = Executor(parse(base), POINT_ROBOT, PointRobot(1.0))
    x = np.zeros(2)
    ex.step(0.0, x, ENV, {"go"})  # armed at 0, pending
    res = ex.modify("| G(go -> F[0,10](dist(-2,0) < 0.5))", 0.05)
    assert any(f.kind == "inherited" for f in res.feedback)
    new = next(p for p in ex.props.values() if "dist(-2, 0)" in p.text)
    assert ex.pstate[new.name].armed_at == 0.0  # the same arming as the running alternative
    comp = ex.runs[1].components[0]
    assert comp.aut.distance(min(ex.runs[1].states[0])) > 0  # its automaton waits for the obligation
    for k in range(1, 200):
        r = ex.step(k * 0.05, x, ENV, set())
        x = x + 0.05 * r.u
    assert math.hypot(x[0] + 2, x[1]) < 0.5  # it moved (to the nearer alternative) instead of idling
    assert r.satisfied_so_far


def test_validate_asks_spot_what_the_edit_changes():
    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot())
    ex.step(0.0, np.zeros(2), ENV, set())
    conj = ex.modify("& G[0,50](dist(1,1) > 0.5)", 0.05, dry_run=True)
    lang = [f for f in conj.feedback if f.kind == "language"]
    assert len(lang) == 1 and "the new task is stricter: it rejects some behaviours" in lang[0].text
    assert "G[0,50](dist(1, 1) > 0.5) broken" in lang[0].text  # the behaviour the conjunction forbids
    disj = ex.modify("| G(alarm -> F[0,15](dist(0,4) < 1))", 0.05, dry_run=True)
    lang = [f for f in disj.feedback if f.kind == "language"]
    assert "allows strictly more behaviours: it accepts everything the running one did" in lang[0].text
    assert "alarm" in lang[0].text and "cycle" not in lang[0].text  # no Spot syntax
    assert "F[0,15](dist(0, 4) < 1) (new alternative) met" in lang[0].text
    assert "F[0,7](dist(3, 4) < 1) never met" in lang[0].text  # inside the repeating part: never
    timing = ex.modify("G(alarm -> F[0,9](dist(3,4) < 1))", 0.05, dry_run=True)
    assert not any(f.kind == "language" for f in timing.feedback)  # same LTL: nothing to compare
    assert len(ex.runs) == 1 and ex.spec == parse(ALARM)  # dry runs changed nothing


def test_validate_compares_a_disjunction_against_a_large_running_spec():
    from sim2d.robot.scenario import load_scenario
    from sim2d.robot.stretch import StretchModel

    sc = load_scenario("static/scenarios/lab.toml")
    v = sc.vocabulary
    ex = Executor(parse(open("static/specs/collect.stl").read(), v), v, StretchModel())
    x = np.array([11.0, 7.0, 0.0, 0.1, 0.8, 6.0])
    env = v.env_vector({e.name: {"x": e.x, "y": e.y, "z": e.z} for e in sc.entities})
    ex.step(0.0, x, env, set())
    res = ex.modify("| " + open("static/specs/collect_dep2.stl").read(), dry_run=True)
    lang = [f for f in res.feedback if f.kind == "language"]
    assert lang and "allows strictly more behaviours" in lang[0].text  # five components: compared conjunct by conjunct
    assert "(new alternative)" in lang[0].text


def test_spots_word_reads_as_first_then_forever():
    """A lasso word with a prefix and a repeating part of two letters, in the operator's words: a reach
    obligation not met in the repeating part is never met; before it, only not yet met."""
    from types import SimpleNamespace as NS

    from core.automata import LassoWord
    from core.modify import _readable_word

    props = {"p0": NS(text="F[0,30](d_obj < 1)", kind="F"), "p1": NS(text="G(d_cone > 0.5)", kind="G")}
    word = LassoWord(((("e_pick", True), ("p0", False)), (("p0", False),)),
                     ((("p0", False), ("p1", True)), (("p1", False),)), "e_pick & !p0; !p0; cycle{!p0 & p1; !p1}")
    text = _readable_word(word, props, {})
    assert text == ("first: pick, F[0,30](d_obj < 1) not yet met; then: F[0,30](d_obj < 1) not yet met; "
                    "from then on, repeating: F[0,30](d_obj < 1) never met, G(d_cone > 0.5) holds; "
                    "G(d_cone > 0.5) broken")
    assert _readable_word(LassoWord((), ((("p0", True),),), "cycle{p0}"), props, {}) == (
        "at every step: F[0,30](d_obj < 1) met")
