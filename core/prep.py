"""prepSpec: abstract an Event-based STL spec into LTL over propositions that remember h(X) and [a, b].

The mapping, on the paper's alarm example ``G(alarm -> F[0,7](dist(3,4) < 1))``:

- every temporal operator occurrence becomes a *controlled* proposition that records its kind, bound,
  state formula and place (path) in the spec: ``F[0,7](dist(3,4) < 1)`` -> ``p0`` (kind F);
  ``G[a,b] phi`` -> ``p`` (kind G, LTL ``G p``); ``phi1 U[a,b] phi2`` -> a hold proposition ``q`` (phi1)
  and a reach proposition ``r`` (phi2), LTL ``q U r``;
- a trigger ``G(alpha -> Psi)`` becomes ``G(alpha' -> Psi')`` where events keep their name (prefixed
  ``e_``) and each predicate occurrence in alpha becomes an *observed* proposition ``o<k>``
  (uncontrolled, like an event);
- spec-level ``&`` / ``|`` stay LTL ``&`` / ``|``.

So Psi_alarm abstracts to ``G(e_alarm -> F p0)``. Timing is not in the LTL: it lives in the
propositions' truth (``p0`` is true when mu holds inside the armed window [t_e + a, t_e + b]) and in
the time-varying CBFs, as in the authors' approach. A rising edge of alpha at t_e (re-)arms every
proposition under that trigger; propositions outside any trigger are armed when their spec starts.

Top-level conjuncts are translated separately (one *component* each) and run as an implicit
product; a top-level disjunction gives one automaton per disjunct run in parallel (the paper's list
B). Each conjunct's LTL is translated in a canonical form (APs renamed ``c0, c1, ...`` in order of
appearance) so structurally equal conjuncts (Psi_pick and Psi_align, or Psi_collect and
Psi_collect') share one Spot translation.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from dataclasses import dataclass, field

from core import ast as A
from core.predicates import CompiledPredicate, Scope, compile_predicate
from core.printer import format_formula

Path = A.Path


@dataclass(frozen=True)
class Literal:
    """One predicate of a clause with its sign (+1: h >= 0 wanted, -1: -h >= 0 wanted)."""

    pred: CompiledPredicate
    sign: int
    goal: float
    """How far inside the safe set the nominal controller aims (a quarter of the threshold)."""


@dataclass(frozen=True)
class StateFunction:
    """A state formula over predicates in DNF: robustness = max over clauses of min over literals."""

    formula: A.StateFormula
    clauses: tuple[tuple[Literal, ...], ...]

    def robustness(self, x, env) -> float:
        best = -float("inf")
        for clause in self.clauses:
            r = min(lit.sign * lit.pred.value(x, env) for lit in clause)
            if r > best:
                best = r
        return best

    def best(self, x, env) -> tuple[float, tuple[Literal, ...]]:
        """Robustness and the clause that attains it (the one the barriers enforce), in one pass."""
        best, arg = -float("inf"), self.clauses[0]
        for clause in self.clauses:
            r = min(lit.sign * lit.pred.value(x, env) for lit in clause)
            if r > best:
                best, arg = r, clause
        return best, arg


@dataclass(frozen=True)
class Proposition:
    """A controlled proposition abstracting one temporal operator (or one side of an Until)."""

    name: str
    kind: str  # 'F' | 'G' | 'U-hold' | 'U-reach'
    bound: A.Bound
    function: StateFunction
    trigger: str | None
    path: Path
    text: str
    partner: str | None = None


@dataclass(frozen=True)
class Observation:
    """An observed (uncontrolled) proposition: one predicate occurrence inside a trigger."""

    name: str
    function: StateFunction
    text: str
    trigger: str
    path: Path

    @property
    def band(self) -> float:
        """Hysteresis band of this observation (half the nominal goal of its predicate)."""
        return 0.5 * min(lit.goal for clause in self.function.clauses for lit in clause)


@dataclass(frozen=True)
class TriggerDef:
    name: str
    cond: A.StateFormula
    path: Path
    text: str
    events: tuple[str, ...]
    observations: tuple[str, ...]
    """Observation names in the order of the predicates of ``cond`` (pre-order)."""


@dataclass(frozen=True)
class ConjunctLTL:
    """One top-level conjunct: its LTL over real AP names and its canonical form for the cache."""

    ltl: str
    canonical: str
    names: tuple[str, ...]
    """names[i] is the real AP behind canonical AP ``c<i>``."""
    path: Path


@dataclass(frozen=True)
class Prepared:
    """prepSpec's output for one spec formula: propositions, observations, triggers, and per disjunct
    the conjunct LTLs (the paper's list B before translation)."""

    formula: A.Spec_
    props: tuple[Proposition, ...]
    observations: tuple[Observation, ...]
    triggers: tuple[TriggerDef, ...]
    disjuncts: tuple[tuple[ConjunctLTL, ...], ...]
    events: tuple[str, ...]
    ltl: str


@dataclass
class NameAllocator:
    """Hands out AP names unique over a whole run, so modifications never collide with old names."""

    counter: itertools.count = field(default_factory=itertools.count)

    def prop(self) -> str:
        return f"p{next(self.counter)}"

    def obs(self) -> str:
        return f"o{next(self.counter)}"

    def trig(self) -> str:
        return f"t{next(self.counter)}"


def event_ap(name: str) -> str:
    return "e_" + name


def _goal(pred: A.Pred) -> float:
    """How deep the nominal controller aims: a quarter of the threshold inside (``d_obj < 1``: 0.75); half
    of it is the hysteresis band of observed trigger predicates (core.runtime)."""
    const = None
    if isinstance(pred.right, A.Num):
        const = pred.right.value
    elif isinstance(pred.left, A.Num):
        const = pred.left.value
    scale = abs(const) if const is not None else 1.0
    return min(max(0.25 * scale, 1e-3), 0.5)


def state_function(phi: A.StateFormula, scope: Scope, cache: dict | None = None) -> StateFunction:
    """Compile a predicate-only state formula to DNF over compiled predicates. ``cache``: predicates already
    compiled under the same ``scope`` (shared by the functions of one modification: the same predicate in
    a trigger condition and in a body is compiled once)."""

    def dnf(f: A.StateFormula, neg: bool) -> list[list[tuple[A.Pred, int]]]:
        if isinstance(f, A.Pred):
            return [[(f, -1 if neg else 1)]]
        if isinstance(f, A.Not):
            return dnf(f.arg, not neg)
        if isinstance(f, (A.And, A.Or)):
            conj = isinstance(f, A.And) != neg
            parts = [dnf(a, neg) for a in f.args]
            if not conj:
                return [c for p in parts for c in p]
            out: list[list[tuple[A.Pred, int]]] = [[]]
            for p in parts:
                out = [c1 + c2 for c1 in out for c2 in p]
                if len(out) > 64:
                    raise ValueError("state formula too large for DNF")
            return out
        raise TypeError(f"events are not allowed in this formula: {f!r}")

    if cache is None:
        cache = {}
    clauses = []
    for clause in dnf(phi, False):
        lits = []
        for pred, sign in clause:
            if pred not in cache:
                cache[pred] = compile_predicate(pred, scope)
            lits.append(Literal(cache[pred], sign, _goal(pred)))
        clauses.append(tuple(lits))
    return StateFunction(phi, tuple(clauses))


def _ltl_state(f: A.StateFormula, obs_names: Iterator[str]) -> str:
    """A trigger condition as LTL: events keep their name, each predicate occurrence takes the next
    observed proposition (in ``A.predicates`` order)."""
    if isinstance(f, A.Event):
        return event_ap(f.name)
    if isinstance(f, A.Pred):
        return next(obs_names)
    if isinstance(f, A.Not):
        return "!(" + _ltl_state(f.arg, obs_names) + ")"
    op = " & " if isinstance(f, A.And) else " | "
    return "(" + op.join(_ltl_state(a, obs_names) for a in f.args) + ")"


_AP_RE = re.compile(r"\b(?:e_[A-Za-z0-9_]+|[po]\d+)\b")


def canonicalise(ltl: str) -> tuple[str, tuple[str, ...]]:
    """Rename APs to c0, c1, ... in order of first appearance (for the translation cache)."""
    names: dict[str, str] = {}

    def sub(m: re.Match) -> str:
        n = m.group(0)
        if n not in names:
            names[n] = f"c{len(names)}"
        return names[n]

    canon = _AP_RE.sub(sub, ltl)
    return canon, tuple(names)


class _Abstraction:
    """prepSpec's walk over the temporal skeleton: each F/G/U becomes propositions, each trigger an LTL
    condition over events and observed predicates; what it makes is collected on the way."""

    def __init__(self, scope: Scope, alloc: NameAllocator):
        self.scope, self.alloc = scope, alloc
        self.props: list[Proposition] = []
        self.observations: list[Observation] = []
        self.triggers: list[TriggerDef] = []
        self.events: set[str] = set()

    def ltl(self, node: A.Spec_, path: Path, trig: str | None) -> str:
        """The LTL of ``node`` (at ``path``, inside trigger ``trig`` or None) over the propositions it adds."""
        t = type(node)
        if t is A.Eventually or t is A.Always:
            kind = "F" if t is A.Eventually else "G"
            p = Proposition(self.alloc.prop(), kind, node.bound, state_function(node.body, self.scope), trig,
                            path, format_formula(node))
            self.props.append(p)
            return f"{kind} {p.name}"
        if t is A.Until:
            return self.until(node, path, trig)
        if t is A.Trigger:
            return self.trigger(node, path)
        if t is A.SpecAnd or t is A.SpecOr:
            op = " & " if t is A.SpecAnd else " | "
            return "(" + op.join(self.ltl(a, path + (i,), trig) for i, a in enumerate(node.args)) + ")"
        raise TypeError(f"not a temporal spec node: {node!r}")

    def until(self, node: A.Until, path: Path, trig: str | None) -> str:
        text = format_formula(node)
        qn, rn = self.alloc.prop(), self.alloc.prop()
        q = Proposition(qn, "U-hold", node.bound, state_function(node.left, self.scope), trig, path, text, rn)
        r = Proposition(rn, "U-reach", node.bound, state_function(node.right, self.scope), trig, path, text, qn)
        self.props.extend((q, r))
        return f"({qn} U {rn})"

    def trigger(self, node: A.Trigger, path: Path) -> str:
        tname = self.alloc.trig()
        preds = A.predicates(node.cond)
        obs_names = [self.alloc.obs() for _ in preds]
        evs = A.events(node.cond)
        cond_ltl = _ltl_state(node.cond, iter(obs_names))
        self.events.update(evs)
        for name, pred in zip(obs_names, preds, strict=True):
            self.observations.append(
                Observation(name, state_function(pred, self.scope), format_formula(pred), tname, path))
        self.triggers.append(TriggerDef(tname, node.cond, path, format_formula(node.cond), tuple(sorted(evs)),
                                        tuple(obs_names)))
        body = self.ltl(node.body, path + (0,), tname)
        return f"G({cond_ltl} -> ({body}))"

    def conjuncts(self, node: A.Spec_, path: Path) -> tuple[ConjunctLTL, ...]:
        """One ConjunctLTL per top-level operand of ``node``'s conjunction (``node`` itself if it is none)."""
        split = type(node) is A.SpecAnd
        parts = node.args if split else (node,)
        paths = [path + (i,) for i in range(len(parts))] if split else [path]
        out = []
        for part, p in zip(parts, paths, strict=True):
            ltl = self.ltl(part, p, None)
            canon, names = canonicalise(ltl)
            out.append(ConjunctLTL(ltl, canon, names, p))
        return tuple(out)


def prep_spec(formula: A.Spec_, scope: Scope, alloc: NameAllocator, base_path: Path = (),
              split_or: bool = True) -> Prepared:
    """The paper's prepSpec: abstraction + per-conjunct LTL (translation happens in core.automata).

    ``split_or``: a top-level disjunction becomes several automata run in parallel (the paper's list B);
    without it (a spec added by conjunction) it stays one automaton.
    """
    ab = _Abstraction(scope, alloc)
    if type(formula) is A.SpecOr and split_or:
        disjuncts = tuple(ab.conjuncts(a, base_path + (i,)) for i, a in enumerate(formula.args))
    else:
        disjuncts = (ab.conjuncts(formula, base_path),)
    ltl = " | ".join(
        "(" + " & ".join("(" + c.ltl + ")" for c in d) + ")" for d in disjuncts
    )
    return Prepared(formula, tuple(ab.props), tuple(ab.observations), tuple(ab.triggers), disjuncts,
                    tuple(sorted(ab.events)), ltl)


# ---------------------------------------------------------------- paths into the AST (kept here for callers)

node_at = A.node_at
replace_at = A.replace_at
with_bound = A.with_bound
