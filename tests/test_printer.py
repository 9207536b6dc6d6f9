"""core.printer: exact output for precedence cases, and parse(format_spec(s)) == s over generated ASTs."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.ast import (
    Always,
    And,
    Attr,
    BinOp,
    Bound,
    Call,
    Event,
    Eventually,
    Let,
    Name,
    Neg,
    Not,
    Num,
    Or,
    Pred,
    Spec,
    SpecAnd,
    SpecOr,
    Trigger,
    Until,
)
from core.parse import parse, parse_expr
from core.printer import format_expr, format_formula, format_number, format_spec
from core.vocabulary import Vocabulary

VOCAB = Vocabulary(
    state=("x", "y", "theta"),
    heading="theta",
    entities=(("obj1", ("x", "y", "z")), ("cone1", ("x", "y"))),
    lets=(("d_obj", "dist(obj1)"), ("theta_obj", "bearing(obj1)")),
)
X, Y = Name("x"), Name("y")


def N(v):
    return Num(float(v))


def P(left, op, right):
    return Pred(left, op, right)


# ---------------------------------------------------------------- exact output


@pytest.mark.parametrize(
    "expr,text",
    [
        (BinOp("-", X, BinOp("-", Y, N(1))), "x - (y - 1)"),
        (BinOp("-", BinOp("-", X, Y), N(1)), "x - y - 1"),
        (BinOp("+", X, BinOp("+", Y, N(1))), "x + (y + 1)"),
        (BinOp("*", BinOp("+", X, Y), N(2)), "(x + y) * 2"),
        (BinOp("+", X, BinOp("*", Y, N(2))), "x + y * 2"),
        (BinOp("/", X, BinOp("*", Y, N(2))), "x / (y * 2)"),
        (BinOp("^", X, BinOp("^", Y, N(2))), "x^y^2"),
        (BinOp("^", BinOp("^", X, Y), N(2)), "(x^y)^2"),
        (BinOp("^", N(-2), N(2)), "(-2)^2"),
        (BinOp("^", Neg(X), N(2)), "(-x)^2"),
        (Neg(BinOp("^", X, N(2))), "-x^2"),
        (BinOp("^", N(2), Neg(X)), "2^-x"),
        (BinOp("-", X, N(-3)), "x - -3"),
        (BinOp("*", N(-3), X), "-3 * x"),
        (Neg(Neg(X)), "--x"),
        (Neg(BinOp("+", X, Y)), "-(x + y)"),
        (Call("min", (BinOp("+", X, Y), N(1), Attr("obj1", "z"))), "min(x + y, 1, obj1.z)"),
        (Call("dist", (Name("obj1"),)), "dist(obj1)"),
    ],
)
def test_expression_parentheses_are_minimal_and_exact(expr, text):
    assert format_expr(expr) == text
    assert parse_expr(text, VOCAB) == expr


def test_numbers_round_trip():
    assert format_number(3.0) == "3"
    assert format_number(-0.0) == "0"
    assert format_number(0.1) == "0.1"
    assert format_number(1e-7) == "1e-07"
    assert format_number(1e20) == "1e+20"
    assert format_number(2.5) == "2.5"
    assert format_number(math.inf) == "inf"
    for v in (0.1, 1 / 3, 1e-300, 5e-324, 1.7976931348623157e308, 123456789.125, 1e16, 9007199254740993.0):
        assert parse_expr(format_number(v)) == Num(v)


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_any_finite_float_round_trips(v):
    assert parse_expr(format_number(v)) == Num(v)


def test_state_formula_output():
    a, b, c = P(X, "<", N(1)), P(Y, "<", N(1)), P(X, ">", N(2))
    assert format_formula(Or((a, And((b, c))))) == "x < 1 | y < 1 & x > 2"
    assert format_formula(And((Or((a, b)), c))) == "(x < 1 | y < 1) & x > 2"
    assert format_formula(And((And((a, b)), c))) == "(x < 1 & y < 1) & x > 2"
    assert format_formula(Not(a)) == "!(x < 1)"
    assert format_formula(Not(Event("alarm"))) == "!alarm"
    assert format_formula(Not(Not(Event("alarm")))) == "!!alarm"
    assert format_formula(Not(And((a, Event("e"))))) == "!(x < 1 & e)"


def test_temporal_output():
    a, b = P(X, "<", N(1)), P(Y, ">=", N(0.5))
    assert format_formula(Always(Bound(0, 5), a)) == "G[0,5](x < 1)"
    assert format_formula(Eventually(Bound(0.5, math.inf), a)) == "F[0.5,inf](x < 1)"
    assert format_formula(Until(Bound(0, 25), a, And((a, b)))) == "(x < 1) U[0,25] (x < 1 & y >= 0.5)"
    t = Trigger(And((Event("alarm"), a)), SpecAnd((Eventually(Bound(0, 1), a), Always(Bound(1, 2), b))))
    assert format_formula(t) == "G(alarm & x < 1 -> F[0,1](x < 1) & G[1,2](y >= 0.5))"
    f1, f2, f3 = (Eventually(Bound(0, i), a) for i in (1, 2, 3))
    assert format_formula(SpecOr((SpecAnd((f1, f2)), f3))) == "F[0,1](x < 1) & F[0,2](x < 1) | F[0,3](x < 1)"
    assert format_formula(SpecAnd((SpecOr((f1, f2)), f3))) == "(F[0,1](x < 1) | F[0,2](x < 1)) & F[0,3](x < 1)"
    assert format_formula(SpecAnd((SpecAnd((f1, f2)), f3))) == "(F[0,1](x < 1) & F[0,2](x < 1)) & F[0,3](x < 1)"


def test_format_spec_lets_and_line_breaking():
    short = Spec(
        (Let("r", Call("dist", (N(3), N(4)))),),
        Trigger(Event("alarm"), Eventually(Bound(0, 7), P(Name("r"), "<", N(1)))),
    )
    assert format_spec(short) == "let r = dist(3, 4)\nG(alarm -> F[0,7](r < 1))"
    assert parse(format_spec(short)) == short
    long = SpecAnd(tuple(Always(Bound(0, i), P(X, "<", N(i))) for i in range(1, 8)))
    text = format_spec(Spec((), long))
    assert text.split("\n")[1] == "& G[0,2](x < 2)"
    assert parse(text).formula == long


def test_a_disjunction_keeps_its_conjunction_one_conjunct_a_line():
    """After a disjunction the running spec is (Ψ) | Ψ': the editor still shows Ψ one conjunct a line."""
    conj = SpecAnd(tuple(Always(Bound(0, i), P(X, "<", N(i))) for i in range(1, 8)))
    new = Eventually(Bound(0, 9), P(X, ">", N(3)))
    f = SpecOr((conj, new))
    text = format_spec(Spec((), f))
    assert text.split("\n") == [
        "G[0,1](x < 1)", *(f"& G[0,{i}](x < {i})" for i in range(2, 8)), "| F[0,9](x > 3)"
    ]
    assert parse(text).formula == f
    both = SpecOr((conj, SpecAnd((new, new))))  # a short conjunction stays on its line
    assert format_spec(Spec((), both)).split("\n")[-1] == "| F[0,9](x > 3) & F[0,9](x > 3)"
    assert parse(format_spec(Spec((), both))).formula == both


