"""Typed, immutable AST of Event-based STL.

Why frozen dataclasses: specs are compared structurally (findMods aligns two ASTs), hashed (automaton
caches) and shared between threads (console callbacks), so nodes must never change after parsing.
Source positions are carried for error messages but excluded from equality, so that
``parse(format_spec(s)) == s`` holds. Text comes from ``core.printer`` (this module imports nothing of the
project, so a node has no ``__str__`` of its own: ``format_spec(spec)``, ``format_formula(node)``).

Three layers, as in the paper:
- expressions (numbers, names, arithmetic, calls) and predicates ``mu ::= expr < expr`` etc.;
- state formulas ``phi`` (and triggers ``alpha``) : Boolean combinations of predicates and events;
- temporal specs ``Psi`` : F/G/U with a bound, triggers ``G(alpha -> Psi)``, spec-level and/or.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Pos:
    """1-based line and column of a node's first character in the source text."""

    line: int
    column: int


def _node(cls: type) -> type:
    """A frozen dataclass of an AST node, with a last field ``pos: Pos | None = None`` (where the node
    starts in the source) that equality, hashing and repr leave out."""
    cls.__annotations__["pos"] = "Pos | None"
    cls.pos = field(default=None, compare=False, repr=False, hash=False)
    return dataclass(frozen=True)(cls)


# ---------------------------------------------------------------- expressions


@_node
class Num:
    value: float


@_node
class Name:
    """A state variable (``x``), a ``let`` name (``d_obj``) or, as a call argument, an entity (``obj1``)."""

    name: str


@_node
class Attr:
    """``entity.attr``, e.g. ``obj1.z``."""

    entity: str
    attr: str


@_node
class Neg:
    arg: Expr


@_node
class BinOp:
    op: str  # one of + - * / ^
    left: Expr
    right: Expr


@_node
class Call:
    """``abs sqrt min max hypot atan2 sin cos dist bearing``; ``dist(E)`` / ``bearing(E)`` take an entity Name."""

    func: str
    args: tuple[Expr, ...]


Expr = Num | Name | Attr | Neg | BinOp | Call


# ---------------------------------------------------------------- predicates and state formulas


@_node
class Pred:
    """``left op right`` with op in < <= > >=.

    The predicate function is h = right - left for < and <=, h = left - right for > and >=;
    mu holds iff h >= 0 (the paper's Eqn. 3; strict and non-strict comparisons share h).
    """

    left: Expr
    op: str
    right: Expr


@_node
class Event:
    """An uncontrolled environment event (Boolean proposition), e.g. ``alarm``."""

    name: str


@_node
class Not:
    arg: StateFormula


@_node
class And:
    """Conjunction of state formulas (predicates/events), n-ary and flattened."""

    args: tuple[StateFormula, ...]


@_node
class Or:
    args: tuple[StateFormula, ...]


StateFormula = Pred | Event | Not | And | Or


# ---------------------------------------------------------------- temporal specs


@_node
class Bound:
    """A timing window [lo, hi] relative to the arming time; hi may be math.inf."""

    lo: float
    hi: float

    @property
    def unbounded(self) -> bool:
        return math.isinf(self.hi)



@_node
class Eventually:
    bound: Bound
    body: StateFormula


@_node
class Always:
    bound: Bound
    body: StateFormula


@_node
class Until:
    bound: Bound
    left: StateFormula
    right: StateFormula


@_node
class Trigger:
    """``G(alpha -> Psi)``: every rising edge of alpha (re-)arms the obligations of body."""

    cond: StateFormula
    body: Spec_


@_node
class SpecAnd:
    """Spec-level conjunction, n-ary and flattened (``Psi_1 & Psi_2 & ...``)."""

    args: tuple[Spec_, ...]


@_node
class SpecOr:
    args: tuple[Spec_, ...]


Spec_ = Eventually | Always | Until | Trigger | SpecAnd | SpecOr
TEMPORAL = (Eventually, Always, Until, Trigger, SpecAnd, SpecOr)


@_node
class Let:
    name: str
    expr: Expr


# ---------------------------------------------------------------- walking the tree
#
# One way through the tree for every module: ``children`` knows each node's fields, ``walk`` visits a
# subtree in source order, and the queries below are what parse, prep, modify, the monitor and the
# console keep asking. A *path* addresses a node of the temporal skeleton only (``spec_children``):
# the i-th operand of a spec-level &/|, and 0 for a trigger's body. That is where propositions,
# triggers and suggested modifications live (core.prep, core.modify, core.prefailure).

Path = tuple[int, ...]


def children(node: Node) -> tuple[Node, ...]:
    """The direct sub-nodes of ``node`` in source order; bounds are values of their operator, not nodes."""
    t = type(node)
    if t is Neg or t is Not:
        return (node.arg,)
    if t is BinOp or t is Pred or t is Until:
        return (node.left, node.right)
    if t is Call or t is And or t is Or or t is SpecAnd or t is SpecOr:
        return node.args
    if t is Always or t is Eventually:
        return (node.body,)
    if t is Trigger:
        return (node.cond, node.body)
    if t is Let:
        return (node.expr,)
    if t is Spec:
        return (*node.lets, node.formula)
    return ()


