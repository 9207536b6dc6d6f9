"""The AST's one way through the tree: children, walk and the queries parse, prep and the monitor use."""

from __future__ import annotations

import pytest
from _lab import LAB  # noqa: E402  (tests/ is on sys.path, as for _corpus)

from core import ast as A
from core.parse import parse
from core.printer import format_formula

ALARM = "G(alarm -> F[0,7](dist(3, 4) < 1))"


def test_children_are_source_order_and_skip_bounds():
    f = parse("G(alarm & x > 1 -> F[0,7](x < 1) & y < 2 U[0,3] x > 0)").formula
    cond, body = A.children(f)
    assert (cond, body) == (f.cond, f.body)
    assert [type(c) for c in A.children(cond)] == [A.Event, A.Pred]
    ev, until = A.children(body)
    assert A.children(ev) == (ev.body,)  # the bound [0,7] is not a child
    assert A.children(until) == (until.left, until.right)
    assert A.children(A.Num(1.0)) == () and A.children(A.Bound(0, 1)) == ()


def test_children_of_expressions_lets_and_whole_specs():
    spec = parse("let r = -hypot(x, 2 * y)\nF[0,1](r < 1)")
    let, formula = A.children(spec)
    assert let == spec.lets[0] and formula == spec.formula
    (neg,) = A.children(let)
    (call,) = A.children(neg)
    assert call.func == "hypot"
    assert A.children(call) == call.args
    assert [format_formula(c) for c in A.children(call.args[1])] == ["2", "y"]


def test_walk_is_preorder_left_to_right():
    f = parse("F[0,1](x < 1) & G[0,2](y > 2 | !(x < 3))").formula
    kinds = [type(n).__name__ for n in A.walk(f)]
    assert kinds == [
        "SpecAnd", "Eventually", "Pred", "Name", "Num", "Always", "Or", "Pred", "Name", "Num",
        "Not", "Pred", "Name", "Num",
    ]


def test_walk_does_not_recurse_on_a_deep_chain():
    e: A.Expr = A.Name("x")
    for _ in range(5000):  # far deeper than Python's recursion limit
        e = A.Neg(e)
    assert sum(1 for _ in A.walk(e)) == 5001


def test_predicates_keep_order_and_repeats():
    f = parse("G(x > 1 | x > 1 -> F[0,1](y < 2) & G[0,1](x < 3))").formula
    assert [format_formula(p) for p in A.predicates(f)] == ["x > 1", "x > 1", "y < 2", "x < 3"]
    assert [format_formula(p) for p in A.predicates(f.cond)] == ["x > 1", "x > 1"]


def test_events_and_trigger_events():
    f = parse("G(alarm | !door -> F[0,1](x < 1)) & G(x > 2 -> G(bell -> F[0,2](y < 1)))").formula
    assert A.events(f) == {"alarm", "door", "bell"}
    assert A.trigger_events(f) == {"alarm", "door", "bell"}
    assert A.events(f.args[0].body) == frozenset()
    # an event outside a trigger condition (a node the parser refuses) is an event but not a trigger event
    bare = A.SpecAnd((A.Eventually(A.Bound(0, 1), A.Event("siren")), f.args[0]))
    assert A.events(bare) == {"siren", "alarm", "door"}
    assert A.trigger_events(bare) == {"alarm", "door"}


def test_node_at_follows_the_temporal_skeleton():
    f = parse(f"{ALARM} & (F[0,1](x < 1) | G[0,2](y < 2))").formula
    assert A.node_at(f, ()) is f
    assert format_formula(A.node_at(f, (0, 0))) == "F[0,7](dist(3, 4) < 1)"  # 0 = a trigger's body
    assert format_formula(A.node_at(f, (1, 1))) == "G[0,2](y < 2)"
    with pytest.raises(IndexError):
        A.node_at(f, (0, 0, 0))  # F is a leaf of the skeleton
    with pytest.raises(IndexError):
        A.node_at(f, (2,))


def test_replace_at_and_with_bound_rebuild_only_the_path():
    f = parse(f"{ALARM} & F[0,1](x < 1)").formula
    leaf = A.node_at(f, (0, 0))
    g = A.replace_at(f, (0, 0), A.with_bound(leaf, A.Bound(0, 9)))
    assert format_formula(g) == "G(alarm -> F[0,9](dist(3, 4) < 1)) & F[0,1](x < 1)"
    assert g.args[1] is f.args[1]  # the untouched operand is shared, not copied
    assert A.replace_at(f, (), leaf) is leaf
    u = parse("x < 1 U[0,2] y > 1").formula
    assert A.with_bound(u, A.Bound(1, 3)) == A.Until(A.Bound(1, 3), u.left, u.right)
    with pytest.raises(TypeError):
        A.with_bound(f, A.Bound(0, 1))
    with pytest.raises(IndexError):
        A.replace_at(leaf, (0,), leaf)


def test_walk_covers_every_name_the_lab_spec_uses():
    spec = parse("let g = d_obj2\nG[0,5](g < 1 & obj1.z > z_dep2) & F[0,9](dist(dep1) < 0.2)", LAB)
    names = {n.name for n in A.walk(spec) if type(n) is A.Name}
    attrs = {(n.entity, n.attr) for n in A.walk(spec) if type(n) is A.Attr}
    assert names == {"g", "d_obj2", "z_dep2", "dep1"} and attrs == {("obj1", "z")}


def test_skeleton_and_paths_yield_every_temporal_node():
    f = parse(f"{ALARM} & (F[0,1](x < 1) | G[0,2](y < 2 & x > 0))").formula
    got = [(p, type(n).__name__) for p, n in A.paths(f)]
    assert got == [((), "SpecAnd"), ((0,), "Trigger"), ((0, 0), "Eventually"), ((1,), "SpecOr"),
                   ((1, 0), "Eventually"), ((1, 1), "Always")]
    assert all(A.node_at(f, p) is n for p, n in A.paths(f))
    assert [p for p, _ in A.paths(f.args[1], (1,))] == [(1,), (1, 0), (1, 1)]
    assert list(A.skeleton(f)) == [n for _, n in A.paths(f)]