def test_a_spec_prints_through_the_printer_only():
    """core.ast imports nothing of the project: a Spec has no text of its own (format_spec gives it)."""
    s = parse("G(alarm => F[0,7](dist(3,4)<1))")
    assert format_spec(s) == "G(alarm -> F[0,7](dist(3, 4) < 1))"
    assert str(s) != format_spec(s)


def test_unknown_node_is_a_type_error():
    with pytest.raises(TypeError):
        format_formula(object())


# ---------------------------------------------------------------- generated ASTs round-trip

_FLOATS = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False) | st.sampled_from(
    [0.0, 1.0, 0.1, 1e-9, 3e20, -2.5]
)
_NAMES = st.sampled_from(["x", "y", "theta", "d_obj", "theta_obj", "r1"])
_ATTRS = st.sampled_from([Attr("obj1", "x"), Attr("obj1", "z"), Attr("cone1", "y")])
_ENT = st.sampled_from([Name("obj1"), Name("cone1")])


def _extend(children):
    unary = st.sampled_from(["abs", "sqrt", "sin", "cos"])
    binary = st.sampled_from(["hypot", "atan2"])
    return st.one_of(
        children.filter(lambda e: type(e) is not Num).map(Neg),
        st.builds(BinOp, st.sampled_from(["+", "-", "*", "/", "^"]), children, children),
        st.builds(lambda f, a: Call(f, (a,)), unary, children),
        st.builds(lambda f, a, b: Call(f, (a, b)), binary, children, children),
        st.builds(
            lambda f, a: Call(f, tuple(a)), st.sampled_from(["min", "max"]), st.lists(children, min_size=2, max_size=3)
        ),
        st.builds(lambda a, b: Call("dist", (a, b)), children, children),
    )