def walk(node: Node, stop: tuple[type, ...] = ()) -> Iterator[Node]:
    """Every node of the subtree, pre-order, left to right; iterative, so deep chains never recurse.

    Nodes of a type in ``stop`` are yielded but not entered (``stop=(Pred,)``: a state formula's own
    nodes, not the expressions inside its predicates)."""
    stack = [node]
    while stack:
        n = stack.pop()
        yield n
        if type(n) not in stop:
            stack.extend(reversed(children(n)))


_EXPRESSIONS = (Pred, Let)  # below these only expressions: no predicate, no event


def predicates(node: Node) -> tuple[Pred, ...]:
    """The predicate occurrences below ``node`` in source order (repeats kept: each is its own mu)."""
    return tuple(n for n in walk(node, _EXPRESSIONS) if type(n) is Pred)


def events(node: Node) -> frozenset[str]:
    """The names of the events used below ``node``."""
    return frozenset(n.name for n in walk(node, _EXPRESSIONS) if type(n) is Event)


ENTITY_FUNCTIONS = ("dist", "bearing")
"""With one argument, the argument of these names an entity (``dist(obj1)``), not a value."""


def is_entity_call(node: Node) -> bool:
    """``dist(E)`` / ``bearing(E)``: a call whose single argument is an entity, not a value."""
    return type(node) is Call and node.func in ENTITY_FUNCTIONS and len(node.args) == 1


def value_nodes(node: Node) -> Iterator[Node]:
    """``walk`` for the value side of expressions: the argument of ``dist(E)``/``bearing(E)`` is not
    entered, so every ``Name`` yielded names a value (a state variable or a let), never an entity.

    Why the expression cases are written out: parse checks every name of every spec with it, and going
    through ``children`` for each leaf doubled the time of those checks."""
    stack = [node]
    pop, push = stack.pop, stack.append
    while stack:
        n = pop()
        yield n
        t = type(n)
        if t is BinOp or t is Pred:
            push(n.right)
            push(n.left)
        elif t is Call:
            if not (n.func in ENTITY_FUNCTIONS and len(n.args) == 1):
                stack.extend(reversed(n.args))
        elif t is Neg:
            push(n.arg)
        elif t is not Num and t is not Name and t is not Attr:
            stack.extend(reversed(children(n)))


def trigger_events(node: Spec_) -> frozenset[str]:
    """The events of the trigger conditions below ``node`` (the only place a valid spec has events)."""
    return frozenset(e for n in skeleton(node) if type(n) is Trigger for e in events(n.cond))


def spec_children(node: Spec_) -> tuple[Spec_, ...]:
    """The temporal skeleton's children: the operands of &/|, a trigger's body; F/G/U are its leaves."""
    t = type(node)
    if t is SpecAnd or t is SpecOr:
        return node.args
    if t is Trigger:
        return (node.body,)
    return ()


def skeleton(node: Spec_) -> Iterator[Spec_]:
    """The temporal skeleton below ``node``, pre-order (state formulas not entered)."""
    stack = [node]
    while stack:
        n = stack.pop()
        yield n
        t = type(n)
        if t is SpecAnd or t is SpecOr:
            stack.extend(reversed(n.args))
        elif t is Trigger:
            stack.append(n.body)


def paths(node: Spec_, base: Path = ()) -> Iterator[tuple[Path, Spec_]]:
    """``skeleton`` with each node's path (``node`` itself is at ``base``)."""
    stack = [(base, node)]
    while stack:
        p, n = stack.pop()
        yield p, n
        kids = spec_children(n)
        stack.extend((p + (i,), kids[i]) for i in range(len(kids) - 1, -1, -1))


def node_at(formula: Spec_, path: Path) -> Spec_:
    """The node of the temporal skeleton at ``path`` (IndexError if there is none)."""
    node = formula
    for i in path:
        node = spec_children(node)[i]
    return node


def replace_at(formula: Spec_, path: Path, new: Spec_) -> Spec_:
    """A copy of ``formula`` with the node at ``path`` replaced (for suggested modifications)."""
    if not path:
        return new
    i, rest = path[0], path[1:]
    if isinstance(formula, (SpecAnd, SpecOr)):
        args = list(formula.args)
        args[i] = replace_at(args[i], rest, new)
        return type(formula)(tuple(args), formula.pos)
    if isinstance(formula, Trigger):
        return Trigger(formula.cond, replace_at(formula.body, rest, new), formula.pos)
    raise IndexError(path)


def with_bound(node: Spec_, bound: Bound) -> Spec_:
    """``node`` (F, G or U) with another timing window."""
    if isinstance(node, Eventually):
        return Eventually(bound, node.body, node.pos)
    if isinstance(node, Always):
        return Always(bound, node.body, node.pos)
    if isinstance(node, Until):
        return Until(bound, node.left, node.right, node.pos)
    raise TypeError(node)


@dataclass(frozen=True)
class Spec:
    """A whole parsed specification: ``let`` definitions followed by one temporal formula."""

    lets: tuple[Let, ...]
    formula: Spec_
    source: str = field(default="", compare=False, repr=False, hash=False)


Node = Expr | StateFormula | Spec_ | Let | Spec
"""Any node ``children`` and ``walk`` accept."""
