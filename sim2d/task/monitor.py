"""An offline monitor for Event-based STL over a recorded run, independent of the executor's bookkeeping.

It evaluates the AST directly on the sampled trace (numpy, one array per state variable and entity
attribute): its own expression evaluator (``dist``, ``bearing`` and the arithmetic), its own window
semantics, its own reading of the modification history. Only parsing and ``let`` resolution come from
``core.parse``; everything it needs is in the run log (``check_records`` / ``check_file``): the initial
spec and vocabulary (``/run``), every modification with its time and resulting spec, and the ``/state``
samples (state and world at the instant the executor observed).

Semantics (the executor's, written independently): a predicate holds iff h >= 0 (h = right - left for
< and <=, left - right for > and >=). A trigger ``G(alpha -> Psi)`` arms an instance of Psi at every
rising edge of alpha (alpha true at the first sample counts; its predicates debounced, see
``_Judge._condition``), and every instance is judged on its own to the end of the trace: G(alpha -> Psi)
requires Psi at every edge, so an edge while an earlier instance is open adds an obligation and gives none
up (the earlier deadline still binds; an F met inside both windows meets both).
Window ends follow ``core.clock`` (the executor's and the predictor's rule): a sample is in [t_e+a, t_e+b]
when its time is, ends included, within ``TIME_EPS``.
With arming time t_e: ``F[a,b] phi`` is met at the first sample in [t_e+a, t_e+b] where phi holds, and
violated at the first sample past t_e+b; ``G[a,b] phi`` is violated at the first sample in the window
where phi fails, and held once past it; ``phi1 U[a,b] phi2`` is met at the first sample j in the window
with phi2, provided phi1 held at every sample in [t_e, j), and violated at the first earlier failure of
phi1. An obligation whose window is still open at the end of the trace is ``pending``: a pending F or U
counts as not (yet) met, a pending G as holding so far.

Versions (the paper's "Psi is replaced for the remainder of the execution"): the monitor aligns each
modification's spec with the running one itself (the running spec is found inside the new one, leftmost
first; what surrounds it is added by & or |; aligned F/G/U with other predicates or bounds are changes).
An addition is anchored at its modification time (its top-level obligations are armed then, its
triggers count rising edges from then). A predicate or bound change applies from its time on, sample by
sample, to obligations not yet decided (an armed one keeps its arming time); an obligation decided
before the change keeps its outcome. A trigger offered as an alternative (``|``) whose condition equals a
running trigger's with an open instance takes over that instance's arming time (otherwise the
alternative would be vacuously true). A replacing spec starts afresh at its time.

``satisfied``: no obligation violated and no F/U pending, for a conjunction all parts, for a disjunction
any branch; ``satisfied_so_far``: nothing violated (the executor's ``satisfied_so_far``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np

from core import ast as A
from core.clock import TIME_EPS, in_window, past, reached
from core.errors import RetaskError, SpecError
from core.parse import parse, resolved_lets
from core.printer import format_formula
from core.vocabulary import Vocabulary
from sim2d.task.mcap_log import iter_log

MET, VIOLATED, PENDING = "met", "violated", "pending"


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
    satisfied_so_far: bool = True
    """Nothing violated (pending F/U allowed): what the executor's ``satisfied_so_far`` claims."""

    def to_dict(self) -> dict:
        return {
            "satisfied": self.satisfied,
            "satisfied_so_far": self.satisfied_so_far,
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

    def h(self, p: A.Pred) -> np.ndarray:
        """The predicate function h over the trace (h >= 0: the predicate holds)."""
        left, right = self.expr(p.left), self.expr(p.right)
        with np.errstate(all="ignore"):
            h = right - left if p.op in ("<", "<=") else left - right
        return np.broadcast_to(np.asarray(h, float), (self.tr.n,))

    def pred(self, p: A.Pred) -> np.ndarray:
        v = self._pred_cache.get(p)
        if v is None:
            v = self.h(p) >= 0.0
            self._pred_cache[p] = v
        return v

    def state(self, f, preds=None) -> np.ndarray:
        """A state formula's truth per sample; ``preds``: an iterator of per-occurrence truth arrays that
        stand in for its predicates in pre-order (a trigger condition's debounced predicates)."""
        if isinstance(f, A.Pred):
            return self.pred(f) if preds is None else next(preds)
        if isinstance(f, A.Event):
            ev = self.tr.events.get(f.name)
            return ev if ev is not None else np.zeros(self.tr.n, bool)
        if isinstance(f, A.Not):
            return ~self.state(f.arg, preds)
        if isinstance(f, A.And):
            out = np.ones(self.tr.n, bool)
            for a in f.args:
                out = out & self.state(a, preds)
            return out
        if isinstance(f, A.Or):
            out = np.zeros(self.tr.n, bool)
            for a in f.args:
                out = out | self.state(a, preds)
            return out
        raise RetaskError(f"monitor: not a state formula: {type(f).__name__}")


# ---------------------------------------------------------------- the spec over the run's versions


@dataclass(eq=False)
class _Node:
    """One node of the spec across its versions. Leaves keep their temporal formula's versions, triggers
    their condition's, as ``[(t, node)]`` oldest first; ``born`` is when the node was added (its anchor).
    ``inherit``: for a trigger added by ``|``, the running triggers with the same condition (see
    ``_Judge._inherited``)."""

    kind: str  # 'and' | 'or' | 'trigger' | 'leaf'
    born: float
    versions: list
    children: list
    inherit: tuple = ()


def _top_triggers(n: _Node, out: list) -> list:
    """Triggers not nested in another trigger, in pre-order."""
    if n.kind == "trigger":
        out.append(n)
    elif n.kind in ("and", "or"):
        for c in n.children:
            _top_triggers(c, out)
    return out


def _build(f, t: float, op: str = "", running: tuple = ()) -> _Node:
    if isinstance(f, (A.SpecAnd, A.SpecOr)):
        kind = "and" if isinstance(f, A.SpecAnd) else "or"
        return _Node(kind, t, [], [_build(a, t, op, running) for a in f.args])
    if isinstance(f, A.Trigger):
        inh = tuple(n for n in running if n.versions[-1][1] == f.cond) if op == "|" else ()
        return _Node("trigger", t, [(t, f.cond)], [_build(f.body, t, op, ())], inh)
    if isinstance(f, (A.Eventually, A.Always, A.Until)):
        return _Node("leaf", t, [(t, f)], [])
    raise RetaskError(f"monitor: not a temporal formula: {type(f).__name__}")


def _shape(c):
    """A trigger condition with its predicates blanked: a predicate change keeps the shape."""
    if isinstance(c, A.Pred):
        return "mu"
    if isinstance(c, A.Event):
        return ("ev", c.name)
    if isinstance(c, A.Not):
        return ("not", _shape(c.arg))
    return (type(c).__name__, tuple(_shape(a) for a in c.args))


def _band(p: A.Pred) -> float:
    """Debounce band of a trigger predicate: an eighth of its threshold constant (1 if none), clipped."""
    const = p.right.value if isinstance(p.right, A.Num) else p.left.value if isinstance(p.left, A.Num) else 1.0
    return 0.5 * min(max(0.25 * abs(const), 1e-3), 0.5)


def _matches(n: _Node, f) -> bool:
    """``f`` is node ``n`` up to changed predicates and bounds."""
    if n.kind == "leaf":
        return type(f) is type(n.versions[-1][1])
    if n.kind == "trigger":
        return (isinstance(f, A.Trigger) and _shape(f.cond) == _shape(n.versions[-1][1])
                and _matches(n.children[0], f.body))
    cls = A.SpecAnd if n.kind == "and" else A.SpecOr
    return (type(f) is cls and len(f.args) == len(n.children)
            and all(_matches(c, a) for c, a in zip(n.children, f.args)))


def _update(n: _Node, f, t: float) -> None:
    """Record ``f``'s predicates and bounds as the versions from ``t`` on (after ``_matches``)."""
    if n.kind in ("leaf", "trigger"):
        cur = f if n.kind == "leaf" else f.cond
        if cur != n.versions[-1][1]:
            n.versions.append((t, cur))
        if n.kind == "trigger":
            _update(n.children[0], f.body, t)
        return
    for c, a in zip(n.children, f.args):
        _update(c, a, t)


def _locate(n: _Node, f, t: float) -> _Node | None:
    """The running spec ``n`` inside the new formula ``f``, leftmost first (the grammar puts Psi_new on the
    left of every added operand); everything around it is an addition anchored at ``t``. Mutates ``n``
    only on success."""
    if _matches(n, f):
        _update(n, f, t)
        return n
    if not isinstance(f, (A.SpecAnd, A.SpecOr)):
        return None
    kind = "and" if isinstance(f, A.SpecAnd) else "or"
    op = "&" if kind == "and" else "|"
    running = tuple(_top_triggers(n, []))
    if n.kind == kind and len(n.children) < len(f.args):  # Psi = a & b, Psi_new = a & b & c (flattened)
        pairs: dict[int, _Node] = {}
        j = 0
        for c in n.children:
            while j < len(f.args) and not _matches(c, f.args[j]):
                j += 1
            if j == len(f.args):
                break
            pairs[j] = c
            j += 1
        if len(pairs) == len(n.children):
            for j, c in pairs.items():
                _update(c, f.args[j], t)
            kids = [pairs[k] if k in pairs else _build(a, t, op, running) for k, a in enumerate(f.args)]
            return _Node(kind, n.born, [], kids)
    for j, a in enumerate(f.args):
        r = _locate(n, a, t)
        if r is not None:
            kids = [r if k == j else _build(b, t, op, running) for k, b in enumerate(f.args)]
            return _Node(kind, n.born, [], kids)
    return None


@dataclass(frozen=True)
class Version:
    """One spec of the run: the initial one (kinds ()), or the result of a modification at ``t``."""

    t: float
    spec: A.Spec
    kinds: tuple[str, ...] = ()


def _history(versions: list[Version]) -> tuple[_Node, A.Spec, float]:
    """The version tree of the last epoch (a replace restarts it), its latest spec, and the epoch start."""
    v0 = versions[0]
    root, spec, start = _build(v0.spec.formula, v0.t), v0.spec, v0.t
    for v in versions[1:]:
        if "replace" in v.kinds:
            root, spec, start = _build(v.spec.formula, v.t), v.spec, v.t
            continue
        r = _locate(root, v.spec.formula, v.t)
        if r is None:
            raise RetaskError(f"monitor: the modification at t = {v.t:g} does not contain the running spec")
        root, spec = r, v.spec
    return root, spec, start


# ---------------------------------------------------------------- judging


@dataclass(frozen=True)
class _Res:
    ok: bool
    so_far: bool
    decided: int | None
    """Sample index by which every obligation below was decided (-1: none armed); None: one is open."""
    obligations: tuple[Obligation, ...]


def _all(parts: list[_Res], any_: bool = False) -> _Res:
    comb = any if any_ else all
    dec = None if any(p.decided is None for p in parts) else max((p.decided for p in parts), default=-1)
    return _Res(comb(p.ok for p in parts), comb(p.so_far for p in parts), dec,
                tuple(o for p in parts for o in p.obligations))


class _Judge:
    """Evaluates the version tree on the trace. Times compare by ``core.clock`` as the executor's do, so a
    sample on a window's end is judged alike (and a time logged as 16.000000000000092 is the 16 s sample)."""

    def __init__(self, ev: _Eval, root: _Node, shown: Mapping | None = None):
        self.ev = ev
        self.shown = shown or {}  # a leaf with its lets inlined -> as the spec wrote it (for the text)
        self.t = ev.tr.t
        self.n = len(self.t)
        self._series_cache: dict[int, tuple] = {}
        self._memo: dict[int, _Res] = {}
        self._inst: dict[int, list] = {}
        self.labels: dict[int, str] = {}
        self._label(root, "")

    def _label(self, n: _Node, branch: str) -> None:
        self.labels[id(n)] = branch
        for i, c in enumerate(n.children):
            self._label(c, (f"{branch}|{i}" if branch else str(i)) if n.kind == "or" else branch)

    def idx(self, t: float) -> int:
        """The first sample at or after ``t`` (by core.clock's rule)."""
        return int(np.searchsorted(self.t, t - TIME_EPS, side="left"))

    def _segments(self, n: _Node):
        starts = [0] + [self.idx(tv) for tv, _ in n.versions[1:]] + [self.n]
        return [(f, tv, a, b) for (tv, f), a, b in zip(n.versions, starts, starts[1:])]

    def series(self, n: _Node) -> tuple:
        """Per sample, the version in force: (lo, hi, phi / left, right, since)."""
        s = self._series_cache.get(id(n))
        if s is not None:
            return s
        lo, hi, since = np.zeros(self.n), np.zeros(self.n), np.zeros(self.n)
        p, q = np.zeros(self.n, bool), np.zeros(self.n, bool)
        if n.kind == "trigger":
            p = self._condition(n)
        for f, tv, a, b in self._segments(n):
            if n.kind == "trigger":
                continue
            lo[a:b], hi[a:b], since[a:b] = f.bound.lo, f.bound.hi, tv
            if isinstance(f, A.Until):
                p[a:b], q[a:b] = self.ev.state(f.left)[a:b], self.ev.state(f.right)[a:b]
            else:
                p[a:b] = self.ev.state(f.body)[a:b]
        s = (lo, hi, p, q, since)
        self._series_cache[id(n)] = s
        return s

    def _condition(self, n: _Node) -> np.ndarray:
        """A trigger condition per sample, its predicates debounced: each occurrence turns true at h >= 0 and
        false only below -band (an eighth of its threshold constant, in [5e-4, 0.25]), so a robot stopped on
        the boundary does not re-arm the trigger every other step. The state carries over a predicate change."""
        segs = self._segments(n)
        per_seg = []
        for f, _tv, a, b in segs:
            per_seg.append([(self.ev.h(p)[a:b], _band(p)) for p in A.predicates(f)])
        kb = self.idx(n.born)  # the trigger's predicates start false when it is added
        occ = []
        for i in range(len(per_seg[0])):
            v = np.zeros(self.n, bool)
            prev = False
            for (_f, _tv, a, _b), col in zip(segs, per_seg):
                h, band = col[i]
                for j, hj in enumerate(h.tolist(), a):
                    if j >= kb:
                        prev = hj >= (-band if prev else 0.0)
                        v[j] = prev
            occ.append(v)
        out = np.zeros(self.n, bool)
        for f, _tv, a, b in segs:
            out[a:b] = self.ev.state(f, iter(occ))[a:b]
        return out

    def judge(self, n: _Node, arm: tuple[float, int] | None) -> _Res:
        """``arm``: (t_e, first sample) of the enclosing trigger instance (judged to the end of the trace);
        None at the top, where every node is armed when it was added."""
        if n.kind in ("and", "or"):
            return _all([self.judge(c, arm) for c in n.children], any_=n.kind == "or")
        if n.kind == "trigger":
            if arm is None:
                r = self._memo.get(id(n))
                if r is None:
                    r = self._memo[id(n)] = self._trigger(n, n.born)
                return r
            return self._trigger(n, arm[0])
        te, k = (n.born, self.idx(n.born)) if arm is None else arm
        return self._leaf(n, te, k)

    def _trigger(self, n: _Node, born: float) -> _Res:
        """Every rising edge of the condition (true at the first sample counts) arms an instance of the body,
        each judged on its own to the end of the trace (a later edge gives no earlier obligation up)."""
        kb = self.idx(born)
        cond = self.series(n)[2]
        arms = []
        inh = self._inherited(n, kb) if n.inherit else []
        prev = False
        if inh:
            arms += [(te, kb) for te in inh]
            prev = bool(cond[kb - 1]) if kb > 0 else False
        c = cond[kb:]
        rise = np.flatnonzero(c & ~np.concatenate(([prev], c[:-1]))) + kb
        arms += [(float(self.t[i]), int(i)) for i in rise]
        parts = []
        inst = []
        for te, k in arms:
            r = self.judge(n.children[0], (te, k))
            parts.append(r)
            inst.append((te, r.decided))
        self._inst[id(n)] = inst
        return _all(parts)

    def _inherited(self, n: _Node, kb: int) -> list[float]:
        """An alternative offered by ``|`` after its trigger fired would be vacuously true; it takes over the
        arming times of the instances of a running trigger with the same condition still open then."""
        tb = float(self.t[kb]) if kb < self.n else math.inf
        for c in n.inherit:
            self.judge(c, None)
            still = [te for te, d in self._inst.get(id(c), []) if te < tb and (d is None or d >= kb)]
            if still:
                return still
        return []

    def _leaf(self, n: _Node, te: float, k: int) -> _Res:
        lo, hi, p, q, since = self.series(n)
        f = n.versions[-1][1]
        t = self.t[k:]
        w0, w1 = te + lo[k:], te + hi[k:]
        over = past(t, w1)
        inside = in_window(t, w0, w1)
        if isinstance(f, A.Eventually):
            kind, good, bad = "F", inside & p[k:], np.zeros(len(t), bool)
        elif isinstance(f, A.Always):
            kind, good, bad = "G", np.zeros(len(t), bool), inside & ~p[k:]
        else:
            good = inside & q[k:]
            kind, bad = "U", reached(t, te) & ~over & ~p[k:] & ~good
        hit = np.flatnonzero(good | bad | over)
        met = vio = None
        if not hit.size:
            st, j = PENDING, None
        else:
            j = int(hit[0])
            if good[j]:
                st, met = MET, float(t[j])
            elif bad[j]:
                st, vio = VIOLATED, float(t[j])
            elif kind == "G":
                st, met = MET, float(w1[j])
            else:  # the deadline passed (a bound changed after it: decided at the change)
                st, vio = VIOLATED, float(max(w1[j], since[k + j]))
        jj = j if j is not None else (len(t) - 1 if len(t) else None)
        g = k + jj if jj is not None else min(k, self.n - 1)
        window = (float(te + lo[g]), float(te + hi[g]))
        vf = self._version_at(n, float(self.t[g]) if self.n else te)
        text = format_formula(self.shown.get(vf, vf))
        ob = Obligation(text, kind, float(te), window, st, met, vio, self.labels[id(n)])
        ok = st == MET or (kind == "G" and st == PENDING)
        return _Res(ok, st != VIOLATED, None if j is None else k + j, (ob,))

    @staticmethod
    def _version_at(n: _Node, t: float):
        f = n.versions[0][1]
        for tv, g in n.versions:
            if tv <= t:
                f = g
        return f


def _judge(root: _Node, spec: A.Spec, vocab: Vocabulary, trace: Trace, shown: Mapping | None = None) -> MonitorResult:
    j = _Judge(_Eval(spec, vocab, trace), root, shown)
    r = j.judge(root, None)
    branches: tuple = ()
    if root.kind == "or":
        branches = tuple((str(i), j.judge(c, None).ok) for i, c in enumerate(root.children))
    return MonitorResult(r.ok, r.obligations, branches, r.so_far)


def check(spec: A.Spec, vocab: Vocabulary, trace: Trace, t0: float = 0.0) -> MonitorResult:
    """Evaluate one spec on ``trace``, armed at the first sample at or after ``t0``."""
    if trace.t[-1] < t0:
        raise RetaskError(f"monitor: the trace ends before t0 = {t0:g}")
    return check_versions([Version(t0, spec)], vocab, trace)


def check_versions(versions: list[Version], vocab: Vocabulary, trace: Trace) -> MonitorResult:
    """Judge a run by its spec's versions: the initial spec, then each modification at its time."""
    if not versions:
        raise RetaskError("monitor: no spec")
    shown: dict = {}
    inlined = []
    for v in versions:
        spec, leaves = _inline(v.spec, vocab)
        shown.update(leaves)
        inlined.append(Version(v.t, spec, v.kinds))
    root, spec, _start = _history(inlined)
    return _judge(root, spec, vocab, trace, shown)


def _inline(spec: A.Spec, vocab: Vocabulary) -> tuple[A.Spec, dict]:
    """``spec`` with every let reference replaced by its definition in force in that version (and no lets),
    and each inlined F/G/U leaf -> the leaf as written. Why: a version is judged with its own definitions;
    a redefined let changes the inlined leaf, so it is a predicate change from its time like an edited
    predicate (one set of lets for every version judged earlier samples with the latest definitions)."""
    lets = resolved_lets(spec, vocab)
    memo: dict[str, A.Expr] = {}

    def sub(node):
        if type(node) is A.Name and node.name in lets:
            if node.name not in memo:
                memo[node.name] = sub(lets[node.name])
            return memo[node.name]
        if A.is_entity_call(node) or not hasattr(node, "__dataclass_fields__") or type(node) is A.Bound:
            return node
        kw = {}
        for fd in fields(node):
            v = getattr(node, fd.name)
            if isinstance(v, tuple):
                kw[fd.name] = tuple(sub(a) for a in v)
            elif hasattr(v, "__dataclass_fields__") and fd.name != "pos":
                kw[fd.name] = sub(v)
        return replace(node, **kw) if kw else node

    formula = sub(spec.formula)
    leaves = {b: a for a, b in zip(A.skeleton(spec.formula), A.skeleton(formula))
              if isinstance(a, (A.Eventually, A.Always, A.Until))}
    return A.Spec((), formula, spec.source), leaves


MONITOR_TOPICS = ("/run", "/state", "/modification")
"""What the monitor reads from a run log (everything it needs, and nothing of the executor's state)."""


def check_records(records: Iterable[tuple[str, dict]]) -> MonitorResult:
    """Judge a run from its log messages, ``(topic, message)`` in file order: the last ``/run`` (scenario
    vocabulary and initial spec), the ``/modification`` records after it (time, kinds, resulting spec) and
    the ``/state`` samples."""
    run = None
    mods: list[dict] = []
    states: list[dict] = []
    for topic, msg in records:
        if topic == "/run":
            run, mods, states = msg, [], []
        elif topic == "/modification" and msg.get("ok", True):
            mods.append(msg)
        elif topic == "/state":
            states.append(msg)
    if run is None:
        raise RetaskError("monitor: the log has no /run record (written by retask from this version on)")
    try:
        vocab = Vocabulary.from_dict(run["vocabulary"])
        spec_text = str(run["spec"])
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise RetaskError(f"monitor: malformed /run record: {e}") from None
    versions = [Version(float(run.get("t", 0.0)), parse(spec_text, vocab, source="<log /run spec>"))]
    for m in mods:
        t = float(m["t"])
        versions.append(Version(t, parse(m["spec"], vocab, source=f"<log /modification t = {t:g}>"),
                                tuple(m.get("kinds", ()))))
    return check_versions(versions, vocab, Trace.from_records(states, vocab.state))


def check_file(path: str) -> MonitorResult:
    """Judge a run from its MCAP log file (complete or truncated)."""
    return check_records((topic, msg) for topic, _ns, msg in iter_log(path) if topic in MONITOR_TOPICS)


def main(argv: list[str] | None = None) -> int:
    """``python -m sim2d.task.monitor RUN.mcap [--json]``: the verdict from the log alone (exit 0 satisfied, 1 not)."""
    ap = argparse.ArgumentParser(prog="python -m sim2d.task.monitor", description=main.__doc__)
    ap.add_argument("log")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        r = check_file(args.log)
    except (RetaskError, SpecError, OSError) as e:
        print(f"monitor: {getattr(e, 'message', None) or e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r.to_dict()))
    else:
        print(f"satisfied: {'yes' if r.satisfied else 'NO'}")
        for o in r.obligations:
            br = f" [branch {o.branch}]" if o.branch else ""
            print(f"  {o.kind} armed {o.armed_at:.2f} {o.status}  {o.prop}{br}")
    return 0 if r.satisfied else 1


if __name__ == "__main__":
    raise SystemExit(main())
