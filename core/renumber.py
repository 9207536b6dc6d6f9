"""A statement edited only in its numbers, built from its running parse instead of parsed again.

The operator's commonest edit is one number: a bound (the paper's Psi_{[a,b]->[a',b']}) or a threshold.
``renumber(old_text, old, new_text)`` compares the two texts of one top-level statement with their
numbers cut out (``re.split``, in C); when everything else is the same and each changed number keeps its
length (so every node keeps its line and column), the new statement is the old one with those numbers
replaced: only the nodes on the paths to them are new, everything else is the running statement's own.
It returns None whenever that is not certain (a comment inside, another count of numbers, a number whose
length changes, a number the tree does not hold where the text has it, a lower bound over its upper one,
a non-finite number, a ``-0`` bound made non-zero), and the caller parses the text: every error stays the
parser's. The result equals what parsing ``new_text`` at the same place gives (tests/test_renumber.py).
It imports only core.ast.
"""

from __future__ import annotations

import math
import re

from core import ast as A

_NUMBER = re.compile(r"(?<![A-Za-z0-9_.])((?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)")
"""The grammar's NUMBER where a token starts (a digit inside a name, ``obj1``, is part of the name)."""

Root = tuple  # (lets, formula): one statement's parse as core.parse keeps it
Slot = tuple  # (path of (field, index or None) steps from the root, kind: 'num' | 'lo' | 'hi')

_SLOTS: dict[int, tuple[Root, list[Slot]]] = {}
_SLOTS_MAX = 512


def _walk(n, path: tuple, out: list) -> None:
    """The number-holding places below ``n`` in text order (a U's bound lies between its operands)."""
    t = type(n)
    if t is A.Num:
        out.append((path, "num"))
    elif t is A.Eventually or t is A.Always:
        _bound(n.bound, path, out)
        _walk(n.body, path + (("body", None),), out)
    elif t is A.Until:
        _walk(n.left, path + (("left", None),), out)
        _bound(n.bound, path, out)
        _walk(n.right, path + (("right", None),), out)
    elif t is A.BinOp or t is A.Pred:
        _walk(n.left, path + (("left", None),), out)
        _walk(n.right, path + (("right", None),), out)
    elif t is A.Neg or t is A.Not:
        _walk(n.arg, path + (("arg", None),), out)
    elif t is A.Trigger:
        _walk(n.cond, path + (("cond", None),), out)
        _walk(n.body, path + (("body", None),), out)
    elif t in (A.Call, A.And, A.Or, A.SpecAnd, A.SpecOr):
        for i, a in enumerate(n.args):
            _walk(a, path + (("args", i),), out)


def _bound(b: A.Bound, path: tuple, out: list) -> None:
    out.append((path, "lo"))
    if not math.isinf(b.hi):  # an infinite end is the word inf, not a number
        out.append((path, "hi"))


def slots(root: Root) -> list[Slot]:
    """``root``'s number slots, remembered per statement (by identity, the statement kept)."""
    hit = _SLOTS.get(id(root[1]))
    if hit is not None and hit[0] is root:
        return hit[1]
    out: list = []
    for i, let in enumerate(root[0]):
        _walk(let.expr, (("lets", i), ("expr", None)), out)
    _walk(root[1], (("formula", None),), out)
    if len(_SLOTS) >= _SLOTS_MAX:
        _SLOTS.clear()
    _SLOTS[id(root[1])] = (root, out)
    return out


def _get(root: Root, path: tuple):
    node = {"lets": root[0], "formula": root[1]}[path[0][0]]
    if path[0][1] is not None:
        node = node[path[0][1]]
    for f, i in path[1:]:
        node = getattr(node, f) if i is None else getattr(node, f)[i]
    return node


def _with(node, f: str, i: int | None, child):
    """A copy of the frozen ``node`` with field ``f`` (its item ``i``) set to ``child`` (same position)."""
    new = object.__new__(type(node))
    new.__dict__.update(node.__dict__)
    if i is None:
        new.__dict__[f] = child
    else:
        items = list(getattr(node, f))
        items[i] = child
        new.__dict__[f] = tuple(items)
    return new


def _set(node, steps: tuple, leaf):
    """``node`` with the node at ``steps`` below it replaced by ``leaf(old node)``."""
    if not steps:
        return leaf(node)
    f, i = steps[0]
    child = getattr(node, f) if i is None else getattr(node, f)[i]
    return _with(node, f, i, _set(child, steps[1:], leaf))


def renumber(old_text: str, old: Root, new_text: str) -> Root | None:
    """The parse of ``new_text`` (one statement, at the place ``old_text`` was parsed) from ``old``, its
    parse, when the two texts differ only in numbers of the same lengths; None when that is not certain."""
    if "#" in new_text or "#" in old_text or len(old_text) != len(new_text):
        return None
    a, b = _NUMBER.split(old_text), _NUMBER.split(new_text)
    if a[0::2] != b[0::2]:
        return None
    changed = [k for k in range(1, len(a), 2) if a[k] != b[k]]
    places = slots(old)
    if not changed or len(places) != len(a) // 2:
        return None
    lets, formula = old
    for k in changed:
        j = k // 2
        if len(a[k]) != len(b[k]):
            return None
        path, kind = places[j]
        try:
            was, now = float(a[k]), float(b[k])
        except ValueError:  # pragma: no cover - the pattern only matches numerals
            return None
        if not math.isfinite(now):
            return None
        node = _get((lets, formula), path)
        held = node.value if kind == "num" else (node.bound.lo if kind == "lo" else node.bound.hi)
        if abs(held) != was:
            return None
        if kind == "num":
            sign = math.copysign(1.0, held)  # the sign of a folded "-" (core.parse: -3 is Num(-3))

            def leaf(n, v=sign * now):
                return _with(n, "value", None, v)
        else:
            if kind == "lo" and a[k - 1].rstrip().endswith("-") and now != 0.0:
                return None  # "[-0, b]": a negative lower bound is the parser's error to word
            def leaf(n, kind=kind, v=now):
                return _with(n, "bound", None, _with(n.bound, kind, None, v))
        (f, i), rest = path[0], path[1:]
        if f == "lets":
            lets = lets[:i] + (_set(lets[i], rest, leaf),) + lets[i + 1:]
        else:
            formula = _set(formula, rest, leaf)
    new = (lets, formula)
    for path, kind in places:
        if kind == "lo":
            bd = _get(new, path).bound
            if bd.lo > bd.hi:
                return None  # the parser's located error
    return new
