"""An offline monitor for Event-based STL over a recorded run, independent of the executor's bookkeeping.

It evaluates the AST directly on the sampled trace (numpy, one array per state variable and entity
attribute): its own expression evaluator (``dist``, ``bearing`` and the arithmetic), its own window
semantics. Only parsing and ``let`` resolution come from ``core.parse``.

Semantics (the executor's, written independently): a predicate holds iff h >= 0 (h = right - left for
< and <=, left - right for > and >=). A trigger ``G(alpha -> Psi)`` arms an instance of Psi at every
rising edge of alpha (alpha true at the first sample counts); every instance is checked on its own.
With arming time t_e: ``F[a,b] phi`` is met at the first sample in [t_e+a, t_e+b] where phi holds;
``G[a,b] phi`` is violated at the first sample in the window where phi fails; ``phi1 U[a,b] phi2`` is
met at the first sample j in the window with phi2, provided phi1 held at every sample in [t_e, j), and
violated at the first earlier failure of phi1. An obligation whose window is still open at the end of
the trace is ``pending``: a pending F or U counts as not (yet) met, a pending G as holding so far.

``satisfied``: no obligation violated and no F/U pending, for a conjunction all parts, for a disjunction
any branch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core import ast as A
from core.errors import RetaskError
from core.parse import resolved_lets
from core.printer import format_formula
from core.vocabulary import Vocabulary

MET, VIOLATED, PENDING = "met", "violated", "pending"

_TOL = 1e-9


@dataclass
class Trace:
    """Samples of a run: ``t`` (N,), ``x`` (N, n_state), entity attributes, events true per sample."""

    t: np.ndarray
    x: np.ndarray
    state_names: tuple[str, ...]
    entities: dict[str, dict[str, np.ndarray]]
    events: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.t)

    @classmethod
    def from_records(cls, records: list[dict], state_names: tuple[str, ...]) -> Trace:
        """From ``/state`` log messages: t, state by name, entities as [x, y, z], events true then."""
        n = len(records)
        if n == 0:
            raise RetaskError("the trace is empty")
        t = np.fromiter((r["t"] for r in records), float, n)
        x = np.array([[r["state"][s] for s in state_names] for r in records], dtype=float)
        names = list(records[0]["entities"])
        ents = {}
        for name in names:
            arr = np.array([r["entities"][name] for r in records], dtype=float)
            ents[name] = {"x": arr[:, 0], "y": arr[:, 1], "z": arr[:, 2]}
        evnames = sorted({e for r in records for e in r.get("events", ())})
        events = {e: np.fromiter((e in r.get("events", ()) for r in records), bool, n) for e in evnames}
        return cls(t, x, tuple(state_names), ents, events)


@dataclass(frozen=True)
class Obligation:
    prop: str
    kind: str
    armed_at: float
    window: tuple[float, float]
    status: str
    met_at: float | None = None
    violated_at: float | None = None
    branch: str = ""

    @property
    def deadline(self) -> float:
        return self.window[1]

    def to_dict(self) -> dict:
        def f(v):
            return None if v is None or not math.isfinite(v) else round(float(v), 6)

        return {
            "prop": self.prop,
            "kind": self.kind,
            "armed_at": f(self.armed_at),
            "window": [f(self.window[0]), f(self.window[1])],
            "deadline": f(self.window[1]),
            "met_at": f(self.met_at),
            "violated_at": f(self.violated_at),
            "status": self.status,
            "branch": self.branch,
        }


@dataclass(frozen=True)
class MonitorResult:
    satisfied: bool
    obligations: tuple[Obligation, ...]
    branches: tuple[tuple[str, bool], ...]
    """For a top-level disjunction: (branch label, satisfied) per disjunct."""

    def to_dict(self) -> dict:
        return {
            "satisfied": self.satisfied,
            "obligations": [o.to_dict() for o in self.obligations],
            "branches": [{"branch": b, "satisfied": s} for b, s in self.branches],
        }


def _wrap(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


class _Eval:
    """Vectorised evaluation of expressions and state formulas over a trace."""

    def __init__(self, spec: A.Spec, vocab: Vocabulary, tr: Trace):
        self.vocab = vocab
        self.tr = tr
        self.lets = resolved_lets(spec, vocab)
        self.cols = {name: tr.x[:, i] for i, name in enumerate(tr.state_names)}
        px, py = vocab.position
        self.px, self.py = self.cols[px], self.cols[py]
        self.th = self.cols[vocab.heading] if vocab.heading else None
        self._let_cache: dict[str, np.ndarray] = {}
        self._pred_cache: dict[A.Pred, np.ndarray] = {}

    def expr(self, e) -> np.ndarray | float:
        if isinstance(e, A.Num):
            return float(e.value)
        if isinstance(e, A.Name):
            if e.name in self.cols:
                return self.cols[e.name]
            if e.name in self.lets:
                v = self._let_cache.get(e.name)
                if v is None:
                    v = self.expr(self.lets[e.name])
                    self._let_cache[e.name] = v
                return v
            raise RetaskError(f"monitor: unknown name {e.name!r}")
        if isinstance(e, A.Attr):
            return self._attr(e.entity, e.attr)
        if isinstance(e, A.Neg):
            return -self.expr(e.arg)
        if isinstance(e, A.BinOp):
            a, b = self.expr(e.left), self.expr(e.right)
            with np.errstate(all="ignore"):
                if e.op == "+":
                    return a + b
                if e.op == "-":
                    return a - b
                if e.op == "*":
                    return a * b
                if e.op == "/":
                    return a / b
                if e.op == "^":
                    return np.power(a, b)
            raise RetaskError(f"monitor: unknown operator {e.op!r}")
        if isinstance(e, A.Call):
            return self._call(e)
        raise RetaskError(f"monitor: cannot evaluate {type(e).__name__}")

    def _attr(self, ent: str, attr: str) -> np.ndarray:
        try:
            return self.tr.entities[ent][attr]
        except KeyError:
            raise RetaskError(f"monitor: the trace has no {ent}.{attr}") from None

    def _call(self, e: A.Call):
        f = e.func
        if f in ("dist", "bearing") and len(e.args) == 1 and isinstance(e.args[0], A.Name):
            ex, ey = self._attr(e.args[0].name, "x"), self._attr(e.args[0].name, "y")
        elif f == "dist" and len(e.args) == 2:
            ex, ey = self.expr(e.args[0]), self.expr(e.args[1])
        else:
            ex = ey = None
        if f == "dist":
            return np.hypot(ex - self.px, ey - self.py)
        if f == "bearing":
            if self.th is None:
                raise RetaskError("monitor: bearing needs a heading")
            return np.abs(_wrap(self.th - np.arctan2(ey - self.py, ex - self.px) + np.pi / 2))
        args = [self.expr(a) for a in e.args]
        with np.errstate(all="ignore"):
            if f == "abs":
                return np.abs(args[0])
            if f == "sqrt":
                return np.sqrt(args[0])
            if f == "sin":
                return np.sin(args[0])
            if f == "cos":
                return np.cos(args[0])
            if f == "atan2":
                return np.arctan2(args[0], args[1])
            if f == "hypot":
                return np.hypot(args[0], args[1])
            if f == "min":
                return np.minimum.reduce([np.broadcast_to(a, (self.tr.n,)) for a in args])
            if f == "max":
                return np.maximum.reduce([np.broadcast_to(a, (self.tr.n,)) for a in args])
        raise RetaskError(f"monitor: unknown function {f!r}")

    def pred(self, p: A.Pred) -> np.ndarray:
        v = self._pred_cache.get(p)
        if v is None:
            left, right = self.expr(p.left), self.expr(p.right)
            h = right - left if p.op in ("<", "<=") else left - right
            v = np.broadcast_to(np.asarray(h, float) >= 0.0, (self.tr.n,))
            self._pred_cache[p] = v
        return v

    def state(self, f) -> np.ndarray:
        if isinstance(f, A.Pred):
            return self.pred(f)
        if isinstance(f, A.Event):
            ev = self.tr.events.get(f.name)
            return ev if ev is not None else np.zeros(self.tr.n, bool)
        if isinstance(f, A.Not):
            return ~self.state(f.arg)
        if isinstance(f, A.And):
            out = np.ones(self.tr.n, bool)
            for a in f.args:
                out = out & self.state(a)
            return out
        if isinstance(f, A.Or):
            out = np.zeros(self.tr.n, bool)
            for a in f.args:
                out = out | self.state(a)
            return out
        raise RetaskError(f"monitor: not a state formula: {type(f).__name__}")


class _Monitor:
    def __init__(self, ev: _Eval):
        self.ev = ev
        self.t = ev.tr.t
        self.t_end = float(ev.tr.t[-1])

    def _window_idx(self, lo: float, hi: float) -> tuple[int, int]:
        a = int(np.searchsorted(self.t, lo - _TOL, side="left"))
        b = int(np.searchsorted(self.t, hi + _TOL, side="right"))
        return a, b

    def run(self, f, k: int, branch: str, out: list[Obligation]) -> bool:
        """Check ``f`` armed at sample k; append its obligations; return whether it is satisfied."""
        t_e = float(self.t[k])
        if isinstance(f, A.SpecAnd):
            oks = [self.run(a, k, branch, out) for a in f.args]
            return all(oks)
        if isinstance(f, A.SpecOr):
            oks = [self.run(a, k, f"{branch}|{i}" if branch else str(i), out) for i, a in enumerate(f.args)]
            return any(oks)
        if isinstance(f, A.Trigger):
            cond = self.ev.state(f.cond)
            ok = True
            prev = False
            for i in range(k, len(self.t)):
                c = bool(cond[i])
                if c and not prev:
                    ok = self.run(f.body, i, branch, out) and ok
                prev = c
            return ok
        lo, hi = t_e + f.bound.lo, t_e + f.bound.hi
        a, b = self._window_idx(lo, hi)
        text = format_formula(f)
        open_ = hi > self.t_end + _TOL
        if isinstance(f, A.Eventually):
            body = self.ev.state(f.body)
            hit = np.flatnonzero(body[a:b])
            if hit.size:
                st, met, vio = MET, float(self.t[a + hit[0]]), None
            elif open_:
                st, met, vio = PENDING, None, None
            else:
                st, met, vio = VIOLATED, None, hi
            out.append(Obligation(text, "F", t_e, (lo, hi), st, met, vio, branch))
            return st == MET
        if isinstance(f, A.Always):
            body = self.ev.state(f.body)
            bad = np.flatnonzero(~body[a:b])
            if bad.size:
                st, met, vio = VIOLATED, None, float(self.t[a + bad[0]])
            elif open_:
                st, met, vio = PENDING, None, None
            else:
                st, met, vio = MET, hi, None
            out.append(Obligation(text, "G", t_e, (lo, hi), st, met, vio, branch))
            return st != VIOLATED
        if isinstance(f, A.Until):
            left = self.ev.state(f.left)
            right = self.ev.state(f.right)
            hit = np.flatnonzero(right[a:b])
            j = a + int(hit[0]) if hit.size else None
            bad = np.flatnonzero(~left[k:])
            i = k + int(bad[0]) if bad.size else None
            if j is not None and (i is None or i >= j):
                st, met, vio = MET, float(self.t[j]), None
            elif i is not None and i < b:
                st, met, vio = VIOLATED, None, float(self.t[i])
            elif open_:
                st, met, vio = PENDING, None, None
            else:
                st, met, vio = VIOLATED, None, hi
            out.append(Obligation(text, "U", t_e, (lo, hi), st, met, vio, branch))
            return st == MET
        raise RetaskError(f"monitor: not a temporal formula: {type(f).__name__}")


def check(spec: A.Spec, vocab: Vocabulary, trace: Trace, t0: float = 0.0) -> MonitorResult:
    """Evaluate ``spec`` on ``trace``, armed at the first sample at or after ``t0``."""
    ev = _Eval(spec, vocab, trace)
    mon = _Monitor(ev)
    k = int(np.searchsorted(trace.t, t0 - _TOL, side="left"))
    if k >= trace.n:
        raise RetaskError(f"monitor: the trace ends before t0 = {t0:g}")
    f = spec.formula
    obls: list[Obligation] = []
    if isinstance(f, A.SpecOr):
        branches = tuple((str(i), mon.run(a, k, str(i), obls)) for i, a in enumerate(f.args))
        return MonitorResult(any(s for _, s in branches), tuple(obls), branches)
    return MonitorResult(mon.run(f, k, "", obls), tuple(obls), ())
