"""Typed, immutable AST of Event-based STL.

Why frozen dataclasses: specs are compared structurally (findMods aligns two ASTs), hashed (automaton
caches) and shared between threads (console callbacks), so nodes must never change after parsing.
Source positions are carried for error messages but excluded from equality, so that
``parse(format_spec(s)) == s`` holds.

Three layers, as in the paper:
- expressions (numbers, names, arithmetic, calls) and predicates ``mu ::= expr < expr`` etc.;
- state formulas ``phi`` (and triggers ``alpha``) : Boolean combinations of predicates and events;
- temporal specs ``Psi`` : F/G/U with a bound, triggers ``G(alpha -> Psi)``, spec-level and/or.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Pos:
    """1-based line and column of a node's first character in the source text."""

    line: int
    column: int


def _pos() -> Pos | None:
    return field(default=None, compare=False, repr=False, hash=False)  # type: ignore[return-value]


# ---------------------------------------------------------------- expressions


@dataclass(frozen=True)
class Num:
    value: float
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Name:
    """A state variable (``x``), a ``let`` name (``d_obj``) or, as a call argument, an entity (``obj1``)."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Attr:
    """``entity.attr``, e.g. ``obj1.z``."""

    entity: str
    attr: str
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Neg:
    arg: Expr
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class BinOp:
    op: str  # one of + - * / ^
    left: Expr
    right: Expr
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Call:
    """``abs sqrt min max hypot atan2 sin cos dist bearing``; ``dist(E)`` / ``bearing(E)`` take an entity Name."""

    func: str
    args: tuple[Expr, ...]
    pos: Pos | None = _pos()


Expr = Num | Name | Attr | Neg | BinOp | Call


# ---------------------------------------------------------------- predicates and state formulas


@dataclass(frozen=True)
class Pred:
    """``left op right`` with op in < <= > >=.

    The predicate function is h = right - left for < and <=, h = left - right for > and >=;
    mu holds iff h >= 0 (the paper's Eqn. 3; strict and non-strict comparisons share h).
    """

    left: Expr
    op: str
    right: Expr
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Event:
    """An uncontrolled environment event (Boolean proposition), e.g. ``alarm``."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Not:
    arg: StateFormula
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class And:
    """Conjunction of state formulas (predicates/events), n-ary and flattened."""

    args: tuple[StateFormula, ...]
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Or:
    args: tuple[StateFormula, ...]
    pos: Pos | None = _pos()


StateFormula = Pred | Event | Not | And | Or


# ---------------------------------------------------------------- temporal specs


@dataclass(frozen=True)
class Bound:
    """A timing window [lo, hi] relative to the arming time; hi may be math.inf."""

    lo: float
    hi: float
    pos: Pos | None = _pos()

    @property
    def unbounded(self) -> bool:
        return math.isinf(self.hi)


UNBOUNDED = Bound(0.0, math.inf)


@dataclass(frozen=True)
class Eventually:
    bound: Bound
    body: StateFormula
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Always:
    bound: Bound
    body: StateFormula
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Until:
    bound: Bound
    left: StateFormula
    right: StateFormula
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Trigger:
    """``G(alpha -> Psi)``: every rising edge of alpha (re-)arms the obligations of body."""

    cond: StateFormula
    body: Spec_
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class SpecAnd:
    """Spec-level conjunction, n-ary and flattened (``Psi_1 & Psi_2 & ...``)."""

    args: tuple[Spec_, ...]
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class SpecOr:
    args: tuple[Spec_, ...]
    pos: Pos | None = _pos()


Spec_ = Eventually | Always | Until | Trigger | SpecAnd | SpecOr
TEMPORAL = (Eventually, Always, Until, Trigger, SpecAnd, SpecOr)


@dataclass(frozen=True)
class Let:
    name: str
    expr: Expr
    pos: Pos | None = _pos()


@dataclass(frozen=True)
class Spec:
    """A whole parsed specification: ``let`` definitions followed by one temporal formula."""

    lets: tuple[Let, ...]
    formula: Spec_
    source: str = field(default="", compare=False, repr=False, hash=False)

    def __str__(self) -> str:
        from core.printer import format_spec

        return format_spec(self)

    def resolved_lets(self, vocab) -> dict[str, Expr]:
        """Every let in force: the vocabulary's defaults overridden by this spec's own ``lets``."""
        from core.parse import resolved_lets

        return resolved_lets(self, vocab)
