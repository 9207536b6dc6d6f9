"""Predicates mu -> numeric functions h(x, env) with analytic gradients dh/dx (forward mode).

Why closures: they run about 20 times per control step, so each AST is compiled once into a tree of
Python closures (no eval/exec, no code from user text): one value-only closure over Python floats and
one value+gradient closure. Subtrees that do not depend on the robot state carry no gradient at all,
and constants are folded. ``let`` definitions form a DAG, compiled once per predicate in dependency order:
a let used in one place is inlined, one used in several places is computed once per evaluation into a
frame slot (after the env values), so a chain ``let a_i = a_{i-1} + a_{i-1}`` costs one evaluation per
link, not 2^n (24 links took 12.4 s per control step when lets were expanded inline).
The gradient is a plain list of floats for small states and a small numpy array above ``LIST_MAX_N``
(measured; see ``bench/gradients.py``). Numeric edge cases never raise: 1/0 gives +-inf (nan for
0/0), sqrt of a negative number and sin(inf) give nan, and non-differentiable points (abs at 0,
sqrt/hypot/dist at 0, min/max ties) get a zero or one-sided gradient, never nan from the guard itself.

h = right - left for < and <=, left - right for > and >=; mu holds iff h >= 0.
``dist(E)`` = hypot(x - E.x, y - E.y) over ``vocab.position``; ``dist(px, py)`` to a point;
``bearing(E)`` = |wrap(theta - atan2(E.y - y, E.x - x) + pi/2)| with wrap to (-pi, pi], in [0, pi].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from types import MappingProxyType
from typing import Any

import numpy as np

from core.ast import Attr, BinOp, Call, Expr, Name, Neg, Num, Pred, Spec, value_nodes
from core.errors import SpecError
from core.parse import resolved_lets, vocab_lets
from core.vocabulary import Vocabulary

__all__ = [
    "CompiledExpr",
    "CompiledPredicate",
    "Scope",
    "compile_expr",
    "compile_predicate",
    "wrap_angle",
]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi
_NAN = math.nan
_INF = math.inf


def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    return _PI - ((_PI - a) % _TWO_PI)


# ---------------------------------------------------------------- scope


@dataclass(frozen=True, eq=False)
class Scope:
    """The names predicates resolve against: the vocabulary plus the let definitions in force."""

    vocab: Vocabulary
    lets: Mapping[str, Expr]

    @classmethod
    def for_spec(cls, spec: Spec, vocab: Vocabulary) -> Scope:
        """Spec lets override vocabulary lets (vocabulary lets are expression text, parsed once)."""
        return cls(vocab, MappingProxyType(resolved_lets(spec, vocab)))

    @classmethod
    def for_vocab(cls, vocab: Vocabulary) -> Scope:
        return cls(vocab, MappingProxyType({n: let.expr for n, let in vocab_lets(vocab).items()}))


# ---------------------------------------------------------------- gradient arithmetic on lists


class _Grad:
    """Dense gradient lists of length n; inputs are never mutated (unit vectors are shared)."""

    def __init__(self, n: int):
        self.n = n
        self.zero = [0.0] * n
        self.units = []
        for i in range(n):
            g = [0.0] * n
            g[i] = 1.0
            self.units.append(g)

    @staticmethod
    def scale(c: float, g: list) -> list:
        return [c * v for v in g]

    @staticmethod
    def neg(g: list) -> list:
        return [-v for v in g]

    @staticmethod
    def add(a: list, b: list) -> list:
        return [p + q for p, q in zip(a, b, strict=True)]

    @staticmethod
    def sub(a: list, b: list) -> list:
        return [p - q for p, q in zip(a, b, strict=True)]

    @staticmethod
    def axpy(ca: float, a: list, cb: float, b: list) -> list:
        return [ca * p + cb * q for p, q in zip(a, b, strict=True)]


class _NumpyGrad(_Grad):
    """The alternative kept for the measurement in ``__main__``: small numpy arrays."""

    def __init__(self, n: int):
        self.n = n
        self.zero = np.zeros(n)
        self.units = [np.eye(n)[i] for i in range(n)]

    @staticmethod
    def scale(c, g):
        return c * g

    @staticmethod
    def neg(g):
        return -g

    @staticmethod
    def add(a, b):
        return a + b

    @staticmethod
    def sub(a, b):
        return a - b

    @staticmethod
    def axpy(ca, a, cb, b):
        return ca * a + cb * b


# ---------------------------------------------------------------- compiled nodes


@dataclass
class _Node:
    f: Callable[[list, Any], float]  # value on (x list, env list)
    fg: Callable[[list, Any], tuple[float, list]] | None  # None: independent of x (zero gradient)
    deps: frozenset[int]  # state indices the value depends on
    env: bool  # reads env
    const: float | None = None  # folded constant


def _const(v: float) -> _Node:
    return _Node(lambda x, e: v, None, frozenset(), False, v)


def _safe(fn: Callable[..., float]) -> Callable[..., float]:
    """Numeric domain errors become nan/inf instead of exceptions (the control loop must not die)."""

    def g(*a: float) -> float:
        try:
            return fn(*a)
        except ValueError:
            return _NAN
        except OverflowError:
            return _INF
        except ZeroDivisionError:
            return _NAN

    return g


def _div(a: float, b: float) -> float:
    try:
        return a / b
    except ZeroDivisionError:
        if a == 0.0 or a != a:
            return _NAN
        return math.copysign(_INF, a) * math.copysign(1.0, b)


def _pow(a: float, b: float) -> float:
    try:
        return math.pow(a, b)
    except ValueError:
        return _NAN
    except OverflowError:
        return _INF


def _sqrt(a: float) -> float:
    return math.sqrt(a) if a >= 0.0 else _NAN


_sin = _safe(math.sin)
_cos = _safe(math.cos)


def _finite(d: float) -> float:
    return d if d - d == 0.0 else 0.0


def _backend(n: int) -> type[_Grad]:
    """Measured (bench/gradients.py, and Psi_collect's 17 predicates): lists win at n = 2, small
    numpy arrays at n = 6 (about 1.0 vs 1.2 us and 1.8 vs 1.6 us per value_grad)."""
    return _Grad if n <= LIST_MAX_N else _NumpyGrad


LIST_MAX_N = 4


@lru_cache(maxsize=16)
def _arith(cls: type[_Grad], n: int) -> _Grad:
    """One gradient arithmetic per (backend, n), shared by every compiled predicate: its zero and unit vectors
    are never mutated, and building them (six ``np.eye`` rows at n = 6) was a third of a compile."""
    return cls(n)


_HEAVY = {"dist": 3, "bearing": 5, "hypot": 2, "atan2": 2}
"""Operations a call runs beyond its own node (dist: two differences, their squares, a root; bearing: a
distance, an atan2 and a wrap), for ``ops``."""


class _Compiler:
    def __init__(self, scope: Scope, grad: type[_Grad] | None = None):
        self.scope = scope
        self.vocab = scope.vocab
        self.n = len(scope.vocab.state)
        self.G = _arith(grad or _backend(self.n), self.n)
        self.state = {s: i for i, s in enumerate(scope.vocab.state)}
        self.lets: dict[str, _Node] = {}  # let name -> its node (inline or a frame-slot read)
        self.prog: list[tuple[int, int, Callable, Callable | None]] = []  # (value slot, grad slot, f, fg)
        self.nslot = 0
        self.ops = 0  # compiled operations (constants folded, a let counted once): the evaluation's size

    def err(self, msg: str, node) -> SpecError:
        pos = getattr(node, "pos", None)
        return SpecError(msg, line=pos.line if pos else None, column=pos.column if pos else None, source="<predicate>")

    # -- leaves

    def expr(self, e) -> _Node:
        node = self._expr(e)
        if node.const is None and (type(e) is not Name or e.name in self.state):  # a let's nodes count once
            self.ops += 1
        return node

    def _expr(self, e) -> _Node:
        t = type(e)
        if t is Num:
            return _const(float(e.value))
        if t is Name:
            return self.name(e)
        if t is Attr:
            try:
                j = self.vocab.env_index(e.entity, e.attr)
            except KeyError:
                raise self.err(f"unknown entity attribute '{e.entity}.{e.attr}'", e) from None
            return _Node(lambda x, env: env[j], None, frozenset(), True)
        if t is Neg:
            return self.neg(self.expr(e.arg))
        if t is BinOp:
            return self.binop(e.op, self.expr(e.left), self.expr(e.right), e)
        if t is Call:
            return self.call(e)
        raise self.err(f"not an expression: {type(e).__name__}", e)

    def name(self, e: Name) -> _Node:
        i = self.state.get(e.name)
        if i is not None:
            unit = self.G.units[i]
            return _Node(lambda x, env: x[i], lambda x, env: (x[i], unit), frozenset((i,)), False)
        node = self.lets.get(e.name)
        if node is None:
            raise self.err(f"unknown name '{e.name}'", e)
        return node

    # -- lets: a DAG, each value computed once per evaluation

    def let_refs(self, e, out: list[Name]) -> list[Name]:
        """The let names ``e`` refers to (one entry per occurrence), as the compiler will resolve them."""
        state, lets = self.state, self.scope.lets
        out.extend(n for n in value_nodes(e) if type(n) is Name and n.name not in state and n.name in lets)
        return out

    def let_order(self, roots: list) -> tuple[list[str], dict[str, int]]:
        """The lets reachable from ``roots`` with dependencies first (iterative DFS: a chain of thousands of
        lets must not hit the recursion limit), and how many places of the DAG refer to each."""
        refs: dict[str, list[Name]] = {}
        uses: dict[str, int] = {}

        def refs_of(name: str) -> list[Name]:
            r = refs.get(name)
            if r is None:
                r = refs[name] = self.let_refs(self.scope.lets[name], [])
                for n in r:
                    uses[n.name] = uses.get(n.name, 0) + 1
            return r

        order: list[str] = []
        done: set[str] = set()
        active: set[str] = set()
        starts = [n for root in roots for n in self.let_refs(root, [])]
        for n in starts:
            uses[n.name] = uses.get(n.name, 0) + 1
        for n0 in starts:
            if n0.name in done:
                continue
            active.add(n0.name)
            stack = [(n0.name, iter(refs_of(n0.name)))]
            while stack:
                name, it = stack[-1]
                nxt = next(it, None)
                if nxt is None:
                    stack.pop()
                    active.discard(name)
                    done.add(name)
                    order.append(name)
                elif nxt.name in active:
                    raise self.err(f"let '{nxt.name}' refers to itself", nxt)
                elif nxt.name not in done:
                    active.add(nxt.name)
                    stack.append((nxt.name, iter(refs_of(nxt.name))))
        return order, uses

    def compile_lets(self, roots: list) -> None:
        """Compile every let ``roots`` need, once, in dependency order. A let used in one place is inlined
        there; one used in several places gets a slot in the evaluation frame (``framed``), so a chain
        ``let a_i = a_{i-1} + a_{i-1}`` costs one evaluation per link instead of 2^n."""
        order, uses = self.let_order(roots)
        k = sum(1 for n in order if uses[n] > 1)
        nslot = 0
        for name in order:
            node = self.expr(self.scope.lets[name])
            if uses[name] > 1 and node.const is None:
                vi, gi = nslot - 2 * k, nslot - k  # frame = env + k values + k gradients (negative index)
                nslot += 1
                self.prog.append((vi, gi, node.f, node.fg))
                node = _slot_read(vi, gi, node)
            self.lets[name] = node
        self.nslot = k

    def framed(self, root: _Node) -> tuple[Callable, Callable | None]:
        """``root``'s value and value+gradient closures, computing the let slots first (if any)."""
        if not self.prog:
            return root.f, root.fg
        prog = tuple(self.prog)
        pad = [0.0] * (2 * self.nslot)
        rf, rfg = root.f, root.fg

        def f(x, env):
            fr = pad.copy() if env is None else [*env, *pad]
            for vi, _gi, lf, _lfg in prog:
                fr[vi] = lf(x, fr)
            return rf(x, fr)

        if rfg is None:
            return f, None

        def fg(x, env):
            fr = pad.copy() if env is None else [*env, *pad]
            for vi, gi, lf, lfg in prog:
                if lfg is None:
                    fr[vi] = lf(x, fr)
                else:
                    fr[vi], fr[gi] = lfg(x, fr)
            return rfg(x, fr)

        return f, fg

    # -- arithmetic

    def neg(self, a: _Node) -> _Node:
        if a.const is not None:
            return _const(-a.const)
        af, ag, neg = a.f, a.fg, self.G.neg

        def fg(x, e):
            v, g = ag(x, e)
            return -v, neg(g)

        return _Node(lambda x, e: -af(x, e), fg if ag else None, a.deps, a.env)

    def binop(self, op: str, a: _Node, b: _Node, where) -> _Node:
        if a.const is not None and b.const is not None:
            return _const(_BINOPS[op](a.const, b.const))
        deps, env = a.deps | b.deps, a.env or b.env
        if op == "^":
            return self.power(a, b, deps, env)
        grad = _ARITH_GRAD.get(op)
        if grad is None:
            raise self.err(f"unknown operator '{op}'", where)
        return _Node(_arith_value(op, a, b), grad(a.f, b.f, a.fg, b.fg, self.G), deps, env)

    def power(self, a: _Node, b: _Node, deps, env) -> _Node:
        af, bf, ag, bg = a.f, b.f, a.fg, b.fg
        G = self.G
        scale, axpy = G.scale, G.axpy
        cb = b.const
        if cb == 2.0:
            f = lambda x, e: _sq(af(x, e))  # noqa: E731
            if ag:

                def fg(x, e):
                    va, ga = ag(x, e)
                    return _sq(va), scale(_finite(2.0 * va), ga)

            else:
                fg = None
            return _Node(f, fg, deps, env)
        f = lambda x, e: _pow(af(x, e), bf(x, e))  # noqa: E731

        def partials(va: float, vb: float) -> tuple[float, float, float]:
            v = _pow(va, vb)
            da = _finite(vb * _pow(va, vb - 1.0)) if vb != 0.0 else 0.0
            db = _finite(v * math.log(va)) if va > 0.0 else 0.0
            return v, da, db

        if ag and bg:

            def fg(x, e):
                va, ga = ag(x, e)
                vb, gb = bg(x, e)
                v, da, db = partials(va, vb)
                return v, axpy(da, ga, db, gb)

        elif ag:

            def fg(x, e):
                va, ga = ag(x, e)
                v, da, _ = partials(va, bf(x, e))
                return v, scale(da, ga)

        elif bg:

            def fg(x, e):
                vb, gb = bg(x, e)
                v, _, db = partials(af(x, e), vb)
                return v, scale(db, gb)

        else:
            fg = None
        return _Node(f, fg, deps, env)

    # -- calls

    def call(self, c: Call) -> _Node:
        fn = c.func
        if fn in _HEAVY:
            self.ops += _HEAVY[fn]
        if fn == "dist":
            if len(c.args) == 1:
                ent = self.entity(c.args[0], c)
                ex = self.vocab.env_index(ent, "x")
                ey = self.vocab.env_index(ent, "y")
                return self.dist_point(
                    _Node(lambda x, e: e[ex], None, frozenset(), True),
                    _Node(lambda x, e: e[ey], None, frozenset(), True),
                    c,
                )
            if len(c.args) == 2:
                return self.dist_point(self.expr(c.args[0]), self.expr(c.args[1]), c)
        elif fn == "bearing" and len(c.args) == 1:
            return self.bearing(self.entity(c.args[0], c), c)
        args = [self.expr(a) for a in c.args]
        if fn in ("abs", "sqrt", "sin", "cos") and len(args) == 1:
            return self.unary(fn, args[0])
        if fn in ("min", "max") and len(args) >= 2:
            return self.minmax(fn, args)
        if fn == "hypot" and len(args) == 2:
            return self.hypot(*args)
        if fn == "atan2" and len(args) == 2:
            return self.atan2(*args)
        raise self.err(f"cannot compile call {fn}() with {len(c.args)} argument(s)", c)

    def entity(self, a, c: Call) -> str:
        if type(a) is not Name or a.name not in self.vocab.entity_names:
            raise self.err(f"{c.func}(E) needs an entity name", c)
        return a.name

    def pos_index(self, c: Call) -> tuple[int, int]:
        px, py = self.vocab.position
        if px not in self.state or py not in self.state:
            raise self.err(f"{c.func}() needs the robot position", c)
        return self.state[px], self.state[py]

    def unary(self, fn: str, a: _Node) -> _Node:
        if a.const is not None:
            return _const({"abs": abs, "sqrt": _sqrt, "sin": _sin, "cos": _cos}[fn](a.const))
        af, ag = a.f, a.fg
        scale, neg, zero = self.G.scale, self.G.neg, self.G.zero
        fg = None
        if fn == "abs":
            f = lambda x, e: abs(af(x, e))  # noqa: E731
            if ag:

                def fg(x, e):
                    v, g = ag(x, e)
                    if v > 0.0:
                        return v, g
                    if v < 0.0:
                        return -v, neg(g)
                    return abs(v), zero

        elif fn == "sqrt":
            f = lambda x, e: _sqrt(af(x, e))  # noqa: E731
            if ag:

                def fg(x, e):
                    v, g = ag(x, e)
                    r = _sqrt(v)
                    return (r, scale(0.5 / r, g)) if r > 0.0 else (r, zero)

        elif fn == "sin":
            f = lambda x, e: _sin(af(x, e))  # noqa: E731
            if ag:

                def fg(x, e):
                    v, g = ag(x, e)
                    return _sin(v), scale(_finite(_cos(v)), g)

        else:
            f = lambda x, e: _cos(af(x, e))  # noqa: E731
            if ag:

                def fg(x, e):
                    v, g = ag(x, e)
                    return _cos(v), scale(_finite(-_sin(v)), g)

        return _Node(f, fg, a.deps, a.env)

    def minmax(self, fn: str, args: list[_Node]) -> _Node:
        fs = [a.f for a in args]
        zero = self.G.zero
        gs = [a.fg or _lift(a.f, zero) for a in args]
        deps = frozenset().union(*(a.deps for a in args))
        env = any(a.env for a in args)
        better = (lambda u, v: u < v) if fn == "min" else (lambda u, v: u > v)
        pick = min if fn == "min" else max
        if len(fs) == 2:
            f0, f1 = fs
            f = (lambda x, e: min(f0(x, e), f1(x, e))) if fn == "min" else (lambda x, e: max(f0(x, e), f1(x, e)))
        else:
            f = lambda x, e: pick([g(x, e) for g in fs])  # noqa: E731

        def fg(x, e):  # the active branch (first one on ties)
            bv, bgr = gs[0](x, e)
            for g in gs[1:]:
                v, gr = g(x, e)
                if better(v, bv):
                    bv, bgr = v, gr
            return bv, bgr

        return _Node(f, fg if deps else None, deps, env)

    def hypot(self, a: _Node, b: _Node) -> _Node:
        if a.const is not None and b.const is not None:
            return _const(math.hypot(a.const, b.const))
        af, bf = a.f, b.f
        zero, axpy, scale = self.G.zero, self.G.axpy, self.G.scale
        ag, bg = a.fg, b.fg
        f = lambda x, e: math.hypot(af(x, e), bf(x, e))  # noqa: E731
        if ag and bg:

            def fg(x, e):
                va, ga = ag(x, e)
                vb, gb = bg(x, e)
                r = math.hypot(va, vb)
                return (r, axpy(va / r, ga, vb / r, gb)) if r > 0.0 else (r, zero)

        elif ag or bg:
            one, other = (ag, bf) if ag else (bg, af)

            def fg(x, e):
                v, g = one(x, e)
                r = math.hypot(v, other(x, e))
                return (r, scale(v / r, g)) if r > 0.0 else (r, zero)

        else:
            fg = None
        return _Node(f, fg, a.deps | b.deps, a.env or b.env)

    def atan2(self, a: _Node, b: _Node) -> _Node:
        if a.const is not None and b.const is not None:
            return _const(math.atan2(a.const, b.const))
        af, bf = a.f, b.f
        G = self.G
        f = lambda x, e: math.atan2(af(x, e), bf(x, e))  # noqa: E731
        ag = a.fg or _lift(af, G.zero)
        bg = b.fg or _lift(bf, G.zero)
        axpy, zero = G.axpy, G.zero

        def fg(x, e):  # d atan2(a, b) = (b da - a db) / (a^2 + b^2)
            va, ga = ag(x, e)
            vb, gb = bg(x, e)
            r2 = va * va + vb * vb
            if not r2 > 0.0:
                return math.atan2(va, vb), zero
            return math.atan2(va, vb), axpy(vb / r2, ga, -va / r2, gb)

        deps = a.deps | b.deps
        return _Node(f, fg if deps else None, deps, a.env or b.env)

    def dist_point(self, px: _Node, py: _Node, c: Call) -> _Node:
        """Planar distance from the robot base to (px, py); specialised when the point is not the robot's."""
        ix, iy = self.pos_index(c)
        if px.deps or py.deps:  # unusual: the point moves with the robot state; use the generic path
            x_, y_ = self.name(Name(self.vocab.position[0])), self.name(Name(self.vocab.position[1]))
            return self.hypot(self.binop("-", x_, px, c), self.binop("-", y_, py, c))
        pf, qf, cp, cq = px.f, py.f, px.const, py.const
        zero = self.G.zero
        hypot = math.hypot
        if cp is not None and cq is not None:  # the value (truth, every step) is specialised; the gradient not
            f = lambda x, e: hypot(x[ix] - cp, x[iy] - cq)  # noqa: E731
        else:
            f = lambda x, e: hypot(x[ix] - pf(x, e), x[iy] - qf(x, e))  # noqa: E731

        def fg(x, e):
            dx = x[ix] - pf(x, e)
            dy = x[iy] - qf(x, e)
            r = hypot(dx, dy)
            g = zero.copy()
            if r > 0.0:
                g[ix] = dx / r
                g[iy] = dy / r
            return r, g

        return _Node(f, fg, frozenset((ix, iy)), px.env or py.env)

    def bearing(self, ent: str, c: Call) -> _Node:
        ix, iy = self.pos_index(c)
        h = self.vocab.heading
        if h is None or h not in self.state:
            raise self.err("bearing() needs a robot heading", c)
        ih = self.state[h]
        ex, ey = self.vocab.env_index(ent, "x"), self.vocab.env_index(ent, "y")
        zero = self.G.zero
        atan2 = math.atan2

        def f(x, e):
            w = _PI - ((_PI - (x[ih] - atan2(e[ey] - x[iy], e[ex] - x[ix]) + _HALF_PI)) % _TWO_PI)
            return -w if w < 0.0 else w

        def fg(x, e):
            dx = e[ex] - x[ix]
            dy = e[ey] - x[iy]
            w = _PI - ((_PI - (x[ih] - atan2(dy, dx) + _HALF_PI)) % _TWO_PI)
            s = -1.0 if w < 0.0 else 1.0
            g = zero.copy()
            r2 = dx * dx + dy * dy
            g[ih] = s
            if r2 > 0.0:  # d(phi)/d(x_r) = dy / r^2, d(phi)/d(y_r) = -dx / r^2, and w = theta - phi + ...
                g[ix] = -s * dy / r2
                g[iy] = s * dx / r2
            return w * s, g

        return _Node(f, fg, frozenset((ix, iy, ih)), True)


# ---------------------------------------------------------------- arithmetic: (value, value+gradient) closures
#
# For two operands that are not both constant. The value closure is specialised for a constant side, and
# the gradient closure for a side without gradient (it depends on the state through the other side only):
# that saves a call and a vector operation per node and evaluation. A gradient builder returns None when
# neither side depends on the state.


def _arith_value(op: str, a: _Node, b: _Node) -> Callable:
    af, bf, ca, cb = a.f, b.f, a.const, b.const
    if op == "/":
        return lambda x, e: _div(af(x, e), bf(x, e))
    if op == "+":
        if cb is not None:
            return lambda x, e: af(x, e) + cb
        return (lambda x, e: ca + bf(x, e)) if ca is not None else (lambda x, e: af(x, e) + bf(x, e))
    if op == "-":
        if cb is not None:
            return lambda x, e: af(x, e) - cb
        return (lambda x, e: ca - bf(x, e)) if ca is not None else (lambda x, e: af(x, e) - bf(x, e))
    if cb is not None:
        return lambda x, e: af(x, e) * cb
    return (lambda x, e: ca * bf(x, e)) if ca is not None else (lambda x, e: af(x, e) * bf(x, e))


def _add_grad(af, bf, ag, bg, G: _Grad) -> Callable | None:
    if ag and bg:
        add = G.add

        def fg(x, e):
            va, ga = ag(x, e)
            vb, gb = bg(x, e)
            return va + vb, add(ga, gb)

    elif ag:

        def fg(x, e):
            va, ga = ag(x, e)
            return va + bf(x, e), ga

    elif bg:

        def fg(x, e):
            vb, gb = bg(x, e)
            return af(x, e) + vb, gb

    else:
        return None
    return fg


def _sub_grad(af, bf, ag, bg, G: _Grad) -> Callable | None:
    if bg and not ag:  # c - v: d = -dv
        neg = G.neg

        def fg(x, e):
            vb, gb = bg(x, e)
            return af(x, e) - vb, neg(gb)

    elif bg:
        sub = G.sub

        def fg(x, e):
            va, ga = ag(x, e)
            vb, gb = bg(x, e)
            return va - vb, sub(ga, gb)

    elif ag:

        def fg(x, e):
            va, ga = ag(x, e)
            return va - bf(x, e), ga

    else:
        return None
    return fg


def _mul_grad(af, bf, ag, bg, G: _Grad) -> Callable | None:
    if not (ag and bg):  # u * c or c * u, the usual case (c constant): d = c du
        if not (ag or bg):
            return None
        one, other, scale = (ag, bf, G.scale) if ag else (bg, af, G.scale)

        def fg(x, e):
            vu, gu = one(x, e)
            vc = other(x, e)
            return vu * vc, scale(vc, gu)

        return fg
    axpy = G.axpy

    def fg(x, e):  # d(u v) = v du + u dv
        va, ga = ag(x, e)
        vb, gb = bg(x, e)
        return va * vb, axpy(vb, ga, va, gb)

    return fg


def _div_grad(af, bf, ag, bg, G: _Grad) -> Callable | None:
    zero = G.zero
    if ag and not bg:  # u / c, the usual case (c constant): d = du / c
        scale = G.scale

        def fg(x, e):
            va, ga = ag(x, e)
            vb = bf(x, e)
            if vb == 0.0:
                return _div(va, vb), zero
            return va / vb, scale(1.0 / vb, ga)

        return fg
    if not bg:
        return None
    ag = ag or _lift(af, zero)  # c / u and u / v: d = du / v - u dv / v^2
    axpy = G.axpy

    def fg(x, e):
        va, ga = ag(x, e)
        vb, gb = bg(x, e)
        if vb == 0.0:
            return _div(va, vb), zero
        return va / vb, axpy(1.0 / vb, ga, -va / (vb * vb), gb)

    return fg


_ARITH_GRAD = {"+": _add_grad, "-": _sub_grad, "*": _mul_grad, "/": _div_grad}


def _slot_read(vi: int, gi: int, body: _Node) -> _Node:
    """A let computed once into the frame: reading it is an index (value at ``vi``, gradient at ``gi``)."""
    fg = (lambda x, e: (e[vi], e[gi])) if body.fg else None
    return _Node(lambda x, e: e[vi], fg, body.deps, body.env)


def _sq(v: float) -> float:
    try:
        return v * v
    except OverflowError:  # pragma: no cover - float * float does not raise
        return _INF


def _lift(f, zero):
    return lambda x, e: (f(x, e), zero)


_BINOPS: dict[str, Callable[[float, float], float]] = {
    "+": lambda a, b: a + b,
    "-": lambda a, b: a - b,
    "*": lambda a, b: a * b,
    "/": _div,
    "^": _pow,
}


# ---------------------------------------------------------------- public compiled objects


def _as_list(v) -> Any:
    if v is None:
        return None
    if type(v) is list:
        return v
    try:
        return v.tolist()
    except AttributeError:
        return list(v)


@dataclass(frozen=True, eq=False)
class CompiledExpr:
    """A compiled expression. ``value``/``value_grad`` take ndarrays; ``*_lists`` take lists (faster)."""

    source: Any
    n: int
    state_deps: frozenset[int]
    uses_env: bool
    _f: Callable = field(repr=False)
    _fg: Callable | None = field(repr=False)
    ops: int = field(default=1, compare=False)
    """How many compiled operations one evaluation runs (constants folded, each let once): what the
    step-budget check of a predicate change counts (core.runtime)."""

    def value(self, x: np.ndarray, env: np.ndarray | None = None) -> float:
        return float(self._f(_as_list(x), _as_list(env) if self.uses_env else None))

    def value_grad(self, x: np.ndarray, env: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """h and dh/dx (length len(vocab.state))."""
        e = _as_list(env) if self.uses_env else None
        xl = _as_list(x)
        if self._fg is None:
            return float(self._f(xl, e)), np.zeros(self.n)
        v, g = self._fg(xl, e)
        return float(v), np.array(g, dtype=float)

    def value_lists(self, x: list, env: list | None = None) -> float:
        return self._f(x, env)

    def value_grad_lists(self, x: list, env: list | None = None) -> tuple[float, list]:
        """Like value_grad on lists; the returned list is a fresh copy."""
        if self._fg is None:
            return self._f(x, env), [0.0] * self.n
        v, g = self._fg(x, env)
        return v, (g.tolist() if type(g) is np.ndarray else list(g))


@dataclass(frozen=True, eq=False)
class CompiledPredicate(CompiledExpr):
    """h(x, env) of a predicate: mu holds iff h >= 0."""

    source: Pred


def compile_expr(expr: Expr, scope: Scope) -> CompiledExpr:
    """Compile an arithmetic expression (names resolve through ``scope``)."""
    comp = _Compiler(scope)
    comp.compile_lets([expr])
    node = comp.expr(expr)
    return CompiledExpr(expr, len(scope.vocab.state), node.deps, node.env, *comp.framed(node), ops=max(comp.ops, 1))


def compile_predicate(pred: Pred, scope: Scope, *, _grad: type[_Grad] | None = None) -> CompiledPredicate:
    """Compile ``pred`` into h with h >= 0 iff it holds; raises SpecError for names ``scope`` lacks."""
    if not isinstance(pred, Pred):
        raise SpecError(f"not a predicate: {type(pred).__name__}", source="<predicate>")
    comp = _Compiler(scope, _grad)
    comp.compile_lets([pred.left, pred.right])
    left, right = comp.expr(pred.left), comp.expr(pred.right)
    if pred.op in ("<", "<="):
        node = comp.binop("-", right, left, pred)
    elif pred.op in (">", ">="):
        node = comp.binop("-", left, right, pred)
    else:
        raise SpecError(f"unknown comparison '{pred.op}'", source="<predicate>")
    return CompiledPredicate(pred, comp.n, node.deps, node.env, *comp.framed(node), ops=comp.ops + 1)
