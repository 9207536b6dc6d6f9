"""The running task's state (core/taskstate.py) on its own: each invariant its methods keep, without an executor."""

from __future__ import annotations

import numpy as np
import pytest

from core import ast as A
from core.automata import translate
from core.errors import RetaskError
from core.parse import parse
from core.predicates import Scope
from core.prep import event_ap, prep_spec, state_function
from core.printer import format_spec
from core.taskstate import Component, PropState, TaskState, window
from core.vocabulary import POINT_ROBOT

ENV = np.zeros(0)


def _comps(prepared) -> list[list[Component]]:
    return [[Component(translate(c.canonical), c) for c in d] for d in prepared.disjuncts]


def _task(text: str, t: float = 0.0) -> TaskState:
    spec = parse(text)
    task = TaskState(spec, Scope.for_spec(spec, POINT_ROBOT))
    prepared = prep_spec(spec.formula, task.scope, task.alloc)
    task.register(prepared, t)
    task.start(_comps(prepared))
    return task


def _step(task: TaskState, t: float, x, events=()) -> dict[str, bool]:
    x = np.asarray(x, float)
    events = frozenset(events)
    truth = {event_ap(e): True for e in events}
    task.observe(t, x, ENV, events, truth)
    task.judge(t, x, ENV, truth)
    task.advance(truth)
    return truth


def _only(task: TaskState, kind: str) -> str:
    (name,) = [n for n, p in task.props.items() if p.kind == kind]
    return name


def _addition(task: TaskState, text: str, path: tuple[int, ...], op: str):
    """A prepared operand for ``task`` at ``path`` (as core.modify prepares one), with its components."""
    prepared = prep_spec(parse(text).formula, task.scope, task.alloc, base_path=path, split_or=op == "|")
    return prepared, _comps(prepared)


def test_every_proposition_and_trigger_has_its_state_and_only_top_level_ones_start_armed():
    task = _task("F[0,5](x > 1) & G(alarm -> F[0,3](y > 1)) & G((x > 2) -> G[0,2](y > -5))", t=1.5)
    assert set(task.pstate) == set(task.props) and set(task.tstate) == set(task.triggers)
    assert len(task.triggers) == 2 and len(task.observations) == 1
    armed = {n for n, st in task.pstate.items() if st.armed_at == 1.5}
    assert armed == {n for n, p in task.props.items() if p.trigger is None} != set()
    assert all(task.pstate[n].armed_at is None for n, p in task.props.items() if p.trigger is not None)
    assert all(len(r.components) == len(r.states) for r in task.runs)
    assert task.version == 0 and not task.committed


def test_a_rising_edge_rearms_with_a_fresh_obligation_and_keeps_the_violation_record():
    task = _task("G(alarm -> F[0,1](x > 5))")
    p = _only(task, "F")
    _step(task, 0.0, [0, 0], {"alarm"})
    assert task.pstate[p].armed_at == 0.0
    _step(task, 0.5, [0, 0], {"alarm"})  # still true: no new edge, no re-arm
    assert task.pstate[p].armed_at == 0.0
    _step(task, 1.5, [0, 0])
    assert task.pstate[p].violated_at == 1.5 and not task.satisfied()
    _step(task, 2.0, [0, 0], {"alarm"})
    st = task.pstate[p]
    assert (st.armed_at, st.met_at, st.violated_at, st.violations) == (2.0, None, None, 1)
    assert task.tstate[next(iter(task.triggers))].last_rise == 2.0
    _step(task, 2.5, [6, 0])  # the new arming is met, the earlier violation still counts
    assert task.pstate[p].met_at == 2.5 and not task.satisfied()


def test_an_observed_trigger_predicate_falls_only_below_its_band():
    task = _task("G((x > 1) -> F[0,50](y > 1))")
    (o,) = task.observations
    p = _only(task, "F")
    band = task.observations[o].band
    assert 0 < band < 0.2
    _step(task, 0.0, [1.0, 0])  # h = 0: true, arms
    assert task.obs_truth[o] and task.pstate[p].armed_at == 0.0
    _step(task, 0.1, [1.0 - 0.5 * band, 0])  # inside the band: still true, no re-arm on the way back
    _step(task, 0.2, [1.0, 0])
    assert task.obs_truth[o] and task.pstate[p].armed_at == 0.0
    _step(task, 0.3, [1.0 - 2 * band, 0])  # below the band: false
    assert not task.obs_truth[o]
    _step(task, 0.4, [1.5, 0])  # a new rising edge arms a second instance, queued behind the open first one
    assert task.pstate[p].armed_at == 0.0 and task.pstate[p].queued == (pytest.approx(0.4),)


