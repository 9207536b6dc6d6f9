"""AST -> Event-based STL text that parses back to an equal AST.

Why precedence-driven: one ladder  | < & < U/G/F < ! < comparison < + - < * / < unary - < ^  (the
grammar's) decides where parentheses are needed, so output is minimal but exact; nested operators of
the same kind keep their parentheses because the AST distinguishes (a & b) & c from a & b & c.
By convention (the paper's) bodies of F/G/U are always parenthesised, and ``!`` of anything but an
event is written ``!(...)``. Canonical-form notes: the parser folds ``-3`` into ``Num(-3.0)``, so a
hand-built ``Neg(Num(3.0))`` prints as ``-3`` and reparses as ``Num(-3.0)``; non-finite numbers in
expressions print as ``inf``/``nan``, which the parser refuses.
"""

from __future__ import annotations

import math

from core import ast as A

__all__ = ["format_bound", "format_expr", "format_formula", "format_let", "format_number", "format_spec"]

OR, AND, TEMP, NOT, CMP, SUM, PROD, UNARY, POW, ATOM = range(1, 11)
_BIN_LEVEL = {"+": SUM, "-": SUM, "*": PROD, "/": PROD, "^": POW}
WRAP = 80
"""Top-level conjunctions/disjunctions longer than this are broken one operand per line."""


def format_number(v: float) -> str:
    """Shortest text that reparses to the same float (integers without '.0')."""
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v.is_integer() and abs(v) < 1e16:
        return str(int(v))
    return repr(v)


def format_bound(b: A.Bound) -> str:
    return f"[{format_number(b.lo)},{format_number(b.hi)}]"


def _level(n) -> int:
    t = type(n)
    if t is A.Num:
        return UNARY if n.value < 0 else ATOM
    if t is A.Name or t is A.Attr or t is A.Call or t is A.Event:
        return ATOM
    if t is A.Neg:
        return UNARY
    if t is A.BinOp:
        return _BIN_LEVEL[n.op]
    if t is A.Pred:
        return CMP
    if t is A.Not:
        return NOT
    if t is A.And or t is A.SpecAnd:
        return AND
    if t is A.Or or t is A.SpecOr:
        return OR
    return TEMP  # Always, Eventually, Until, Trigger


def _fmt(n, min_level: int) -> str:
    s = _text(n)
    return f"({s})" if _level(n) < min_level else s


def _text(n) -> str:
    t = type(n)
    if t is A.Num:
        return format_number(n.value)
    if t is A.Name or t is A.Event:
        return n.name
    if t is A.Attr:
        return f"{n.entity}.{n.attr}"
    if t is A.Call:
        return f"{n.func}({', '.join(_fmt(a, SUM) for a in n.args)})"
    if t is A.Neg:
        return "-" + _fmt(n.arg, UNARY)
    if t is A.BinOp:
        lvl = _BIN_LEVEL[n.op]
        if n.op == "^":
            return f"{_fmt(n.left, ATOM)}^{_fmt(n.right, UNARY)}"
        right_min = lvl + 1 if lvl == SUM else UNARY
        return f"{_fmt(n.left, lvl)} {n.op} {_fmt(n.right, right_min)}"
    if t is A.Pred:
        return f"{_fmt(n.left, SUM)} {n.op} {_fmt(n.right, SUM)}"
    if t is A.Not:
        a = n.arg
        if type(a) is A.Event or type(a) is A.Not:
            return "!" + _text(a)
        return f"!({_text(a)})"
    if t is A.And or t is A.SpecAnd:
        return " & ".join(_fmt(a, TEMP) for a in n.args)
    if t is A.Or or t is A.SpecOr:
        return " | ".join(_fmt(a, AND) for a in n.args)
    if t is A.Always:
        return f"G{format_bound(n.bound)}({_text(n.body)})"
    if t is A.Eventually:
        return f"F{format_bound(n.bound)}({_text(n.body)})"
    if t is A.Until:
        return f"({_text(n.left)}) U{format_bound(n.bound)} ({_text(n.right)})"
    if t is A.Trigger:
        return f"G({_text(n.cond)} -> {_text(n.body)})"
    if t is A.Bound:
        return format_bound(n)
    if t is A.Let:
        return format_let(n)
    if t is A.Spec:
        return format_spec(n)
    raise TypeError(f"not an Event-based STL node: {n!r}")


def format_expr(e) -> str:
    """An arithmetic expression."""
    return _text(e)


def format_formula(node) -> str:
    """Any node: a temporal spec (Psi), a state formula (phi/alpha), a predicate or an expression."""
    return _text(node)


def format_let(let: A.Let) -> str:
    return f"let {let.name} = {_text(let.expr)}"


def format_spec(spec: A.Spec, wrap: int | None = None) -> str:
    """Lets one per line, then the formula; a top-level &/| chain longer than ``wrap`` characters (default
    ``WRAP``; 0: always) gets one operand per line, and so does a long conjunction under a top-level | (a
    task after a disjunction still reads one conjunct a line). Only whitespace differs from the one-line
    form, so it parses to the same AST."""
    wrap = WRAP if wrap is None else wrap
    lines = [format_let(let) for let in spec.lets]
    f = spec.formula
    if type(f) is A.SpecAnd:  # the one-line and the wrapped form from one printing of each operand
        parts = [_fmt_top(a) for a in f.args]
        s = " & ".join(parts)
        if len(s) > wrap:
            s = "\n& ".join(parts)
    else:
        s = _text(f)
        if len(s) > wrap and type(f) is A.SpecOr:
            s = _wrapped(f, wrap)
    lines.append(s)
    return "\n".join(lines)


_TOP: dict[int, tuple[object, str]] = {}
_TOP_MAX = 1024


def _fmt_top(n) -> str:
    """``_fmt(n, TEMP)`` of a top-level conjunct, remembered by identity (the node is kept, so its id is not
    reused): an edit's unchanged conjuncts are the running spec's nodes (core.parse reuses them), and
    printing them again was a fifth of a timing modification."""
    hit = _TOP.get(id(n))
    if hit is not None and hit[0] is n:
        return hit[1]
    s = _fmt(n, TEMP)
    if len(_TOP) >= _TOP_MAX:
        _TOP.clear()
    _TOP[id(n)] = (n, s)
    return s


def _wrapped(f, wrap: int = WRAP) -> str:
    if type(f) is A.SpecAnd:
        return "\n& ".join(_fmt(a, TEMP) for a in f.args)
    return "\n| ".join(
        _wrapped(a, wrap) if type(a) is A.SpecAnd and len(_text(a)) > wrap else _fmt(a, AND) for a in f.args
    )
