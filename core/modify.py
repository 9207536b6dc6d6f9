"""Online modifications (the paper's Algo. 2): findMods, intersectB, modifyProp, and modify itself.

Grammar: Psi_new ::= Psi | Psi_new | Psi' | Psi_new & Psi' | Psi_{mu->mu'} | Psi_{[a,b]->[a',b']}.
The operator gives Psi_new as full text, or the shorthands ``& Psi'`` / ``| Psi'``.

findMods works on structure, not text positions: it looks for the subtree of Psi_new that matches the
running Psi up to changed predicates and bounds, descending leftmost first (the grammar puts Psi_new on
the left of every added operand). Every and/or around that subtree is an added Psi' with its operator,
innermost first (parentheses, then conjunction, then disjunction); the aligned differences are the
pi changes. For the paper's example this gives B = [B x B1, B2].

Work is split so Spot never runs under the control loop's lock: ``prepare`` parses, matches and
translates (it mutates nothing); ``apply`` switches at a step boundary, from the states reached then.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field, replace

from core import ast as A
from core.automata import exclusive_word_with_budget
from core.errors import RetaskError, SpecError
from core.parse import parse
from core.predicates import Scope
from core.prep import Path, Prepared, prep_spec, state_function
from core.printer import format_expr, format_formula, format_spec

# ---------------------------------------------------------------- values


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

    def describe(self) -> str:
        return f"{format_formula(self.old)} -> {format_formula(self.new)}"

    def to_dict(self) -> dict:
        return {"target": self.target, "kinds": list(self.kinds), "old": format_formula(self.old),
                "new": format_formula(self.new)}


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


@dataclass(frozen=True)
class Feedback:
    kind: str  # 'no-longer-relevant' | 'no-change' | 'applied' | 'replaced'
    text: str
    suggestion: str | None = None

    def to_dict(self) -> dict:
        return {"kind": self.kind, "text": self.text, "suggestion": self.suggestion}


@dataclass(frozen=True)
class ModifyResult:
    ok: bool
    kinds: tuple[str, ...]
    mods: FoundMods | None
    feedback: tuple[Feedback, ...]
    ms: dict
    spec_text: str
    t: float
    dry_run: bool

    def to_dict(self) -> dict:
        return {"ok": self.ok, "kinds": list(self.kinds), "mods": self.mods.to_dict() if self.mods else None,
                "feedback": [f.to_dict() for f in self.feedback],
                "ms": {k: round(v, 3) for k, v in self.ms.items()}, "spec": self.spec_text,
                "t": round(self.t, 6), "dry_run": self.dry_run}


@dataclass(frozen=True)
class PreparedModification:
    """Everything Spot and the compiler had to do, ready to switch in at a step boundary."""

    version: int
    new_spec: A.Spec
    scope: Scope
    mods: FoundMods | None
    additions: tuple[tuple[Addition, Prepared, list], ...]
    changes: tuple[tuple[PiChange, object], ...]
    replace_all: tuple[Prepared, list] | None
    ms: dict = field(default_factory=dict)


# ---------------------------------------------------------------- findMods


def _cond_preds(f: A.StateFormula, out: list) -> None:
    if isinstance(f, A.Pred):
        out.append(f)
    elif isinstance(f, A.Not):
        _cond_preds(f.arg, out)
    elif isinstance(f, (A.And, A.Or)):
        for a in f.args:
            _cond_preds(a, out)


def _cond_shape(f: A.StateFormula):
    """The trigger condition with predicates blanked: events and Boolean structure must match."""
    if isinstance(f, A.Pred):
        return "mu"
    if isinstance(f, A.Event):
        return ("ev", f.name)
    if isinstance(f, A.Not):
        return ("not", _cond_shape(f.arg))
    return (type(f).__name__, tuple(_cond_shape(a) for a in f.args))


def _match(old, new, op: Path, np_: Path, diffs: list, pmap: list) -> bool:
    if type(old) is not type(new):
        return False
    if isinstance(old, (A.Eventually, A.Always, A.Until)):
        kinds = []
        if (old.bound.lo, old.bound.hi) != (new.bound.lo, new.bound.hi):
            kinds.append("timing")
        same_body = (old.body == new.body) if not isinstance(old, A.Until) else (
            old.left == new.left and old.right == new.right)
        if not same_body:
            kinds.append("predicate")
        pmap.append((op, np_))
        if kinds:
            diffs.append(PiChange(op, np_, old, new, "temporal", -1, tuple(kinds)))
        return True
    if isinstance(old, A.Trigger):
        if _cond_shape(old.cond) != _cond_shape(new.cond):
            return False
        po: list = []
        pn: list = []
        _cond_preds(old.cond, po)
        _cond_preds(new.cond, pn)
        local_d: list = []
        local_p: list = []
        if not _match(old.body, new.body, op + (0,), np_ + (0,), local_d, local_p):
            return False
        for i, (a, b) in enumerate(zip(po, pn)):
            if a != b:
                diffs.append(PiChange(op, np_, a, b, "trigger", i, ("predicate",)))
        pmap.append((op, np_))
        diffs.extend(local_d)
        pmap.extend(local_p)
        return True
    if isinstance(old, (A.SpecAnd, A.SpecOr)):
        if len(old.args) != len(new.args):
            return False
        local_d, local_p = [], []
        for i, (a, b) in enumerate(zip(old.args, new.args)):
            if not _match(a, b, op + (i,), np_ + (i,), local_d, local_p):
                return False
        diffs.extend(local_d)
        pmap.extend(local_p)
        return True
    return False


def _locate(old: A.Spec_, new: A.Spec_, np_: Path):
    diffs: list = []
    pmap: list = []
    if _match(old, new, (), np_, diffs, pmap):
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
                    if _match(a, new.args[j], (i,), np_ + (j,), dd, pp):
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
            r = _locate(old, arg, np_ + (j,))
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


def find_mods(old: A.Spec_, new: A.Spec_, source_text: str = "", source: str = "<modification>") -> FoundMods:
    """The paper's findMods(Psi, Psi_new); raises SpecError pointing where Psi_new leaves Psi."""
    r = _locate(old, new, ())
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