def test_window_semantics_f_latches_once_met_and_g_is_decided_at_its_window_end():
    task = _task("F[1,3](x > 1) & G[0,2](y > 0)")
    f, g = _only(task, "F"), _only(task, "G")
    assert window(task.props[f], task.pstate[f]) == (1.0, 3.0)
    truth = _step(task, 0.5, [2, 1])  # x > 1 before the window opens: not met yet
    assert task.pstate[f].met_at is None and not truth[f] and truth[g]
    _step(task, 1.0, [2, 1])
    _step(task, 1.5, [0, 1])  # x fell again: F stays met (latched)
    assert task.pstate[f].met_at == 1.0 and task.pstate[f].truth
    assert task.pstate[g].met_at is None
    _step(task, 2.5, [0, 1])  # G held through [0, 2]: decided
    assert task.pstate[g].met_at == 2.5 and task.pstate[g].violated_at is None and task.satisfied()


def test_a_g_broken_inside_its_window_is_violated_once():
    task = _task("G[0,5](y > 0)")
    g = _only(task, "G")
    truth = _step(task, 1.0, [0, -1])
    assert not truth[g] and task.pstate[g].violated_at == 1.0
    _step(task, 2.0, [0, -1])
    assert task.pstate[g].violated_at == 1.0 and not task.satisfied()


def test_intersect_b_adds_the_new_component_to_every_run_at_its_initial_state():
    task = _task("G(alarm -> F[0,5](x > 1)) | G(alarm -> F[0,5](y > 1))")
    _step(task, 0.0, [0, 0], {"alarm"})  # both runs leave their initial states
    before = [list(r.states) for r in task.runs]
    assert len(task.runs) == 2 and any(s != frozenset([c.aut.initial]) for r in task.runs
                                       for c, s in zip(r.components, r.states))
    prepared, comps = _addition(task, "G[0,9](x > -5)", (2,), "&")
    task.register(prepared, 0.0)
    task.intersect_b(comps[0])
    for run, old in zip(task.runs, before):
        assert run.states[:-1] == old and run.components[-1] is comps[0][0]
        assert run.states[-1] == frozenset([comps[0][0].aut.initial])
        assert len(run.components) == len(run.states)


def test_commit_keeps_one_run_and_a_new_run_lets_the_commit_method_choose_again():
    task = _task("F[0,5](x > 1) | F[0,5](y > 1)")
    second = task.runs[1]
    task.commit(1)
    assert task.runs == [second] and task.committed
    _, comps = _addition(task, "F[0,5](x < -1)", (2,), "|")
    run = task.add_run(comps[0])
    assert task.runs[-1] is run and run.label == "B1" and not task.committed
    assert run.states == [frozenset([c.aut.initial]) for c in run.components]


def test_changing_a_proposition_reinitialises_its_barriers_and_keeps_its_arming():
    task = _task("G(alarm -> F[0,5](x > 1))")
    p = _only(task, "F")
    _step(task, 0.5, [0, 0], {"alarm"})
    task.pstate[p].schedules["a literal"] = "a schedule"
    new = parse("F[0,9](x > 2)").formula
    task.change_prop(p, state_function(new.body, task.scope), new.bound, "F[0, 9](x > 2)")
    assert task.props[p].bound == A.Bound(0.0, 9.0) and task.props[p].text == "F[0, 9](x > 2)"
    assert task.pstate[p].schedules == {} and task.pstate[p].armed_at == 0.5
    assert task.version == 0  # the spec switches (a new version) only in switch
    assert task.props[p].function.robustness(np.array([1.5, 0.0]), ENV) < 0  # x > 2 now


def test_becoming_active_clears_the_schedules_staying_active_keeps_them():
    task = _task("F[0,5](x > 1) & F[0,5](y > 1)")
    a, b = task.props
    task.activate({a})
    task.pstate[a].schedules["k"] = "s"
    task.activate({a})
    assert task.pstate[a].schedules == {"k": "s"}
    task.activate({b})
    assert not task.pstate[a].active and task.pstate[b].active
    task.activate({a, b})
    assert task.pstate[a].schedules == {}


def test_switch_moves_only_the_given_names_and_is_one_new_version():
    task = _task("F[0,5](x > 1)")
    (p,) = task.props
    prepared, comps = _addition(task, "F[0,5](y > 1)", (0,), "&")  # a new operand at the old one's path
    task.register(prepared, 0.0)
    task.intersect_b(comps[0])
    (q,) = (n for n in task.props if n != p)
    new_spec = parse("F[0,5](y > 1) & F[0,5](x > 1)")
    task.switch(new_spec, format_spec(new_spec), Scope.for_spec(new_spec, POINT_ROBOT), {(): (1,)}, {p}, set())
    assert task.props[p].path == (1,) and task.props[q].path == (0,)
    assert task.spec is new_spec and task.version == 1
    assert task.spec_text == "F[0,5](y > 1) & F[0,5](x > 1)"  # the new version's text, not the old one's


