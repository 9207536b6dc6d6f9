"""Interval bounds of predicate functions over a box of robot states: the static half of the predictor.

Why: "can ``d > 1.5`` hold anywhere inside the state limits?" needs no rollout. Evaluating h over the limit
box with interval arithmetic (over the predicate AST, lets resolved through the scope) gives [lo, hi] with
h(x) in [lo, hi] for every x in the box; hi < 0 proves the predicate can never hold. The bounds are
conservative (an operation this module is unsure of returns (-inf, inf)), so "impossible" is never claimed
wrongly; "possible" may be, which only means no warning. Entity attributes are the current values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from core import ast as A
from core.predicates import Scope

_INF = math.inf


@dataclass(frozen=True)
class Iv:
    """A closed interval [lo, hi] (lo may be -inf, hi may be inf)."""

    lo: float
    hi: float

    def __add__(self, o: Iv) -> Iv:
        return _iv(self.lo + o.lo, self.hi + o.hi)

    def __sub__(self, o: Iv) -> Iv:
        return _iv(self.lo - o.hi, self.hi - o.lo)

    def __neg__(self) -> Iv:
        return Iv(-self.hi, -self.lo)

    def __mul__(self, o: Iv) -> Iv:
        ps = [a * b for a in (self.lo, self.hi) for b in (o.lo, o.hi)]
        if any(math.isnan(p) for p in ps):  # 0 * inf: give up, conservatively
            return FULL
        return Iv(min(ps), max(ps))


FULL = Iv(-_INF, _INF)
PI = Iv(0.0, math.pi)


def _iv(lo: float, hi: float) -> Iv:
    if math.isnan(lo) or math.isnan(hi):
        return FULL
    return Iv(lo, hi)


def _div(a: Iv, b: Iv) -> Iv:
    if b.lo <= 0.0 <= b.hi:
        return FULL
    return a * Iv(1.0 / b.hi, 1.0 / b.lo)


def _sq(a: Iv) -> Iv:
    lo, hi = a.lo * a.lo, a.hi * a.hi
    if a.lo <= 0.0 <= a.hi:
        return Iv(0.0, max(lo, hi))
    return Iv(min(lo, hi), max(lo, hi))


def _pow(a: Iv, b: Iv) -> Iv:
    if b.lo != b.hi or not float(b.lo).is_integer() or abs(b.lo) > 16:
        if a.lo >= 0.0 and b.lo >= 0.0:
            return Iv(0.0, _INF)
        return FULL
    n = int(b.lo)
    if n == 0:
        return Iv(1.0, 1.0)
    if n < 0:
        return _div(Iv(1.0, 1.0), _pow(a, Iv(-n, -n)))
    try:
        if n % 2 == 0:
            s = _sq(a)
            return Iv(s.lo ** (n // 2), s.hi ** (n // 2))
        return Iv(a.lo ** n, a.hi ** n)
    except OverflowError:
        return FULL


def _abs(a: Iv) -> Iv:
    if a.lo >= 0.0:
        return a
    if a.hi <= 0.0:
        return -a
    return Iv(0.0, max(-a.lo, a.hi))


def _sqrt(a: Iv) -> Iv:
    if a.hi < 0.0:
        return FULL  # nan everywhere: such a predicate never holds, but leave that to the rollout
    return Iv(math.sqrt(max(a.lo, 0.0)), math.sqrt(a.hi) if math.isfinite(a.hi) else _INF)


def _hypot(a: Iv, b: Iv) -> Iv:
    return _sqrt(_sq(a) + _sq(b))


class Bounder:
    """Interval evaluation of expressions and predicates for one scope, box and environment."""

    def __init__(self, scope: Scope, box: Sequence[tuple[float, float]], env: Sequence[float] | None):
        self.scope = scope
        self.vocab = scope.vocab
        self.index = {n: i for i, n in enumerate(self.vocab.state)}
        self.box = [Iv(float(lo), float(hi)) for lo, hi in box]
        self.env = None if env is None else [float(v) for v in env]
        self._active: set[str] = set()
        self._lets: dict[str, Iv] = {}
        self.evals = [0]
        """Expression nodes evaluated so far, shared by every ``with_box`` copy (linear in the let DAG's size
        per box: each let is bounded once per box)."""

    def with_box(self, box: Sequence[Iv]) -> Bounder:
        b = Bounder.__new__(Bounder)
        b.__dict__.update(self.__dict__)
        b.box = list(box)
        b._active = set()
        b._lets = {}
        return b

    def pred(self, p: A.Pred) -> Iv:
        """Bounds of h (h >= 0 iff the predicate holds)."""
        left, right = self.expr(p.left), self.expr(p.right)
        return right - left if p.op in ("<", "<=") else left - right

    def expr(self, e) -> Iv:
        self.evals[0] += 1
        t = type(e)
        if t is A.Num:
            return Iv(float(e.value), float(e.value))
        if t is A.Name:
            return self.name(e.name)
        if t is A.Attr:
            return self.attr(e.entity, e.attr)
        if t is A.Neg:
            return -self.expr(e.arg)
        if t is A.BinOp:
            a, b = self.expr(e.left), self.expr(e.right)
            return {"+": lambda: a + b, "-": lambda: a - b, "*": lambda: a * b, "/": lambda: _div(a, b),
                    "^": lambda: _pow(a, b)}.get(e.op, lambda: FULL)()
        if t is A.Call:
            return self.call(e)
        return FULL

    def name(self, n: str) -> Iv:
        i = self.index.get(n)
        if i is not None:
            return self.box[i]
        hit = self._lets.get(n)
        if hit is not None:
            return hit
        let = self.scope.lets.get(n)
        if let is None or n in self._active:
            return FULL
        self._active.add(n)
        try:
            # Why memoised: a chain of lets each read twice (``let a1 = a0 + a0``) is a DAG; bounding it
            # per reference cost 2^k (k = 24 hung every Validate for minutes)
            iv = self._lets[n] = self.expr(let)
            return iv
        finally:
            self._active.discard(n)

    def attr(self, ent: str, a: str) -> Iv:
        try:
            j = self.vocab.env_index(ent, a)
        except KeyError:
            return FULL
        if self.env is None or j >= len(self.env):
            return FULL
        return Iv(self.env[j], self.env[j])

    def position(self) -> tuple[Iv, Iv]:
        px, py = self.vocab.position
        return self.name(px), self.name(py)

    def call(self, c: A.Call) -> Iv:
        fn = c.func
        if fn == "dist" and len(c.args) == 1 and type(c.args[0]) is A.Name:
            ent = c.args[0].name
            px, py = self.position()
            return _hypot(px - self.attr(ent, "x"), py - self.attr(ent, "y"))
        if fn == "dist" and len(c.args) == 2:
            px, py = self.position()
            return _hypot(px - self.expr(c.args[0]), py - self.expr(c.args[1]))
        if fn == "bearing":
            return PI
        args = [self.expr(a) for a in c.args]
        if fn == "abs" and len(args) == 1:
            return _abs(args[0])
        if fn == "sqrt" and len(args) == 1:
            return _sqrt(args[0])
        if fn in ("sin", "cos") and len(args) == 1:
            return Iv(-1.0, 1.0)
        if fn == "min" and args:
            return Iv(min(a.lo for a in args), min(a.hi for a in args))
        if fn == "max" and args:
            return Iv(max(a.lo for a in args), max(a.hi for a in args))
        if fn == "hypot" and len(args) == 2:
            return _hypot(*args)
        if fn == "atan2":
            return Iv(-math.pi, math.pi)
        return FULL


SPLITS = 48
"""Pieces a single-variable literal's range is cut into when the box is narrowed to where it can hold."""


