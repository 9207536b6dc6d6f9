"""findMods (the paper's Algo. 2, first step): which modifications an edited spec is, as a pure AST diff.

Grammar: Psi_new ::= Psi | Psi_new | Psi' | Psi_new & Psi' | Psi_{mu->mu'} | Psi_{[a,b]->[a',b']}.

findMods works on structure, not text positions: it looks for the subtree of Psi_new that matches the
running Psi up to changed predicates and bounds, descending leftmost first (the grammar puts Psi_new on
the left of every added operand). Every and/or around that subtree is an added Psi' with its operator,
innermost first (parentheses, then conjunction, then disjunction); the aligned differences are the
pi changes. For the paper's example this gives B = [B x B1, B2]. The shorthand ``& Psi'`` / ``| Psi'``
needs no search: ``shorthand`` builds Psi_new and its result together.

A changed ``let`` is a predicate change (the paper's Psi_{mu->mu'}) of every proposition and trigger
predicate that reads it, directly or through another let: their text is the same, their mu is not. The
caller names the changed lets (``changed_lets`` on the definitions in force before and after); each such
occurrence becomes a PiChange whose ``lets`` says why, and goes through the same modifyProp path as an
edited predicate, so the spec shown, the executor and the monitor read one set of definitions.

It reads two specs and nothing else: no running state, no Spot, no compiled predicates (core.modify turns
its result into a prepared modification against the task's state).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from core import ast as A
from core.errors import SpecError
from core.printer import format_formula

Path = A.Path


@dataclass(frozen=True)
class Addition:
    op: str  # '&' or '|'
    formula: A.Spec_
    path: Path

    def to_dict(self) -> dict:
        return {"op": self.op, "spec": format_formula(self.formula)}


@dataclass(frozen=True)
class PiChange:
    """A changed predicate and/or bound of one existing proposition (or trigger predicate)."""

    old_path: Path
    new_path: Path
    old: object
    new: object
    target: str  # 'temporal' or 'trigger'
    index: int  # predicate index inside the trigger condition (target 'trigger')
    kinds: tuple[str, ...]  # subset of ('predicate', 'timing')
    lets: tuple[str, ...] = ()
    """The redefined lets this proposition reads (a predicate change with the same text)."""

    def describe(self) -> str:
        old, new = format_formula(self.old), format_formula(self.new)
        via = f" (redefined: {', '.join(self.lets)})" if self.lets else ""
        return (f"{old} -> {new}" if old != new else old) + via

    def to_dict(self) -> dict:
        return {"target": self.target, "kinds": list(self.kinds), "old": format_formula(self.old),
                "new": format_formula(self.new), "lets": list(self.lets)}


@dataclass(frozen=True)
class FoundMods:
    """findMods' result: the added Psi' list with their operators, and the pi-change list."""

    additions: tuple[Addition, ...]
    changes: tuple[PiChange, ...]
    path_map: tuple[tuple[Path, Path], ...]

    @property
    def psi(self) -> tuple[A.Spec_, ...]:
        return tuple(a.formula for a in self.additions)

    @property
    def ops(self) -> tuple[str, ...]:
        return tuple(a.op for a in self.additions)

    def to_dict(self) -> dict:
        return {"additions": [a.to_dict() for a in self.additions],
                "changes": [c.to_dict() for c in self.changes]}


# ---------------------------------------------------------------- findMods


def changed_lets(old: Mapping[str, A.Expr], new: Mapping[str, A.Expr]) -> frozenset[str]:
    """The let names whose meaning differs between two sets of definitions in force (``Scope.lets``): defined
    differently, defined in one only, or reading such a name (through any chain of lets)."""
    changed = {n for n in old.keys() | new.keys() if old.get(n) != new.get(n)}
    grew = True
    while grew:  # the closure over "reads a changed let"; let graphs are acyclic (core.parse refuses cycles)
        grew = False
        for n, e in new.items():
            if n not in changed and any(type(m) is A.Name and m.name in changed for m in A.value_nodes(e)):
                changed.add(n)
                grew = True
    return frozenset(changed)


def _reads(node, lets: frozenset[str] | set[str]) -> tuple[str, ...]:
    """The names in ``lets`` that the expressions below ``node`` read, in first-use order."""
    if not lets:
        return ()
    out: list[str] = []
    for p in A.predicates(node):  # a Pred itself, or every predicate of a formula
        for n in A.value_nodes(p):
            if type(n) is A.Name and n.name in lets and n.name not in out:
                out.append(n.name)
    return tuple(out)


def _cond_shape(f: A.StateFormula) -> tuple:
    """The trigger condition with predicates blanked: events and Boolean structure must match. Pre-order
    with each node's operand count (a predicate's: none) determines the tree."""
    return tuple((type(n).__name__, n.name) if type(n) is A.Event else
                 (type(n).__name__, 0 if type(n) is A.Pred else len(A.children(n)))
                 for n in A.walk(f, stop=(A.Pred,)))


_PLACES: dict[int, tuple[A.Spec_, tuple[Path, ...]]] = {}


def _places(node: A.Spec_) -> tuple[Path, ...]:
    """The paths (relative to ``node``) of its temporal operators and triggers, in ``_match``'s order;
    remembered per node (by identity, the node kept)."""
    hit = _PLACES.get(id(node))
    if hit is not None and hit[0] is node:
        return hit[1]
    out: list[Path] = []

    def walk(n, p: Path) -> None:
        t = type(n)
        if t is A.Trigger:
            out.append(p)
            walk(n.body, p + (0,))
        elif t is A.SpecAnd or t is A.SpecOr:
            for i, a in enumerate(n.args):
                walk(a, p + (i,))
        else:
            out.append(p)

    walk(node, ())
    if len(_PLACES) >= 1024:
        _PLACES.clear()
    _PLACES[id(node)] = (node, tuple(out))
    return _PLACES[id(node)][1]


def _match(old, new, op: Path, np_: Path, diffs: list, pmap: list, lets: frozenset[str] = frozenset()) -> bool:
    """``new`` is ``old`` up to changed predicates and bounds (``lets``: the redefined let names)."""
    if old is new and not lets:  # the parser kept the running statement: it matches itself, unchanged
        pmap.extend((op + p, np_ + p) for p in _places(old))
        return True
    if type(old) is not type(new):
        return False
    if isinstance(old, (A.Eventually, A.Always, A.Until)):
        kinds = []
        if (old.bound.lo, old.bound.hi) != (new.bound.lo, new.bound.hi):
            kinds.append("timing")
        same_body = (old.body == new.body) if not isinstance(old, A.Until) else (
            old.left == new.left and old.right == new.right)
        read = _reads(new, lets)
        if not same_body or read:
            kinds.append("predicate")
        pmap.append((op, np_))
        if kinds:
            diffs.append(PiChange(op, np_, old, new, "temporal", -1, tuple(kinds), read))
        return True
    if isinstance(old, A.Trigger):
        # an unchanged statement: the parser reused the running one's nodes (not when a let it may read changed)
        same_cond = old.cond is new.cond and not lets
        if not same_cond and _cond_shape(old.cond) != _cond_shape(new.cond):
            return False
        po, pn = ((), ()) if same_cond else (A.predicates(old.cond), A.predicates(new.cond))
        local_d: list = []
        local_p: list = []
        if not _match(old.body, new.body, op + (0,), np_ + (0,), local_d, local_p, lets):
            return False
        for i, (a, b) in enumerate(zip(po, pn)):
            read = _reads(b, lets)
            if a != b or read:
                diffs.append(PiChange(op, np_, a, b, "trigger", i, ("predicate",), read))
        pmap.append((op, np_))
        diffs.extend(local_d)
        pmap.extend(local_p)
        return True
    if isinstance(old, (A.SpecAnd, A.SpecOr)):
        if len(old.args) != len(new.args):
            return False
        local_d, local_p = [], []
        for i, (a, b) in enumerate(zip(old.args, new.args)):
            if not _match(a, b, op + (i,), np_ + (i,), local_d, local_p, lets):
                return False
        diffs.extend(local_d)
        pmap.extend(local_p)
        return True
    return False


def _locate(old: A.Spec_, new: A.Spec_, np_: Path, lets: frozenset[str] = frozenset()):
    diffs: list = []
    pmap: list = []
    if _match(old, new, (), np_, diffs, pmap, lets):
        return diffs, pmap, []
    if isinstance(new, (A.SpecAnd, A.SpecOr)):
        op = "&" if isinstance(new, A.SpecAnd) else "|"
        if type(old) is type(new) and len(old.args) < len(new.args):
            used: list[int] = []
            d2: list = []
            p2: list = []
            j = 0
            for i, a in enumerate(old.args):
                while j < len(new.args):
                    dd, pp = [], []
                    if _match(a, new.args[j], (i,), np_ + (j,), dd, pp, lets):
                        used.append(j)
                        d2.extend(dd)
                        p2.extend(pp)
                        j += 1
                        break
                    j += 1
                else:
                    break
            if len(used) == len(old.args):
                adds = [Addition(op, b, np_ + (k,)) for k, b in enumerate(new.args) if k not in used]
                return d2, p2, adds
        for j, arg in enumerate(new.args):
            r = _locate(old, arg, np_ + (j,), lets)
            if r is not None:
                d, p, adds = r
                adds = adds + [Addition(op, b, np_ + (k,)) for k, b in enumerate(new.args) if k != j]
                return d, p, adds
    return None


_KIND = {A.Eventually: "F[a,b] ...", A.Always: "G[a,b] ...", A.Until: "... U[a,b] ...",
         A.Trigger: "G(alpha -> ...)", A.SpecAnd: "a conjunction", A.SpecOr: "a disjunction"}


def _divergence(old, new):
    """The first place where new stops matching old (leftmost descent), as (node, message)."""
    if type(old) is not type(new):
        if isinstance(new, (A.SpecAnd, A.SpecOr)) and new.args:
            return _divergence(old, new.args[0])
        return new, f"expected {_KIND.get(type(old), 'the running spec')} (as in the running spec), " \
                    f"found {_KIND.get(type(new), 'something else')}"
    if isinstance(old, A.Trigger):
        if _cond_shape(old.cond) != _cond_shape(new.cond):
            return new.cond, f"the trigger differs from the running spec's '{format_formula(old.cond)}' " \
                             "beyond its predicates"
        return _divergence(old.body, new.body)
    if isinstance(old, (A.SpecAnd, A.SpecOr)):
        if len(old.args) > len(new.args):
            return new, f"has {len(new.args)} operands where the running spec has {len(old.args)}"
        for a, b in zip(old.args, new.args):
            dd, pp = [], []
            if not _match(a, b, (), (), dd, pp):
                return _divergence(a, b)
    return new, "does not match the running spec"


def find_mods(old: A.Spec_, new: A.Spec_, source_text: str = "", source: str = "<modification>",
              lets: frozenset[str] = frozenset()) -> FoundMods:
    """The paper's findMods(Psi, Psi_new); raises SpecError pointing where Psi_new leaves Psi. ``lets``: the
    let names whose definition Psi_new changes (``changed_lets``): every aligned proposition or trigger
    predicate reading one is a predicate change even where its text is the same."""
    r = _locate(old, new, (), lets)
    if r is None:
        node, msg = _divergence(old, new)
        pos = getattr(node, "pos", None)
        lines = source_text.splitlines()
        line_text = lines[pos.line - 1] if pos and 0 < pos.line <= len(lines) else None
        raise SpecError(
            f"the new spec does not contain the running spec: {msg}; "
            "use 'replace' to restart with the new spec instead",
            line=pos.line if pos else None, column=pos.column if pos else None, source_line=line_text,
            source=source, kind="mismatch",
            expected="the running spec, possibly with changed predicates or bounds, combined with & or |",
        )
    diffs, pmap, adds = r
    return FoundMods(tuple(adds), tuple(diffs), tuple(pmap))


def shorthand(old: A.Spec_, op: str, added: A.Spec_) -> tuple[A.Spec_, FoundMods]:
    """Psi_new = Psi op Psi' (flattened: ``a & b`` & ``c`` is ``a & b & c``) and findMods' result for it,
    known by construction: every operand of Psi' is an addition, nothing of Psi changes, and Psi's
    propositions and triggers keep their paths (below a new top-level operator: under operand 0)."""
    cls = A.SpecAnd if op == "&" else A.SpecOr
    kept = old.args if type(old) is cls else (old,)
    more = added.args if type(added) is cls else (added,)
    shift = () if type(old) is cls else (0,)
    adds = tuple(Addition(op, b, (len(kept) + k,)) for k, b in enumerate(more))
    pmap = tuple((p, shift + p) for p, n in A.paths(old) if type(n) is not A.SpecAnd and type(n) is not A.SpecOr)
    return cls(kept + more), FoundMods(adds, (), pmap)