# ---------------------------------------------------------------- prepare (off the loop)


def _flatten(cls, a, b):
    args = (a.args if isinstance(a, cls) else (a,)) + (b.args if isinstance(b, cls) else (b,))
    return cls(args)


def _parse_new(ex, text: str) -> A.Spec:
    stripped = text.lstrip()
    if stripped[:1] in ("&", "|"):
        op = stripped[0]
        i = text.index(op)
        body = text[:i] + " " + text[i + 1:]
        cur = ex.spec
        vocab = ex.vocab
        if cur.lets:  # the running spec's lets stay usable in the added part, without shifting positions
            vocab = replace(vocab, lets=vocab.lets + tuple((lt.name, format_expr(lt.expr)) for lt in cur.lets))
        add = parse(body, vocab, source="<modification>")
        add_formula = add.formula
        formula = _flatten(A.SpecAnd if op == "&" else A.SpecOr, cur.formula, add_formula)
        return A.Spec(cur.lets + add.lets, formula, text)
    return parse(text, ex.vocab, source="<modification>")


def prepare(ex, text: str, *, replace_spec: bool = False) -> PreparedModification:
    """Parse, findMods and translate a modification; mutates nothing (safe off the control loop)."""
    if not isinstance(text, str):
        raise RetaskError("a modification must be spec text", kind="type")
    ms: dict = {}
    t0 = time.perf_counter()
    version = ex.version
    cur = ex.spec
    new_spec = _parse_new(ex, text)
    old_lets = {lt.name: lt.expr for lt in cur.lets}
    for lt in new_spec.lets:
        if lt.name in old_lets and old_lets[lt.name] != lt.expr and not replace_spec:
            raise SpecError(f"changing the definition of '{lt.name}' is not an online modification; edit "
                            "the predicates that use it, or replace the spec", line=lt.pos.line if lt.pos else None,
                            column=lt.pos.column if lt.pos else None, kind="let")
    scope = Scope.for_spec(new_spec, ex.vocab)
    if replace_spec:
        ms["find"] = (time.perf_counter() - t0) * 1e3
        prepared = prep_spec(new_spec.formula, scope, ex._alloc)
        ex.check_size(len(prepared.props) + len(prepared.observations), 0)
        comps = ex.translate_prepared(prepared, ms, budgeted=True)
        return _check_step(ex, PreparedModification(version, new_spec, scope, None, (), (), (prepared, comps), ms))
    mods = find_mods(cur.formula, new_spec.formula, text)
    ms["find"] = (time.perf_counter() - t0) * 1e3
    preps = [(add, prep_spec(add.formula, scope, ex._alloc, base_path=add.path, split_or=add.op == "|"))
             for add in mods.additions]
    ex.check_size(sum(len(p.props) + len(p.observations) for _, p in preps))
    deadline = time.monotonic() + ex.options.translate_timeout_s  # one Spot budget for the whole modification
    additions = tuple((add, prepared, ex.translate_prepared(prepared, ms, budgeted=True, deadline=deadline))
                      for add, prepared in preps)
    changes = []
    for ch in mods.changes:
        if ch.target == "temporal":
            if isinstance(ch.new, A.Until):
                fn = (state_function(ch.new.left, scope), state_function(ch.new.right, scope))
            else:
                fn = state_function(ch.new.body, scope)
        else:
            fn = state_function(ch.new, scope)
        changes.append((ch, fn))
    ms.setdefault("translate", 0.0)
    return _check_step(ex, PreparedModification(version, new_spec, scope, mods, additions, tuple(changes), None, ms))


