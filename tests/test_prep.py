"""prepSpec (core/prep.py): the abstraction to LTL, the propositions it records, and state functions."""

from __future__ import annotations

import numpy as np
import pytest

from core.parse import parse
from core.predicates import Scope
from core.prep import NameAllocator, canonicalise, prep_spec, state_function
from core.vocabulary import POINT_ROBOT

ENV = np.zeros(0)


def _prep(text: str, **kw):
    spec = parse(text)
    return prep_spec(spec.formula, Scope.for_spec(spec, POINT_ROBOT), NameAllocator(), **kw)


def test_the_papers_alarm_example_abstracts_to_g_alarm_implies_f_p():
    p = _prep("G(alarm -> F[0,7](dist(3, 4) < 1))")
    (tr,) = p.triggers
    (prop,) = p.props
    assert p.ltl == f"((G(e_alarm -> (F {prop.name}))))"
    assert (prop.kind, prop.bound.lo, prop.bound.hi, prop.trigger) == ("F", 0.0, 7.0, tr.name)
    assert prop.text == "F[0,7](dist(3, 4) < 1)" and prop.path == (0,)  # 0: the trigger's body
    assert (tr.text, tr.events, tr.observations, tr.path) == ("alarm", ("alarm",), (), ())
    assert p.events == ("alarm",) and p.observations == ()


def test_trigger_predicates_become_observed_propositions_in_order():
    p = _prep("G(x > 1 & !alarm | y < 2 -> F[0,5](y < 1))")
    (tr,) = p.triggers
    assert [o.text for o in p.observations] == ["x > 1", "y < 2"]
    assert tr.observations == tuple(o.name for o in p.observations)
    o1, o2 = tr.observations
    assert p.disjuncts[0][0].ltl == f"G((({o1} & !(e_alarm)) | {o2}) -> (F {p.props[0].name}))"
    assert all(o.trigger == tr.name for o in p.observations)


def test_top_level_conjuncts_are_separate_and_equal_shapes_share_one_canonical_form():
    p = _prep("F[0,2](x < 3) & G[1,4](y > 0) & F[0,9](y > 2)")
    (conjuncts,) = p.disjuncts
    assert [c.path for c in conjuncts] == [(0,), (1,), (2,)]
    assert [c.canonical for c in conjuncts] == ["F c0", "G c0", "F c0"]
    assert [c.names for c in conjuncts] == [(p.props[0].name,), (p.props[1].name,), (p.props[2].name,)]
    assert [q.kind for q in p.props] == ["F", "G", "F"]


def test_a_top_level_disjunction_is_one_automaton_per_disjunct_unless_told_otherwise():
    text = "F[0,2](x < 3) | F[0,4](y > 1) & G[0,4](x > -5)"
    split = _prep(text)
    assert [[c.path for c in d] for d in split.disjuncts] == [[(0,)], [(1, 0), (1, 1)]]
    whole = _prep(text, split_or=False)
    assert len(whole.disjuncts) == 1 and len(whole.disjuncts[0]) == 1 and whole.disjuncts[0][0].path == ()


def test_until_gives_partnered_hold_and_reach_propositions():
    p = _prep("x < 1 U[0,5] y > 2")
    q, r = p.props
    assert (q.kind, r.kind) == ("U-hold", "U-reach")
    assert q.partner == r.name and r.partner == q.name and q.text == r.text == "(x < 1) U[0,5] (y > 2)"
    assert p.disjuncts[0][0].ltl == f"({q.name} U {r.name})"


def test_names_are_unique_across_preparations_sharing_an_allocator():
    alloc = NameAllocator()
    spec = parse("G(x > 1 -> F[0,1](y < 1))")
    scope = Scope.for_spec(spec, POINT_ROBOT)
    a = prep_spec(spec.formula, scope, alloc)
    b = prep_spec(spec.formula, scope, alloc, base_path=(1,))
    names = [q.name for q in a.props + b.props] + [o.name for o in a.observations + b.observations]
    assert len(set(names)) == len(names) == 4
    assert b.props[0].path == (1, 0) and b.triggers[0].path == (1,)


def test_canonicalise_renames_aps_in_order_of_first_appearance():
    assert canonicalise("G((o7 & !e_go) -> (F p12)) & F p12") == ("G((c0 & !c1) -> (F c2)) & F c2",
                                                                  ("o7", "e_go", "p12"))


def test_state_function_is_max_over_clauses_of_min_over_literals():
    phi = parse("F[0,1]((x < 1 & y > 0) | !(x < 4))").formula.body
    f = state_function(phi, Scope.for_vocab(POINT_ROBOT))
    assert len(f.clauses) == 2 and [lit.sign for lit in f.clauses[1]] == [-1]
    assert f.robustness(np.array([0.0, 3.0]), ENV) == pytest.approx(1.0)  # min(1 - 0, 3 - 0)
    assert f.robustness(np.array([6.0, 3.0]), ENV) == pytest.approx(2.0)  # the negated clause: 6 - 4
    r, clause = f.best(np.array([6.0, 3.0]), ENV)
    assert r == pytest.approx(2.0) and clause is f.clauses[1]
    goals = [lit.goal for c in f.clauses for lit in c]
    assert goals == [0.25, 0.001, 0.5]  # a quarter of the threshold, clipped to [1e-3, 0.5]


def test_state_function_refuses_events():
    with pytest.raises(TypeError):
        state_function(parse("G(alarm -> F[0,1](x < 1))").formula.cond, Scope.for_vocab(POINT_ROBOT))
