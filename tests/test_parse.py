"""core.parse: exact AST shapes, located worded errors, robustness, and the fast LALR driver vs lark."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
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
    Pos,
    Pred,
    Spec,
    SpecAnd,
    SpecOr,
    Trigger,
    Until,
)
from core.errors import SpecError
from core.parse import (
    _CHUNKS,
    _FAST,
    _GRAMMAR,
    _PARSER,
    _parse_cached,
    _run,
    _run_split,
    parse,
    parse_expr,
    resolved_lets,
    vocab_lets,
)
from core.printer import format_spec
from core.vocabulary import POINT_ROBOT, Vocabulary

SPECS = Path(__file__).resolve().parent.parent / "static" / "specs"
from _lab import LAB  # noqa: E402  (tests/ is on sys.path, as for _corpus)


def P(left, op, right):
    return Pred(left, op, right)


def N(v):
    return Num(float(v))


X, Y = Name("x"), Name("y")


def formula(text, vocab=POINT_ROBOT):
    return parse(text, vocab).formula


def body(text, vocab=POINT_ROBOT):
    """The state formula inside G[0,1](...)."""
    return parse(f"G[0,1]({text})", vocab).formula.body


def lhs(expr_text):
    return body(f"{expr_text} < 0").left


# ---------------------------------------------------------------- shipped specs


@pytest.mark.parametrize(
    "name,vocab",
    [
        ("alarm.stl", POINT_ROBOT),
        ("alarm_new.stl", POINT_ROBOT),
        ("collect.stl", LAB),
        ("collect_dep2.stl", LAB),
        ("avoid.stl", LAB),
    ],
)
def test_shipped_spec_parses_prints_reparses(name, vocab):
    text = (SPECS / name).read_text()
    spec = parse(text, vocab, source=name)
    again = parse(format_spec(spec), vocab)
    assert again == spec
    assert format_spec(again) == format_spec(spec)


def test_alarm_exact_ast():
    f = formula((SPECS / "alarm.stl").read_text())
    assert f == Trigger(Event("alarm"), Eventually(Bound(0, 7), P(Call("dist", (N(3), N(4))), "<", N(1))))


def test_alarm_new_exact_shape():
    f = formula((SPECS / "alarm_new.stl").read_text())
    assert type(f) is SpecOr and len(f.args) == 2
    left, right = f.args
    assert type(left) is SpecAnd and [type(a) for a in left.args] == [Trigger, Always]
    assert left.args[0].body == Eventually(Bound(0, 15), P(Call("dist", (N(3), N(5))), "<", N(0.5)))
    assert left.args[1] == Always(Bound(0, 50), P(Call("dist", (N(1), N(1))), ">", N(0.5)))
    assert right == Trigger(Event("alarm"), Eventually(Bound(0, 15), P(Call("dist", (N(0), N(4))), "<", N(1))))


def test_collect_shape_and_numbers():
    f = formula((SPECS / "collect.stl").read_text(), LAB)
    assert type(f) is SpecAnd and len(f.args) == 5 and all(type(a) is Trigger for a in f.args)
    pick, align, extend, retract, deposit = f.args
    assert pick == Trigger(Event("pick"), Eventually(Bound(0, 30), P(Name("d_obj"), "<", N(1))))
    assert align == Trigger(P(Name("d_obj"), "<", N(1)), Eventually(Bound(0, 15), P(Name("theta_obj"), "<", N(0.1))))
    assert extend.cond == And((P(Name("d_obj"), "<", N(1)), P(Name("theta_obj"), "<", N(0.1))))
    reach, close = extend.body.args
    assert reach == Eventually(
        Bound(0, 10),
        And(
            (
                P(Call("abs", (BinOp("-", Name("z"), Attr("obj1", "z")),)), "<", N(0.05)),
                P(Call("abs", (BinOp("-", Name("d"), Name("d_obj")),)), "<", N(0.05)),
            )
        ),
    )
    assert close == Eventually(Bound(10, 15), P(Name("beta"), "<", N(1)))
    assert retract.cond == P(Name("beta"), "<", N(1))
    assert retract.body == Until(
        Bound(0, 25),
        P(Name("beta"), "<", N(1)),
        And(
            (
                P(Name("d_dep"), "<", N(1)),
                P(Name("d"), "<", N(0.2)),
                P(Call("abs", (BinOp("-", Name("z"), Attr("dep1", "z")),)), "<", N(0.1)),
            )
        ),
    )
    assert [type(a) for a in deposit.body.args] == [Eventually, Eventually]
    assert deposit.body.args[1] == Eventually(Bound(20, 25), P(Name("beta"), ">", N(3)))


def test_collect_dep2_differs_only_in_depot_names():
    a = (SPECS / "collect.stl").read_text()
    b = (SPECS / "collect_dep2.stl").read_text()
    sa, sb = parse(a, LAB), parse(b, LAB)
    assert sa.formula.args[:3] == sb.formula.args[:3]
    assert sa.formula.args[3] != sb.formula.args[3]
    swapped = format_spec(sa).replace("d_dep", "d_dep2").replace("theta_dep", "theta_dep2")
    assert parse(swapped.replace("dep1.z", "dep2.z"), LAB) == sb


def test_avoid_exact():
    f = formula((SPECS / "avoid.stl").read_text(), LAB)
    d1 = P(Call("dist", (Name("cone1"),)), ">", N(0.3))
    d2 = P(Call("dist", (Name("cone2"),)), ">", N(0.3))
    assert f == Always(Bound(0, 100), And((d1, d2)))


# ---------------------------------------------------------------- precedence and shapes


def test_and_binds_tighter_than_or_in_state_formulas():
    a, b, c = P(X, "<", N(1)), P(Y, "<", N(1)), P(X, ">", N(2))
    assert body("x < 1 | y < 1 & x > 2") == Or((a, And((b, c))))
    assert body("x < 1 & y < 1 | x > 2") == Or((And((a, b)), c))


def test_chains_flatten_but_parentheses_nest():
    a, b, c = P(X, "<", N(1)), P(Y, "<", N(1)), P(X, ">", N(2))
    assert body("x < 1 & y < 1 & x > 2") == And((a, b, c))
    assert body("(x < 1 & y < 1) & x > 2") == And((And((a, b)), c))
    assert body("x < 1 | y < 1 | x > 2") == Or((a, b, c))


def test_not_binds_tighter_than_and_and_looser_than_comparison():
    a, b = P(X, "<", N(1)), P(Y, "<", N(1))
    assert body("!x < 1 & y < 1") == And((Not(a), b))
    assert body("!(x < 1 & y < 1)") == Not(And((a, b)))
    assert body("!!x < 1") == Not(Not(a))


def test_arithmetic_precedence_and_associativity():
    two, three = N(2), N(3)
    assert lhs("x + y * 2") == BinOp("+", X, BinOp("*", Y, two))
    assert lhs("x - y - 2") == BinOp("-", BinOp("-", X, Y), two)
    assert lhs("x - (y - 2)") == BinOp("-", X, BinOp("-", Y, two))
    assert lhs("x / y / 2") == BinOp("/", BinOp("/", X, Y), two)
    assert lhs("x ^ y ^ 2") == BinOp("^", X, BinOp("^", Y, two))  # right-assoc
    assert lhs("-x ^ 2") == Neg(BinOp("^", X, two))
    assert lhs("2 ^ -x") == BinOp("^", two, Neg(X))
    assert lhs("-3") == N(-3)
    assert lhs("-(3)") == N(-3)
    assert lhs("x * -3") == BinOp("*", X, N(-3))
    assert lhs("(x + y) * 3") == BinOp("*", BinOp("+", X, Y), three)
    assert lhs("x - -3") == BinOp("-", X, N(-3))


def test_comparison_binds_looser_than_arithmetic():
    assert body("x + 1 < y * 2") == P(BinOp("+", X, N(1)), "<", BinOp("*", Y, N(2)))
    for op in ("<", "<=", ">", ">="):
        assert body(f"x {op} 1").op == op


def test_numbers():
    assert lhs("0.5") == N(0.5)
    assert lhs(".5") == N(0.5)
    assert lhs("5.") == N(5)
    assert lhs("1e-3") == N(0.001)
    assert lhs("2.5E+2") == N(250)


def test_calls_attributes_and_entities():
    t = body("abs(x - obj1.z) + min(x, y, 2) + hypot(x, y) + atan2(y, x) + sin(x) * cos(y) > 0", LAB)
    assert t.left.left.left.left.left == Call("abs", (BinOp("-", X, Attr("obj1", "z")),))
    assert t.left.left.left.left.right == Call("min", (X, Y, N(2)))
    assert body("dist(obj1) < 1", LAB).left == Call("dist", (Name("obj1"),))
    assert body("bearing(dep1) < 0.1", LAB).left == Call("bearing", (Name("dep1"),))
    assert body("dist(1 + x, -2) < 1").left == Call("dist", (BinOp("+", N(1), X), N(-2)))


def test_spec_level_and_or():
    f = formula("F[0,1] x < 1 & G[0,2] y < 1 | F[0,3] x > 2")
    assert f == SpecOr(
        (
            SpecAnd((Eventually(Bound(0, 1), P(X, "<", N(1))), Always(Bound(0, 2), P(Y, "<", N(1))))),
            Eventually(Bound(0, 3), P(X, ">", N(2))),
        )
    )
    assert formula("(F[0,1](x<1) & F[0,1](y<1)) & F[0,2](x<2)").args[0] == SpecAnd(
        (Eventually(Bound(0, 1), P(X, "<", N(1))), Eventually(Bound(0, 1), P(Y, "<", N(1))))
    )


def test_temporal_body_is_a_single_predicate_or_a_parenthesised_formula():
    f = formula("G[0,5] x < 1 & F[0,2](y < 1 | x > 3)")
    assert f.args[0] == Always(Bound(0, 5), P(X, "<", N(1)))
    assert f.args[1].body == Or((P(Y, "<", N(1)), P(X, ">", N(3))))
    assert formula("G[0,5] !(x < 1)") == Always(Bound(0, 5), Not(P(X, "<", N(1))))


def test_until_and_paper_retract_shape():
    f = formula("(x < 1) U[0,25](y < 1 & x > 0)")
    assert f == Until(Bound(0, 25), P(X, "<", N(1)), And((P(Y, "<", N(1)), P(X, ">", N(0)))))
    assert formula("x < 1 U[0,2] y < 1") == Until(Bound(0, 2), P(X, "<", N(1)), P(Y, "<", N(1)))


def test_paper_extend_shape_trigger_mixing_events_and_predicates():
    f = formula("G((alarm & x < 1) -> (F[0,10](x < 2 & y < 2) & F[10,15](y > 1)))")
    assert f.cond == And((Event("alarm"), P(X, "<", N(1))))
    assert type(f.body) is SpecAnd and [a.bound for a in f.body.args] == [Bound(0, 10), Bound(10, 15)]
    g = formula("G(!alarm | x > 1 -> G(pick -> F[0,1](x < 1)))")
    assert g.cond == Or((Not(Event("alarm")), P(X, ">", N(1))))
    assert type(g.body) is Trigger and g.body.cond == Event("pick")


def test_arrow_spellings_comments_and_unbounded():
    a = formula("G(alarm => F[0,7](x < 1))  # comment\n")
    b = formula("# lead\nG(alarm -> F[0,7](x < 1))")
    assert a == b
    g = formula("G[0,inf](x < 1)")
    assert g.bound.hi == math.inf and g.bound.unbounded
    assert formula("F[2,2](x<1)").bound == Bound(2, 2)


def test_lets_are_the_specs_own_and_resolved_lets_merge():
    spec = parse("let r = dist(3, 4)\nlet q = r * 2\nG(alarm -> F[0,7](q < 1))")
    assert spec.lets == (Let("r", Call("dist", (N(3), N(4)))), Let("q", BinOp("*", Name("r"), N(2))))
    lab = parse("let d_obj = dist(obj2)\nG[0,1](d_obj < 1 & theta_obj < 2)", LAB)
    assert [let.name for let in lab.lets] == ["d_obj"]
    merged = resolved_lets(lab, LAB)
    assert merged["d_obj"] == Call("dist", (Name("obj2"),))
    assert merged["theta_obj"] == Call("bearing", (Name("obj1"),))
    assert "d_dep2" in merged
    assert "d_obj" in vocab_lets(LAB) and vocab_lets(LAB)["d_obj"].expr == Call("dist", (Name("obj1"),))


def test_let_then_minus_needs_semicolon():
    # the grammar's one (benign) conflict: after a let, '-' continues the expression
    spec = parse("let a = x;\n-x < 1 U[0,1] y < 1")
    assert spec.lets == (Let("a", X),)
    assert spec.formula.left == P(Neg(X), "<", N(1))
    with pytest.raises(SpecError):
        parse("let a = x\n-x < 1 U[0,1] y < 1")


def test_let_before_parenthesised_formula():
    spec = parse("let a = x\n(F[0,1](a < 1) & F[0,2](y < 1)) | F[0,3](x > 1)")
    assert type(spec.formula) is SpecOr


def test_positions():
    spec = parse("let r = x\nG(alarm ->\n  F[0,7](r < 1))  & G[0,2](y > 2)")
    assert spec.lets[0].pos == Pos(1, 5)
    trig, alw = spec.formula.args
    assert trig.pos == Pos(2, 1) and trig.cond.pos == Pos(2, 3)
    ev = trig.body
    assert ev.pos == Pos(3, 3) and ev.bound.pos == Pos(3, 4)
    assert ev.body.pos == Pos(3, 10) and ev.body.right.pos == Pos(3, 14)
    assert alw.pos == Pos(3, 21) and alw.body.left.pos == Pos(3, 28)
    assert spec.source.startswith("let r")


def test_equality_ignores_positions():
    assert parse("G[0,1](x<1)") == parse("\n\n   G[0,1](  x  <  1 )")


def test_parse_expr():
    assert parse_expr("dist(obj1) + obj1.z", LAB) == BinOp("+", Call("dist", (Name("obj1"),)), Attr("obj1", "z"))
    with pytest.raises(SpecError) as e:
        parse_expr("x < 1", LAB)
    assert e.value.column == 3


# ---------------------------------------------------------------- errors: line, column, words


ERRORS = [
    # text, line, column, message fragment, expected fragment (or None)
    ("", 1, 1, "empty spec", "temporal formula"),
    ("  # only a comment\n\n", 1, 1, "empty spec", None),
    ("G[0,5] x < 1 &", 1, 15, "unexpected end", "a formula"),
    ("G[0,5 x < 1", 1, 7, "unexpected 'x'", "']'"),
    ("G[0,](x < 1)", 1, 5, "unexpected ']'", "'inf' or a number"),
    ("G[,5](x < 1)", 1, 3, "unexpected ','", "a number"),
    ("G[0,5](x 1)", 1, 10, "unexpected '1'", "a comparison (<, <=, >, >=)"),
    ("G[0,5](x <)", 1, 11, "unexpected ')'", "an expression"),
    ("G[5,3](x < 1)", 1, 3, "lower end exceeds the upper end", "<= 3"),
    ("G[-1,3](x < 1)", 1, 3, "negative", ">= 0"),
    ("G[0,1e999](x < 1)", 1, 5, "not finite", "finite"),
    ("G[0,1](x < 1e400)", 1, 12, "not finite", "finite"),
    ("G[0,1](x < inf)", 1, 12, "'inf' is only allowed as the upper end of a bound", "an expression"),
    ("G[0,1](x < nan)", 1, 12, "non-finite", None),
    ("G[0,1](foo < 1)", 1, 8, "unknown name 'foo'", "state variable"),
    ("G[0,1](\n  yy < 1)", 2, 3, "did you mean 'y'", None),
    ("G(x -> F[0,1](y < 1))", 1, 3, "'x' is a state variable, not an event", "a comparison"),
    ("G(alarm -> F[0,1](alarm < 1))", 1, 19, "event 'alarm' cannot be used inside a predicate", None),
    ("G(alarm -> F[0,1](x < 1)) & G[0,1](alarm + 1 < 2)", 1, 36, "event 'alarm'", None),
    ("F[0,1] alarm", 1, 8, "event 'alarm' cannot appear in the body of F", None),
    ("G[0,1](x < 1) & y < 2", 1, 17, "joins a temporal formula with a comparison", None),
    ("G(x < 1)", 1, 8, "trigger G(condition -> spec)", "'->'"),
    ("G[0,10](alarm -> F[0,1](x < 1))", 1, 15, "'->' belongs in a trigger", "')'"),
    ("G[0,1](foo(x) < 1)", 1, 8, "unknown function 'foo'", "a function: abs"),
    ("G[0,1](abs(x, y) < 1)", 1, 8, "abs() takes 1 argument, got 2", "1 argument"),
    ("G[0,1](hypot(x) < 1)", 1, 8, "hypot() takes 2 arguments, got 1", None),
    ("G[0,1](min(x) < 1)", 1, 8, "min() takes 2 or more arguments", None),
    ("G[0,1](dist() < 1)", 1, 8, "dist() takes 1 to 2 arguments, got 0", None),
    ("G[0,1](dist(x) < 1)", 1, 13, "dist(E) takes an entity name", "an entity name"),
    ("G[0,1](bearing(x) < 1)", 1, 8, "needs a robot heading", None),
    ("G[0,1](x == 1)", 1, 10, "no equality predicate", None),
    ("G[0,1](x = 1)", 1, 10, "unexpected '='", None),
    ("G[0,1](x @ 1)", 1, 10, "unexpected character '@'", None),
    ("G[0,1](x < 1 < 2)", 1, 14, "cannot be chained", None),
    ("x < 1", 1, 1, "a spec must be a temporal formula", None),
    ("alarm", 1, 1, "a spec must be a temporal formula", None),
    ("G[0,1](x + 1)", 1, 8, "expected a comparison after the expression 'x + 1'", "a comparison"),
    ("!G[0,1](x < 1)", 1, 1, "'!' cannot negate a temporal formula", None),
    ("G[0,1](!(F[0,1](x < 1)))", 1, 8, "'!' cannot negate a temporal formula", None),
    ("G[0,1](x < 1 U[0,1] y < 2)", 1, 8, "must be a state formula", None),
    ("G(alarm -> x < 1)", 1, 12, "body of a trigger must be a temporal formula", None),
    ("G(F[0,1](x<1) -> F[0,1](y<1))", 1, 3, "trigger condition must be a state formula", None),
    ("G[0,1]((x < 1) + 2 < 3)", 1, 9, "comparison 'x < 1' cannot be used as a number", None),
    ("G[0,1](x < 1))", 1, 14, "unexpected ')'", "the end of the spec"),
    ("let a = b\nlet b = a\nG[0,1](a < 1)", 1, 5, "refers to itself (a -> b -> a)", None),
    ("let a = a + 1\nG[0,1](a < 1)", 1, 5, "let 'a' refers to itself", None),
    ("let x = 1\nG[0,1](x < 1)", 1, 5, "would shadow a state variable", None),
    ("let a = 1\nlet a = 2\nG[0,1](a < 1)", 2, 5, "defined twice", None),
    ("let a = zz\nG[0,1](a < 1)", 1, 9, "unknown name 'zz'", None),
]


@pytest.mark.parametrize("text,line,column,msg,expected", ERRORS)
def test_errors_are_located_and_worded(text, line, column, msg, expected):
    with pytest.raises(SpecError) as info:
        parse(text, source="t.stl")
    e = info.value
    assert (e.line, e.column) == (line, column), e.format()
    assert msg in e.message, e.format()
    if expected is not None:
        assert e.expected is not None and expected in e.expected, e.format()
    assert e.source == "t.stl"
    lines = text.split("\n")
    assert e.source_line == lines[line - 1]
    assert e.format().startswith(f"t.stl:{line}:{column}: ")
    assert e.to_dict()["line"] == line


LAB_ERRORS = [
    ("G[0,1](obj1.w < 1)", 1, 8, "entity 'obj1' has no attribute 'w' (it has x, y, z)"),
    ("G[0,1](obj3.z < 1)", 1, 8, "unknown entity 'obj3'"),
    ("G(d_obj < 1 -> F[0,1](obj1 < 1))", 1, 23, "'obj1' is an entity, not a number"),
    ("G(theta -> F[0,1](x < 1))", 1, 3, "'theta' is a state variable"),
    ("G(d_obj -> F[0,1](x < 1))", 1, 3, "'d_obj' is a let name"),
    ("G(obj1 -> F[0,1](x < 1))", 1, 3, "'obj1' is an entity"),
    ("G[0,1](d_ob < 1)", 1, 8, "did you mean 'd_obj'"),
    ("G[0,1](pick < 1)", 1, 8, "event 'pick'"),  # declared by the vocabulary
    ("G[0,1](dist(obj1, obj2) < 1)", 1, 13, "is an entity, not a number"),
    ("G[0,1](bearing(3) < 1)", 1, 16, "bearing(E) takes an entity name"),
    ("let dep1 = 1\nG[0,1](x < 1)", 1, 5, "would shadow an entity"),
]


@pytest.mark.parametrize("text,line,column,msg", LAB_ERRORS)
def test_vocabulary_errors(text, line, column, msg):
    with pytest.raises(SpecError) as info:
        parse(text, LAB)
    assert (info.value.line, info.value.column) == (line, column), info.value.format()
    assert msg in info.value.message


def test_spec_lets_may_override_vocab_lets_and_use_them():
    spec = parse("let theta_obj = bearing(obj2) + d_obj\nG[0,1](theta_obj < 1)", LAB)
    assert spec.lets[0].name == "theta_obj"


def test_error_caret_points_at_column():
    with pytest.raises(SpecError) as info:
        parse("G(alarm -> F[0,7](dist(3,4) 1))")
    text = info.value.format()
    src, caret = text.split("\n")[1:3]
    assert caret.index("^") - 4 == src.index("1))") - 4


def test_bad_vocabulary_lets_are_reported():
    bad = Vocabulary(state=("x", "y"), lets=(("r", "dist(nowhere)"),))
    with pytest.raises(SpecError) as info:
        parse("G[0,1](x < 1)", bad)
    assert "vocabulary let r" in info.value.source
    cyc = Vocabulary(state=("x", "y"), lets=(("a", "b + 1"), ("b", "a")))
    with pytest.raises(SpecError, match="refers to itself"):
        parse("G[0,1](x < 1)", cyc)


# ---------------------------------------------------------------- limits and robustness


def test_text_over_64_kib_is_refused():
    big = "G[0,1](x < 1)" + " " * (64 * 1024)
    with pytest.raises(SpecError, match="64 KiB"):
        parse(big)
    multibyte = "G[0,1](x < 1) #" + "é" * 33000  # > 64 KiB in UTF-8, fewer characters
    with pytest.raises(SpecError, match="64 KiB"):
        parse(multibyte)


def test_bracket_nesting_over_64_refused_before_lark():
    ok = "G[0,1](" + "(" * 60 + "x < 1" + ")" * 60 + ")"
    assert parse(ok).formula.body == P(X, "<", N(1))
    deep = "G[0,1](" + "(" * 64 + "x < 1" + ")" * 64 + ")"
    with pytest.raises(SpecError, match="deeper than 64") as info:
        parse(deep)
    assert info.value.column == 7 + 64
    with pytest.raises(SpecError, match="deeper than 64"):
        parse("(" * 20000)


@pytest.mark.parametrize(
    "text",
    [
        "G[0,1](" + "!" * 5000 + "(x < 1))",
        "G[0,1](" + "x + " * 10000 + "x < 1)",
        "G[0,1](" + "-" * 10000 + "x < 1)",
        "G[0,1](" + "x ^ " * 5000 + "x < 1)",
        "G[0,1](" + "abs(" * 70 + "x" + ")" * 70 + " < 1)",
    ],
)
def test_deep_operator_chains_give_spec_error_not_recursion(text):
    with pytest.raises(SpecError, match="deeper than 64"):
        parse(text)


def test_non_string_input():
    with pytest.raises(SpecError):
        parse(None)  # type: ignore[arg-type]
    with pytest.raises(SpecError):
        parse(b"G[0,1](x<1)")  # type: ignore[arg-type]


_ALPHABET = st.sampled_from(
    list("GFU()[]<>=!&|-+*/^.,;#\n 0123456789xyz_") + ["inf", "let ", "->", "=>", "dist", "abs", "alarm", "é", "\0"]
)


@settings(max_examples=400, deadline=None)
@given(st.lists(_ALPHABET, max_size=40).map("".join))
def test_fuzz_only_spec_errors_escape(text):
    try:
        spec = parse(text)
    except SpecError as e:
        assert e.message
        if e.line is not None:
            assert e.line >= 1 and e.column >= 1
        return
    assert parse(format_spec(spec)) == spec


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=60))
def test_fuzz_arbitrary_unicode(text):
    """Any text is a spec that prints back to itself or a located SpecError."""
    try:
        spec = parse(text, LAB)
    except SpecError as e:
        assert e.message.strip()
        assert e.line is not None and 1 <= e.line <= text.count("\n") + 1 and e.column >= 1, (e.line, text)
        return
    assert parse(format_spec(spec), LAB) == spec


# ---------------------------------------------------------------- the fast driver is lark, faster


def _lark_parse(text):
    return _PARSER.parse(text, start="start")


@pytest.mark.parametrize("name", ["alarm.stl", "alarm_new.stl", "collect.stl", "collect_dep2.stl", "avoid.stl"])
def test_fast_driver_matches_lark(name):
    text = (SPECS / name).read_text()
    fast = _FAST.parse(text, "start")
    assert fast is not None
    assert fast == _lark_parse(text)
    lets, f = fast
    assert [n.pos for n in _walk(f)] == [n.pos for n in _walk(_lark_parse(text)[1])]


def _corpus() -> list[tuple[str, str]]:
    """Every spec text the project ships: the spec files, the scenarios' specs, the scripts' modifications."""
    import tomllib

    static = SPECS.parent
    out = [(p.name, p.read_text()) for p in sorted(SPECS.glob("*.stl"))]
    for p in sorted((static / "scenarios").glob("*.toml")) + sorted((static / "scripts").glob("*.toml")):
        def walk(v, where):
            if isinstance(v, dict):
                for k, x in v.items():
                    if k in ("spec", "modify") and isinstance(x, str):
                        out.append((f"{where}.{k}", x))
                    else:
                        walk(x, f"{where}.{k}")
            elif isinstance(v, list):
                for i, x in enumerate(v):
                    walk(x, f"{where}[{i}]")
        walk(tomllib.loads(p.read_text()), p.name)
    return out


def test_fast_driver_matches_lark_on_the_whole_corpus():
    """The fast driver (core/lalr.py reads lark's internals) agrees with lark's own loop on every spec text
    the project ships (results and source positions); a text lark refuses, the driver hands back to lark."""
    corpus = _corpus()
    assert len(corpus) >= 10, [n for n, _ in corpus]  # the corpus was found (5 files, scenarios, scripts)
    parsed = 0
    for name, text in corpus:
        try:
            want = _lark_parse(text)
        except Exception as e:
            try:
                got = _FAST.parse(text, "start")
            except Exception as f:
                assert type(f) is type(e), name
            else:
                assert got is None, name
            continue
        got = _FAST.parse(text, "start")
        assert got == want, name
        assert [n.pos for n in _walk(got[1])] == [n.pos for n in _walk(want[1])], name
        parsed += 1
    assert parsed >= 8


def _walk(n):
    out = [n]
    for attr in ("args", "body", "cond", "left", "right", "arg", "bound"):
        v = getattr(n, attr, None)
        if v is None:
            continue
        for c in v if isinstance(v, tuple) else (v,):
            if hasattr(c, "pos"):
                out.extend(_walk(c))
    return out


@settings(max_examples=300, deadline=None)
@given(st.lists(_ALPHABET, max_size=30).map("".join))
def test_fast_driver_never_disagrees_with_lark(text):
    try:
        fast = _FAST.parse(text, "start")
    except Exception as e:  # the callbacks raise the same located errors on both paths
        with pytest.raises(type(e)):
            _lark_parse(text)
        return
    if fast is None:
        return  # falls back to lark
    assert fast == _lark_parse(text)


def test_grammar_has_only_the_documented_conflict(caplog):
    from lark import Lark

    with caplog.at_level(logging.DEBUG, logger="lark"):
        Lark(_GRAMMAR, parser="lalr", start=["start", "expr_start"], debug=True)
    conflicts = [r.getMessage() for r in caplog.records if "conflict" in r.getMessage().lower()]
    assert conflicts and all("MINUS" in c for c in conflicts), conflicts


def test_spec_is_frozen_and_hashable():
    s = parse((SPECS / "collect.stl").read_text(), LAB)
    assert isinstance(s, Spec)
    assert hash(s) == hash(parse(format_spec(s), LAB))
    with pytest.raises(AttributeError):
        s.formula = None  # type: ignore[misc]


def test_parse_is_cached_but_errors_are_not():
    text = "G(alarm -> F[0,7](dist(3, 4) < 1))"
    assert parse(text) is parse(text)
    assert parse(text, source="a.stl") == parse(text, source="b.stl")
    for _ in range(2):
        with pytest.raises(SpecError):
            parse("G[0,1](zz < 1)")


@pytest.mark.parametrize("text, col, meant", [
    ("G(alarm → F[0,7](x < 1))", 9, "->"),
    ("Ｆ[0,1](x < 1)", 1, "F"),
    ("F[0,1](x ≤ 1)", 10, "<="),
    ("F[0,1](\u0445 < 1)", 8, "x"),  # Cyrillic ha
    ("F[0,1](x < 1) ∧ F[0,2](y < 1)", 15, "&"),
])
def test_lookalike_characters_get_a_hint(text, col, meant):
    with pytest.raises(SpecError) as ei:
        parse(text)
    assert ei.value.column == col and f"did you mean {meant!r}" in ei.value.message


# ---------------------------------------------------------------- unchanged statements are not parsed again

_COLLECT = (SPECS / "collect.stl").read_text()
_STATEMENT_EDITS = [
    _COLLECT,
    _COLLECT.replace("F[0,30]", "F[0,45]") + "\n# edited",
    _COLLECT.replace("# pick: when", "# pick (a & b | c): when"),  # brackets, & and | inside comments
    "let near = d_obj - 1\nG(pick -> F[0,30](near < 0)) & G[0,50](d_dep > 0.5) # & (\n",
    "G[0,5](x > 1)\r\n  &\tF[0,9]((x < 1) & (y > 2)) & (F[0,1](x > 0) | G[0,1](y > 0))",
    "F[0,5](x > 1) & G[0,5](x > 1) | F[0,2](y > 0)",  # a top-level | : one whole parse
]


@pytest.mark.parametrize("text", _STATEMENT_EDITS)
def test_statement_reuse_gives_the_whole_parse_with_its_positions(text):
    """The parse that reuses unchanged & operands equals lark's whole parse, node for node and position for
    position, whether the operands were parsed before (an edit of a running spec) or not."""
    vocab = LAB if "d_obj" in text else POINT_ROBOT
    lets, f = _lark_parse(text)
    for _ in range(2):  # cold, then with every operand remembered
        spec = parse(text, vocab, source=f"<edit {len(text)}>")
        assert spec.formula == f and spec.lets == tuple(lets)
        assert [(type(n), n.pos) for n in _walk(spec.formula)] == [(type(n), n.pos) for n in _walk(f)]
        assert [lt.pos for lt in spec.lets] == [lt.pos for lt in lets]
        text = text + " "  # a new text: the whole-text cache misses, the operands' cache hits


def test_an_operand_moved_to_another_line_keeps_its_own_position():
    a = parse("F[0,5](x > 1) & G[0,5](y > 0)")
    b = parse("F[0,5](x > 1)\n\n  & G[0,5](y > 0)")
    assert a == b and a.formula.args[1].pos == Pos(1, 17) and b.formula.args[1].pos == Pos(3, 5)


@pytest.mark.parametrize("bad, where", [
    ("F[0,5](x > 1) & G[0,5](y <)", (1, 27)),
    ("F[0,5](x > 1)\n& G[0,5](y > 1)\n& G[0,5](q > 1)", (3, 10)),
    ("F[0,5](x > 1) & let a = 1\nG[0,5](a > 1)", None),
    ("F[0,5](x > 1) & & G[0,5](y > 1)", None),
    ("F[0,5](x > 1) & (y > 1)", None),
])
def test_errors_after_reused_operands_are_the_whole_parse_errors(bad, where):
    """An edit that breaks one statement, the others remembered from the running spec, gets exactly the
    error (message, line, column) the spec parsed from scratch gets."""
    ok = bad.split("&")[0]
    parse(ok + "& G[0,5](y > 0)")  # the first operand is remembered
    with pytest.raises(SpecError) as reused:
        parse(bad)
    _CHUNKS.clear()
    _parse_cached.cache_clear()
    with pytest.raises(SpecError) as fresh:
        parse(bad)
    assert (reused.value.message, reused.value.line, reused.value.column) == (
        fresh.value.message, fresh.value.line, fresh.value.column)
    if where is not None:
        assert (reused.value.line, reused.value.column) == where


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(_ALPHABET, max_size=12).map("".join), min_size=2, max_size=4).map(" & ".join))
def test_statement_reuse_never_disagrees_with_the_whole_parse(text):
    try:
        whole = _run(text, "start", "<s>")
    except SpecError as e:
        with pytest.raises(SpecError) as split:
            _run_split(text, "<s>")
        assert (split.value.message, split.value.line, split.value.column) == (e.message, e.line, e.column)
        return
    lets, f = _run_split(text, "<s>")
    assert (tuple(lets), f) == (tuple(whole[0]), whole[1])
    assert [n.pos for n in _walk(f)] == [n.pos for n in _walk(whole[1])]