def _bounds_only(pm: PreparedModification) -> bool:
    """Only timing bounds change: every per-step computation stays what the running loop already does."""
    return (pm.replace_all is None and not pm.additions
            and all(ch.kinds == ("timing",) for ch, _fn in pm.changes))


def _check_step(ex, pm: PreparedModification) -> PreparedModification:
    """Refuse a modification whose control step would exceed ``step_budget_ms``: the modification is
    switched into a copy of the executor (``Executor.dry_copy``), which steps once on the inputs of the
    last step. Measured as this thread's CPU time, so neither a loaded machine nor the control loop
    holding the GIL inflates it; a first figure over the budget is measured once more and the smaller
    kept. Before the first step there is no state to measure on, and the check is skipped; so it is for a
    change of timing bounds only (the step does the same work as before)."""
    budget = ex.options.step_budget_ms
    if budget is None or _bounds_only(pm):
        return pm
    t0 = time.perf_counter()
    with ex._lock:
        last = ex._last_input
        if last is None or ex.version != pm.version:  # a stale modification is refused by apply
            return pm
        twin = ex.dry_copy()
    t, x, env, events = last
    apply(twin, pm, t)
    cpu = math.inf
    try:
        with ex.dry_lock:
            for _ in range(2):
                c0 = time.thread_time()
                twin.step(t, x, env, events)
                cpu = min(cpu, (time.thread_time() - c0) * 1e3)
                if cpu <= budget:
                    break
    except Exception as exc:  # noqa: BLE001 - whatever breaks the step must not reach the control loop
        raise RetaskError(f"refused: with this modification the control step fails on the current state "
                          f"({type(exc).__name__}: {exc})", kind="budget") from None
    pm.ms["step_check"] = (time.perf_counter() - t0) * 1e3
    if cpu > budget:
        raise RetaskError(f"refused: with this modification one control step takes {cpu:.1f} ms of CPU on the "
                          f"current state, over the step budget of {budget:g} ms; simplify it or split the "
                          "task", kind="budget")
    return pm


# ---------------------------------------------------------------- apply (at a step boundary)


def intersect_b(runs: list, comps: list) -> None:
    """The paper's intersectB: every running automaton x the new one, from the current states.

    The product is kept implicit (components with their own current states, the new one at its initial
    state): it has the same language as Spot's explicit product started from those states (tested), and
    costs nothing to build.
    """
    for run in runs:
        for c in comps:
            run.components.append(c)
            run.states.append(frozenset([c.aut.initial]))


def _props_at(ex, path: Path) -> list[str]:
    return [n for n, p in ex.props.items() if p.path == path]


def _reachable_names(ex) -> frozenset[str]:
    out: set[str] = set()
    for run in ex.runs:
        for c, s in zip(run.components, run.states):
            out |= c.reachable_names(s)
    return frozenset(out)


def _top_conjunct(formula: A.Spec_, path: Path) -> A.Spec_:
    """The top-level conjunct (below any and/or) that contains ``path``: what to add by conjunction."""
    node = formula
    for i in path:
        if not isinstance(node, (A.SpecAnd, A.SpecOr)):
            break
        node = node.args[i]
    return node


def _relevance(ex, pm: PreparedModification, reach: frozenset[str]):
    """For each pi change: the names it affects and whether a forward-reachable edge still needs them."""
    out = []
    for ch, fn in pm.changes:
        if ch.target == "temporal":
            names = _props_at(ex, ch.old_path)
        else:
            trig = [tr for tr in ex.triggers.values() if tr.path == ch.old_path]
            names = [trig[0].observations[ch.index]] if trig else []
        relevant = any(n in reach for n in names)
        out.append((ch, fn, names, relevant))
    return out