def test_restart_leaves_nothing_of_the_old_task():
    task = _task("G(alarm -> F[0,5](x > 1)) | F[0,5](y > 1)")
    _step(task, 0.0, [0, 0], {"alarm"})
    task.commit(0)
    old = set(task.props) | set(task.triggers)
    spec = parse("G[0,5](y > -1)")
    prepared = prep_spec(spec.formula, Scope.for_spec(spec, POINT_ROBOT), task.alloc)
    task.restart(spec, format_spec(spec), Scope.for_spec(spec, POINT_ROBOT), prepared, _comps(prepared), 3.0)
    assert not old & (set(task.props) | set(task.triggers) | set(task.pstate) | set(task.tstate))
    assert set(task.pstate) == set(task.props) and task.triggers == {} and task.tstate == {}
    assert task.pstate[_only(task, "G")].armed_at == 3.0
    assert len(task.runs) == 1 and not task.committed and task.version == 1 and task.spec is spec
    assert task.spec_text == "G[0,5](y > -1)"


def test_a_copy_owns_every_mutable_part_and_shares_the_name_allocator():
    task = _task("(G(alarm -> F[0,5](x > 1)) & F[0,9](y > -1)) | G(alarm -> F[0,5](y > 1))")
    (p,) = (n for n, q in task.props.items() if q.trigger is None)  # armed from the start: changed in place
    before = task.pstate[p]
    c = task.copy()
    _step(c, 0.0, [0, 0], {"alarm"})
    assert c.pstate[p].met_at == 0.0
    c.pstate[p].schedules["k"] = "s"
    c.commit(1)
    prepared, comps = _addition(c, "G[0,9](x > -5)", (2,), "&")
    c.register(prepared, 0.0)
    c.intersect_b(comps[0])
    assert task.pstate[p] == before == PropState(armed_at=0.0)
    assert all(st == PropState() for n, st in task.pstate.items() if n != p)
    assert all(not ts.prev and ts.last_rise is None for ts in task.tstate.values())
    assert task.obs_truth == {} and len(task.runs) == 2 and not task.committed
    assert all(s == frozenset([cp.aut.initial]) for r in task.runs for cp, s in zip(r.components, r.states))
    assert set(task.props) == set(task.pstate) and not {q.name for q in prepared.props} & set(task.props)
    # names stay unique over copies: what the original prepares next cannot collide with the copy's
    other, _ = _addition(task, "G[0,9](x > -5)", (1,), "&")
    assert not {q.name for q in other.props} & set(c.props)


def test_inherit_arming_takes_over_the_trigger_and_replays_its_edge():
    task = _task("G(alarm -> F[0,10](x > 5))")
    (old,) = task.triggers
    _step(task, 1.0, [0, 0], {"alarm"})
    _step(task, 1.5, [0, 0])
    prepared, comps = _addition(task, "G(alarm -> F[0,10](y > 5))", (1,), "|")
    task.register(prepared, 1.5)
    run = task.add_run(comps[0])
    (tr,) = prepared.triggers
    assert task.pstate[prepared.props[0].name].armed_at is None
    task.inherit_arming(old, tr, run)
    assert task.tstate[tr.name].last_rise == 1.0 and task.tstate[tr.name].prev is False
    assert task.pstate[prepared.props[0].name].armed_at == 1.0
    comp = run.components[0]
    assert run.states[0] == comp.aut.step(frozenset([comp.aut.initial]), comp.mask({event_ap("alarm"): True}))
    assert run.states[0] != frozenset([comp.aut.initial])


def test_the_size_cap_counts_controlled_and_observed_propositions():
    task = _task("G((x > 1) -> F[0,5](y > 1)) & F[0,5](x > 2)")
    assert task.size() == 3
    task.check_size(1, cap=4)
    with pytest.raises(RetaskError) as e:
        task.check_size(2, cap=4)
    assert e.value.kind == "budget" and "5 propositions (2 new)" in e.value.message
    task.check_size(4, cap=4, kept=0)


def test_reachable_names_are_the_real_names_still_read_by_some_run():
    """What modifyProp's relevance asks: once F is met, its name is on no reachable edge; the trigger's event
    and obligation still are (real names, not the canonical c0, c1, ... of the translation cache)."""
    task = _task("F[0,5](x > 1) & G(alarm -> F[0,5](y > 1))")
    f = next(n for n, p in task.props.items() if p.trigger is None)
    g = next(n for n, p in task.props.items() if p.trigger is not None)
    assert task.reachable_names() == {f, g, event_ap("alarm")}
    _step(task, 0.0, [2, 0])
    assert task.pstate[f].met_at == 0.0
    assert task.reachable_names() == {g, event_ap("alarm")}