_LEAF = st.one_of(
    _FLOATS.map(Num),
    _NAMES.map(Name),
    _ATTRS,
    _ENT.map(lambda e: Call("dist", (e,))),
    _ENT.map(lambda e: Call("bearing", (e,))),
)
EXPR = st.recursive(_LEAF, _extend, max_leaves=6)
PRED = st.builds(Pred, EXPR, st.sampled_from(["<", "<=", ">", ">="]), EXPR)


def _state(allow_events):
    leaf = PRED | st.sampled_from([Event("alarm"), Event("pick")]) if allow_events else PRED
    return st.recursive(
        leaf,
        lambda c: st.one_of(
            c.map(Not),
            st.lists(c, min_size=2, max_size=3).map(lambda a: And(tuple(a))),
            st.lists(c, min_size=2, max_size=3).map(lambda a: Or(tuple(a))),
        ),
        max_leaves=4,
    )


PHI, ALPHA = _state(False), _state(True)


@st.composite
def BOUND(draw):
    lo = draw(st.floats(min_value=0, max_value=1e4, allow_nan=False))
    hi = draw(st.floats(min_value=lo, max_value=1e5, allow_nan=False) | st.just(math.inf))
    return Bound(lo, hi)


_TEMPORAL_LEAF = st.one_of(
    st.builds(Eventually, BOUND(), PHI),
    st.builds(Always, BOUND(), PHI),
    st.builds(Until, BOUND(), PHI, PHI),
)
PSI = st.recursive(
    _TEMPORAL_LEAF,
    lambda c: st.one_of(
        st.builds(Trigger, ALPHA, c),
        st.lists(c, min_size=2, max_size=3).map(lambda a: SpecAnd(tuple(a))),
        st.lists(c, min_size=2, max_size=3).map(lambda a: SpecOr(tuple(a))),
    ),
    max_leaves=5,
)
_LET_EXPR = st.recursive(
    st.one_of(_FLOATS.map(Num), st.sampled_from(["x", "y", "d_obj"]).map(Name), _ATTRS), _extend, max_leaves=4
)
SPEC = st.builds(
    lambda e1, f: Spec((Let("r1", e1),), f),
    _LET_EXPR,
    PSI,
)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(SPEC)
def test_print_parse_round_trip(spec):
    text = format_spec(spec)
    again = parse(text, VOCAB)
    assert again == spec, text
    assert format_spec(again) == text


@settings(max_examples=300, deadline=None)
@given(EXPR)
def test_expression_round_trip(e):
    assert (
        parse_expr(
            format_expr(e),
            Vocabulary(VOCAB.state, heading="theta", entities=VOCAB.entities, lets=VOCAB.lets + (("r1", "1"),)),
        )
        == e
    )


def test_format_formula_accepts_bounds_lets_and_specs():
    assert format_formula(Bound(0, math.inf)) == "[0,inf]"
    assert format_formula(Let("r", BinOp("*", X, N(2)))) == "let r = x * 2"
    s = parse("let r = x\nG[0,1](r < 1)")
    assert format_formula(s) == format_spec(s) == "let r = x\nG[0,1](r < 1)"