DISJ_COMPARE_MAX = 4
"""Largest number of components a language comparison against several running automata is attempted for
(one running automaton is compared conjunct by conjunct, which stays cheap)."""
_LIT = re.compile(r"(!?)\b(e_[A-Za-z0-9_]+|[po]\d+)\b")


def _readable_word(ex, word: str, props: dict, observations: dict, focus: set[str] | None = None,
                   tag: set[str] | None = None) -> str:
    """Spot's ``prefix; cycle{...}`` word over abstract APs, in the operator's terms: "first …; then …; from
    then on, at every step: …" (with a cycle of several letters: "repeating: …"). Inside the repeating part
    a reach obligation not met is *never* met. With ``focus``, only the literals over those APs (the added
    part's), the rest being whatever the running spec does."""

    def lit(m: re.Match, forever: bool) -> str:
        neg, name = m.group(1) == "!", m.group(2)
        if name.startswith("e_"):
            return f"no {name[2:]}" if neg else name[2:]
        if name in observations:
            return ("not " if neg else "") + observations[name].text
        p = props.get(name)
        if p is None:
            return ("!" if neg else "") + name
        text = p.text + (" (new alternative)" if tag and name in tag else "")
        if p.kind in ("F", "U-reach"):
            return f"{text} {('never met' if forever else 'not yet met') if neg else 'met'}"
        return f"{text} {'broken' if neg else 'holds'}"

    def letter(part: str, forever: bool = False) -> str:
        seen: list[str] = []
        for lt in part.split(" & "):
            m = _LIT.search(lt)
            if focus is not None and m is not None and m.group(2) not in focus:
                continue
            r = _LIT.sub(lambda mm: lit(mm, forever), lt.strip())
            if r not in seen:
                seen.append(r)
        return ", ".join(seen) or "anything"

    prefix, _, cycle = word.partition("cycle{")  # the cycle's letters are ";"-separated too
    out = [("first: " if not i else "then: ") + letter(step)
           for i, step in enumerate(s for s in (x.strip() for x in prefix.split(";")) if s)]
    parts = [letter(p, forever=True) for p in cycle.rstrip().removesuffix("}").split(";") if p.strip()]
    if len(parts) == 1:
        out.append(f"{'from then on, at every step' if out else 'at every step'}: {parts[0]}")
    elif parts:
        out.append(f"{'from then on, ' if out else ''}repeating: " + "; ".join(parts))
    return "; ".join(out)


def explain(ex, pm: PreparedModification, timeout_s: float = 2.0) -> Feedback | None:
    """Spot's verdict on what an addition changes: a behaviour that the old spec and the new one disagree on
    (``exclusive_word``), computed in the helper process so it can neither stall nor outlast the budget."""
    if pm.replace_all is not None or not pm.additions:
        return None
    runs = [[c.conj.ltl for c in run.components] for run in ex.runs]
    new = [list(r) for r in runs]
    props = dict(ex.props)
    observations = dict(ex.observations)
    added_and: list[str] = []
    added_or: list[list[str]] = []
    focus: set[str] = set()
    for add, prepared, _comps in pm.additions:
        props.update({p.name: p for p in prepared.props})
        observations.update({o.name: o for o in prepared.observations})
        focus.update(p.name for p in prepared.props)
        focus.update(o.name for o in prepared.observations)
        focus.update(f"e_{e}" for e in prepared.events)
        if add.op == "&":
            added_and.extend(c.ltl for c in prepared.disjuncts[0])
            for r in new:
                r.extend(c.ltl for c in prepared.disjuncts[0])
        else:
            added_or.extend([c.ltl for c in d] for d in prepared.disjuncts)
            new.extend([c.ltl for c in d] for d in prepared.disjuncts)
    ops = {a.op for a, _, _ in pm.additions}
    if ops != {"&"} and len(runs) > 1 and sum(map(len, runs)) + sum(map(len, added_or)) > DISJ_COMPARE_MAX:
        # measured: complementing a product of five deterministic components and checking emptiness
        # against another takes far beyond the budget; not worth the operator's wait
        return Feedback("language", "language comparison skipped: the disjunction is too large to compare "
                                    "within the budget")
    try:
        if ops == {"&"}:  # new = old & added: what the old accepted and the added part rejects
            word = exclusive_word_with_budget(runs, [added_and], timeout_s, mode="minus")
        elif ops == {"|"} and len(runs) == 1:  # new = old | added: what the added part accepts and the old
            word = exclusive_word_with_budget(added_or, runs, timeout_s, mode="minus_conj")  # rejected
        elif ops == {"|"}:
            word = exclusive_word_with_budget(added_or, runs, timeout_s, mode="minus")
        else:
            word = exclusive_word_with_budget(runs, new, timeout_s)
    except RetaskError as e:
        return Feedback("language", f"language comparison skipped: {e.message}")
    run = None
    if word is not None:
        run = (_readable_word(ex, word, props, observations, focus) if ops == {"&"}
               else _readable_word(ex, word, props, observations, tag=focus))
    return Feedback("language", verdict_text(ops, run))