def literal_bounds(b: Bounder, pred: A.Pred, sign: int) -> Iv:
    h = b.pred(pred)
    return h if sign > 0 else -h


def narrow(b: Bounder, pred: A.Pred, sign: int, var: int) -> Bounder | None:
    """The box with state ``var`` cut down to the hull of the pieces where the literal may hold (None: no
    piece). Why: ``beta > 3`` and ``beta < 1`` are each possible; together they are not, which shows only
    once the first has narrowed beta to [3, 12.5]."""
    iv = b.box[var]
    if not (math.isfinite(iv.lo) and math.isfinite(iv.hi)) or iv.hi <= iv.lo:
        return b
    step = (iv.hi - iv.lo) / SPLITS
    keep: list[float] = []
    for k in range(SPLITS):
        piece = Iv(iv.lo + k * step, iv.lo + (k + 1) * step if k < SPLITS - 1 else iv.hi)
        box = list(b.box)
        box[var] = piece
        if literal_bounds(b.with_box(box), pred, sign).hi >= 0.0:
            keep += [piece.lo, piece.hi]
    if not keep:
        return None
    box = list(b.box)
    box[var] = Iv(min(keep), max(keep))
    return b.with_box(box)


def clause_blocker(b: Bounder, literals: Sequence[tuple[A.Pred, int, frozenset[int]]]):
    """None if the literals (pred, sign, state deps) may hold together inside the box, else the first
    literal found that cannot hold (given the others)."""
    for _ in range(2):  # narrow by the single-variable literals, then check every literal on what is left
        for pred, sign, deps in literals:
            if len(deps) == 1:
                nb = narrow(b, pred, sign, next(iter(deps)))
                if nb is None:
                    return pred, sign
                b = nb
    for pred, sign, _deps in literals:
        if literal_bounds(b, pred, sign).hi < 0.0:
            return pred, sign
    return None


MAX_CELLS = 400
"""Boxes ``may_hold`` examines at most (each costs one bound per literal); past it the answer is "may"."""
MIN_WIDTH = 0.02
"""Narrowest cell (in the state's units) ``may_hold`` splits: below it a cell that is not refuted counts."""


def may_hold(b: Bounder, literals: Sequence[tuple[A.Pred, int, frozenset[int]]], max_cells: int = MAX_CELLS) -> bool:
    """False only when the literals provably cannot hold together anywhere inside the box: ``clause_blocker``
    on the whole box, then on halves of it (the widest finite state the literals read is split), depth
    first, within ``max_cells``. Why the split: ``dist(6.5, 5) > 1.5`` and ``dist(6.5, 5) < 1`` each hold
    somewhere and, over the whole arena, interval bounds of two planar distances overlap; on cells a
    quarter metre wide no cell admits both (a keep-out around the goal of an added F)."""
    deps = sorted({i for _p, _s, d in literals for i in d})
    todo = [b]
    cells = 0
    while todo:
        cb = todo.pop()
        cells += 1
        if clause_blocker(cb, literals) is not None:
            continue
        if cells >= max_cells:
            return True  # out of budget: conservatively possible
        wide = [(cb.box[i].hi - cb.box[i].lo, i) for i in deps
                if math.isfinite(cb.box[i].lo) and math.isfinite(cb.box[i].hi)]
        width, i = max(wide, default=(0.0, -1))
        if width <= MIN_WIDTH:
            return True
        iv, mid = cb.box[i], 0.5 * (cb.box[i].lo + cb.box[i].hi)
        for half in (Iv(mid, iv.hi), Iv(iv.lo, mid)):
            box = list(cb.box)
            box[i] = half
            todo.append(cb.with_box(box))
    return False