def verdict_text(ops: set[str], run: str | None) -> str:
    """Spot's language verdict in the operator's words: what the edit does to the set of behaviours the task
    accepts, and one run (``run``, a readable lasso word; None: the languages are equal) that shows it."""
    if run is None:
        return ("Spot: the new task accepts exactly the same behaviours as the running one (judged on its "
                "propositions): the edit changes no run's verdict")
    if ops == {"&"}:  # the running spec's literals are noise here: it accepted the run either way
        return ("Spot: the new task is stricter: it rejects some behaviours the running one accepted, for "
                f"example a run where {run}, whatever the running task's own obligations do")
    if ops == {"|"}:  # new = old | added: everything the old accepted stays accepted
        return ("Spot: the new task allows strictly more behaviours: it accepts everything the running one "
                f"did, and also runs it rejected, for example one where {run}")
    return ("Spot: the new task and the running one disagree on some behaviours, for example a run where "
            f"{run}: one of them accepts it, the other does not")


def inherit_pending(ex, prepared: Prepared, run, old_triggers: dict) -> list[str]:
    """A disjunct added after its trigger fired would otherwise be vacuously true (its trigger never rose
    for it) and the most robust thing to follow would be to do nothing. So an alternative whose trigger
    is the same condition as a running trigger with pending obligations takes over that arming: same
    arming time, and its automaton replays the trigger. Returns the triggers' texts."""
    out = []
    for tr in prepared.triggers:
        for old in old_triggers.values():
            if old.cond != tr.cond:
                continue
            ots = ex.tstate[old.name]
            pending = [n for n, p in ex.props.items() if p.trigger == old.name
                       and ex.pstate[n].armed_at is not None and ex.pstate[n].met_at is None
                       and ex.pstate[n].violated_at is None]
            if not pending or ots.last_rise is None:
                continue
            ts = ex.tstate[tr.name]
            ts.prev, ts.last_rise = ots.prev, ots.last_rise
            for n, p in ex.props.items():
                if p.trigger == tr.name:
                    ex.pstate[n].armed_at = ots.last_rise
            # replay the rising edge in the new automaton: the trigger true, nothing met yet
            truth = {f"e_{e}": True for e in tr.events}
            for o in tr.observations:
                truth[o] = True
            for i, comp in enumerate(run.components):
                if any(n in comp.names for n in truth):
                    nxt = comp.aut.step(run.states[i], comp.mask(truth))
                    if nxt:
                        run.states[i] = nxt
            out.append(tr.text)
            break
    return out


def modify_prop(ex, ch: PiChange, fn, names: list[str]) -> None:
    """The paper's modifyProp: update predicate/bound in place, re-initialise the barrier; the automata
    stay as they are and an armed obligation keeps its arming time."""
    if ch.target == "trigger":
        for n in names:
            ex.observations[n] = replace(ex.observations[n], function=fn, text=format_formula(ch.new))
        return
    text = format_formula(ch.new)
    for n in names:
        p = ex.props[n]
        if isinstance(ch.new, A.Until):
            f = fn[0] if p.kind == "U-hold" else fn[1]
        else:
            f = fn
        ex.props[n] = replace(p, function=f, bound=ch.new.bound, text=text)
        ex.pstate[n].schedules.clear()


def apply(ex, pm: PreparedModification, t: float, dry_run: bool = False) -> ModifyResult:
    """Switch the prepared modification in (or, for dry_run, only report what would happen)."""
    t0 = time.perf_counter()
    ms = dict(pm.ms)
    if pm.version != ex.version:
        raise RetaskError("the running spec changed while this modification was prepared; submit it again",
                          kind="stale")
    new_text = format_spec(pm.new_spec)
    if pm.replace_all is not None:
        if not dry_run:
            _replace_all(ex, pm, t)
        ms["apply"] = (time.perf_counter() - t0) * 1e3
        ms["total"] = sum(v for k, v in ms.items() if k != "total")
        res = ModifyResult(True, ("replace",), None, (Feedback("replaced", "restarted with the new spec"),),
                           ms, new_text, t, dry_run)
        if not dry_run:
            _record(ex, res)
        return res
    mods = pm.mods
    kinds: list[str] = []
    feedback: list[Feedback] = []
    for add in mods.additions:
        k = "conjunction" if add.op == "&" else "disjunction"
        if k not in kinds:
            kinds.append(k)
    reach = _reachable_names(ex)
    rel = _relevance(ex, pm, reach)
    for ch, _fn, _names, relevant in rel:
        for k in ch.kinds:
            kk = "timing" if k == "timing" else "predicate"
            if kk not in kinds:
                kinds.append(kk)
        if not relevant:
            sugg = "& " + format_formula(_top_conjunct(pm.new_spec.formula, ch.new_path))
            feedback.append(Feedback(
                "no-longer-relevant",
                f"modification no longer relevant, add via conjunction: {ch.describe()} "
                "is not needed by any reachable transition (its obligation is already met)", sugg))
    if not mods.additions and not mods.changes:
        feedback.append(Feedback("no-change", "the new spec equals the running spec"))
    if dry_run:
        ms["apply"] = (time.perf_counter() - t0) * 1e3
        ms["total"] = sum(v for k, v in ms.items() if k != "total")
        return ModifyResult(True, tuple(kinds), mods, tuple(feedback), ms, new_text, t, True)
    # additions in the order findMods gives (innermost first)
    tp = time.perf_counter()
    before_props, before_triggers = set(ex.props), set(ex.triggers)  # only these move to Psi_new's places
    for add, prepared, comps in pm.additions:
        old_triggers = dict(ex.triggers)
        ex.register(prepared, t)
        if add.op == "&":
            intersect_b(ex.runs, comps[0])
        else:
            from core.runtime import Run

            for d in comps:
                run = Run(list(d), [frozenset([c.aut.initial]) for c in d], f"B{len(ex.runs)}")
                inherited = inherit_pending(ex, prepared, run, old_triggers)
                if inherited:
                    feedback.append(Feedback("inherited", "the new alternative takes over the pending "
                                             + ", ".join(inherited) + " (armed before this modification)"))
                ex.runs.append(run)
            ex._committed = False
    ms["product"] = (time.perf_counter() - tp) * 1e3
    for ch, fn, names, relevant in rel:
        if relevant:
            modify_prop(ex, ch, fn, names)
    # Psi := Psi_new : remap the places of existing propositions and triggers
    pmap = dict(mods.path_map)
    for n, p in list(ex.props.items()):
        if p.path in pmap and n in before_props:
            ex.props[n] = replace(p, path=pmap[p.path])
    for n, tr in list(ex.triggers.items()):
        if tr.path in pmap and n in before_triggers:
            ex.triggers[n] = replace(tr, path=pmap[tr.path])
    ex.spec = A.Spec(pm.new_spec.lets, pm.new_spec.formula, pm.new_spec.source)
    ex.scope = pm.scope
    ex.version += 1
    ms["apply"] = (time.perf_counter() - t0) * 1e3 - ms["product"]
    ms["total"] = sum(v for k, v in ms.items() if k != "total")
    if not feedback:
        feedback.append(Feedback("applied", ", ".join(kinds)))
    res = ModifyResult(True, tuple(kinds), mods, tuple(feedback), ms, new_text, t, False)
    _record(ex, res)
    return res


def _replace_all(ex, pm: PreparedModification, t: float) -> None:
    from core.runtime import Run

    prepared, comps = pm.replace_all
    ex.props.clear()
    ex.pstate.clear()
    ex.observations.clear()
    ex.triggers.clear()
    ex.tstate.clear()
    ex.register(prepared, t)
    ex.runs = [Run(list(d), [frozenset([c.aut.initial]) for c in d], f"B{i}") for i, d in enumerate(comps)]
    ex._committed = False
    ex.spec = pm.new_spec
    ex.scope = pm.scope
    ex.version += 1


def _record(ex, res: ModifyResult) -> None:
    ex.history.append(res)
    if len(ex.history) > ex.options.history_limit:
        del ex.history[: len(ex.history) - ex.options.history_limit]
