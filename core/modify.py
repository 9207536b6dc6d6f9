"""Online modifications (the paper's Algo. 2): modify, with intersectB, modifyProp and the disjunction rule.

Grammar: Psi_new ::= Psi | Psi_new | Psi' | Psi_new & Psi' | Psi_{mu->mu'} | Psi_{[a,b]->[a',b']}.
The operator gives Psi_new as full text, or the shorthands ``& Psi'`` / ``| Psi'``. Which modifications
Psi_new is comes from findMods (core.findmods, a pure AST diff); this module turns them into a prepared
modification and switches it into the running task's state (core.taskstate) through that state's methods.

Work is split so Spot never runs under the control loop's lock: ``prepare`` parses, matches and
translates (it mutates nothing but the name allocator); ``apply`` switches at a step boundary, from the
states reached then. Neither knows the executor: core.runtime composes them with the step-budget check
and the modification history.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from core import ast as A
from core.automata import LassoWord, exclusive_word_with_budget
from core.errors import RetaskError, SpecError
from core.findmods import Addition, FoundMods, PiChange, changed_lets, find_mods, shorthand
from core.parse import parse
from core.predicates import Scope
from core.prep import Prepared, prep_spec, state_function
from core.printer import format_formula, format_spec
from core.taskstate import Component, Run, TaskState
from core.vocabulary import Vocabulary

Translate = Callable[[Prepared, dict, "float | None"], list[list[Component]]]
"""Spot translation of a prepared formula's conjuncts under the modification's one ``deadline``
(``time.monotonic()``), adding its time to ``ms["translate"]``."""

# ---------------------------------------------------------------- values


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
        """The result as JSON values, printed once per result (the session's record, the log, the reply and
        every snapshot's history share it): a shallow copy of one dict; do not mutate what it holds."""
        d = self.__dict__.get("_dict")
        if d is None:
            d = {"ok": self.ok, "kinds": list(self.kinds), "mods": self.mods.to_dict() if self.mods else None,
                 "feedback": [f.to_dict() for f in self.feedback],
                 "ms": {k: round(v, 3) for k, v in self.ms.items()}, "spec": self.spec_text,
                 "t": round(self.t, 6), "dry_run": self.dry_run}
            object.__setattr__(self, "_dict", d)  # not a field: equality, replace() and repr leave it out
        return dict(d)


@dataclass(frozen=True)
class PreparedModification:
    """Everything Spot and the compiler had to do, ready to switch in at a step boundary."""

    version: int
    new_spec: A.Spec
    spec_text: str
    """``new_spec`` printed (off the loop: the task keeps it for its new version)."""
    scope: Scope
    mods: FoundMods | None
    additions: tuple[tuple[Addition, Prepared, list], ...]
    changes: tuple[tuple[PiChange, object], ...]
    replace_all: tuple[Prepared, list] | None
    ms: dict = field(default_factory=dict)

    @property
    def bounds_only(self) -> bool:
        """Only timing bounds change: every per-step computation stays what the running loop already does."""
        return (self.replace_all is None and not self.additions
                and all(ch.kinds == ("timing",) for ch, _fn in self.changes))




# ---------------------------------------------------------------- prepare (off the loop)


def _parse_new(cur: A.Spec, vocab: Vocabulary, text: str) -> tuple[A.Spec, FoundMods | None]:
    """Psi_new from the operator's text; for the shorthand ``& Psi'`` / ``| Psi'`` also findMods' result,
    which its construction already knows (None: a full spec, for findMods to match)."""
    stripped = text.lstrip()
    if stripped[:1] not in ("&", "|"):
        return parse(text, vocab, source="<modification>", base=cur.source), None
    op = stripped[0]
    i = text.index(op)
    # the operator blanked, not cut: error positions stay those of the operator's text; the running
    # spec's lets (parsed) stay usable in the added part
    add = parse(text[:i] + " " + text[i + 1:], vocab, source="<modification>", lets=cur.lets)
    formula, mods = shorthand(cur.formula, op, add.formula)
    return A.Spec(cur.lets + add.lets, formula, text), mods


def _let_changes(task: TaskState, vocab: Vocabulary, new: A.Spec, shorthand_op: bool) -> tuple[Scope, frozenset[str]]:
    """The new spec's scope and the lets whose meaning it changes (a predicate change of every proposition
    reading them, core.findmods). Why the shorthand refuses one: ``& Psi'`` adds Psi'; a let redefined in
    it would silently change what the running propositions mean (and what the monitor reads), so it is a
    located error asking for the full spec, where the change is explicit."""
    if new.lets == task.spec.lets and task.scope.vocab is vocab:  # the same lets in force: the same scope
        return task.scope, frozenset()
    scope = Scope.for_spec(new, vocab)
    changed = changed_lets(task.scope.lets, scope.lets)
    redefined = changed & task.scope.lets.keys()  # a new name cannot be read by the running propositions
    if shorthand_op and redefined:
        lt = next((lt for lt in new.lets if lt.name in redefined and lt.pos is not None), None)
        name = lt.name if lt else sorted(redefined)[0]
        raise SpecError(f"'{name}' is already defined in the running spec; '& ...' / '| ...' only adds: to "
                        "redefine it, send the whole spec with the new 'let' (a predicate change of every "
                        "proposition that reads it)", line=lt.pos.line if lt else None,
                        column=lt.pos.column if lt else None, kind="let", source="<modification>")
    return scope, changed


def _functions(changes: tuple[PiChange, ...], scope: Scope, same_lets: bool) -> tuple[tuple[PiChange, object], ...]:
    """Each pi change with its compiled new state function (a pair, hold then reach, for an Until); None for
    a change of bounds only under the running lets (its propositions keep the functions they have)."""
    out = []
    cache: dict = {}  # one compile per predicate of the modification
    for ch in changes:
        if same_lets and ch.kinds == ("timing",):
            fn = None
        elif ch.target != "temporal":
            fn = state_function(ch.new, scope, cache)
        elif isinstance(ch.new, A.Until):
            fn = (state_function(ch.new.left, scope, cache), state_function(ch.new.right, scope, cache))
        else:
            fn = state_function(ch.new.body, scope, cache)
        out.append((ch, fn))
    return tuple(out)


def prepare(task: TaskState, vocab: Vocabulary, text: str, translate: Translate, *, max_propositions: int,
            timeout_s: float, replace_spec: bool = False) -> PreparedModification:
    """Parse, findMods and translate a modification of ``task``; mutates nothing (safe off the control loop).
    ``timeout_s`` is Spot's budget for the whole modification, ``max_propositions`` the task's cap."""
    if not isinstance(text, str):
        raise RetaskError("a modification must be spec text", kind="type")
    ms: dict = {}
    t0 = time.perf_counter()
    version, cur = task.version, task.spec
    new_spec, mods = _parse_new(cur, vocab, text)
    if replace_spec:
        scope = Scope.for_spec(new_spec, vocab)
    else:
        scope, changed = _let_changes(task, vocab, new_spec, mods is not None)
    if replace_spec:
        ms["find"] = (time.perf_counter() - t0) * 1e3
        prepared = prep_spec(new_spec.formula, scope, task.alloc)
        task.check_size(len(prepared.props) + len(prepared.observations), max_propositions, kept=0)
        comps = translate(prepared, ms, None)  # None: the budget runs from the call
        return PreparedModification(version, new_spec, format_spec(new_spec), scope, None, (), (), (prepared, comps),
                                    ms)
    if mods is None:
        mods = find_mods(cur.formula, new_spec.formula, text, lets=changed)
    ms["find"] = (time.perf_counter() - t0) * 1e3
    preps = [(add, prep_spec(add.formula, scope, task.alloc, base_path=add.path, split_or=add.op == "|"))
             for add in mods.additions]
    task.check_size(sum(len(p.props) + len(p.observations) for _, p in preps), max_propositions)
    deadline = time.monotonic() + timeout_s  # one Spot budget for the whole modification
    additions = tuple((add, prepared, translate(prepared, ms, deadline)) for add, prepared in preps)
    ms.setdefault("translate", 0.0)
    same_lets = scope.lets == task.scope.lets  # a new spec let may shadow a vocabulary one a predicate uses
    return PreparedModification(version, new_spec, format_spec(new_spec), scope, mods, additions,
                                _functions(mods.changes, scope, same_lets), None, ms)


# ---------------------------------------------------------------- apply (at a step boundary)


def _top_conjunct(formula: A.Spec_, path: A.Path) -> A.Spec_:
    """The top-level conjunct (below any and/or) that contains ``path``: what to add by conjunction."""
    node = formula
    for i in path:
        if not isinstance(node, (A.SpecAnd, A.SpecOr)):
            break
        node = node.args[i]
    return node


def _relevance(task: TaskState, pm: PreparedModification) -> list[tuple[PiChange, object, list[str], bool]]:
    """For each pi change: the names it affects and whether a forward-reachable edge still needs them."""
    out = []
    for ch, fn in pm.changes:
        if ch.target == "temporal":
            names = task.props_at(ch.old_path)
        else:
            trig = [tr for tr in task.triggers.values() if tr.path == ch.old_path]
            names = [trig[0].observations[ch.index]] if trig else []
        relevant = task.reaches(names)
        out.append((ch, fn, names, relevant))
    return out


def _assess(pm: PreparedModification, rel: list) -> tuple[list[str], list[Feedback]]:
    """The modification's kinds (in findMods' order) and the feedback known before switching."""
    kinds: list[str] = []
    feedback: list[Feedback] = []
    for add in pm.mods.additions:
        k = "conjunction" if add.op == "&" else "disjunction"
        if k not in kinds:
            kinds.append(k)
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
    if not pm.mods.additions and not pm.mods.changes:
        feedback.append(Feedback("no-change", "the new spec equals the running spec"))
    return kinds, feedback


def inherit_pending(task: TaskState, prepared: Prepared, run: Run, old_triggers: dict) -> list[str]:
    """A disjunct added after its trigger fired would otherwise be vacuously true (its trigger never rose
    for it) and the most robust thing to follow would be to do nothing. So an alternative whose trigger
    is the same condition as a running trigger with pending obligations takes over that arming: same
    arming time, and its automaton replays the trigger. Returns the triggers' texts."""
    out = []
    for tr in prepared.triggers:
        for old in old_triggers.values():
            if old.cond != tr.cond or task.tstate[old.name].last_rise is None or not task.pending(old.name):
                continue
            task.inherit_arming(old.name, tr, run)
            out.append(tr.text)
            break
    return out


def _add(task: TaskState, pm: PreparedModification, t: float) -> list[Feedback]:
    """The additions in the order findMods gives (innermost first): a conjunction joins every run (intersectB),
    a disjunction adds runs, which may inherit a pending arming."""
    feedback: list[Feedback] = []
    for add, prepared, comps in pm.additions:
        old_triggers = dict(task.triggers)
        task.register(prepared, t)
        if add.op == "&":
            task.intersect_b(comps[0])
            continue
        for d in comps:
            inherited = inherit_pending(task, prepared, task.add_run(d), old_triggers)
            if inherited:
                feedback.append(Feedback("inherited", "the new alternative takes over the pending "
                                         + ", ".join(inherited) + " (armed before this modification)"))
    return feedback


def modify_prop(task: TaskState, ch: PiChange, fn, names: list[str]) -> None:
    """The paper's modifyProp: update predicate/bound in place, re-initialise the barrier; the automata
    stay as they are and an armed obligation keeps its arming time."""
    text = format_formula(ch.new)
    if ch.target == "trigger":
        for n in names:
            task.change_observation(n, fn, text)
        return
    for n in names:
        if fn is None:  # bounds only: the predicate, and so its compiled function, is the running one
            f = task.props[n].function
        else:
            f = (fn[0] if task.props[n].kind == "U-hold" else fn[1]) if isinstance(ch.new, A.Until) else fn
        task.change_prop(n, f, ch.new.bound, text)


def _finish(ms: dict, t0: float, minus: float = 0.0) -> dict:
    ms["apply"] = (time.perf_counter() - t0) * 1e3 - minus
    ms["total"] = sum(v for k, v in ms.items() if k != "total")
    return ms


def apply(task: TaskState, pm: PreparedModification, t: float, dry_run: bool = False) -> ModifyResult:
    """Switch the prepared modification into ``task`` at time ``t`` (or, for dry_run, only report what would
    happen); RetaskError(kind="stale") if the task's spec moved on since it was prepared."""
    t0 = time.perf_counter()
    ms = dict(pm.ms)
    if pm.version != task.version:
        raise RetaskError("the running spec changed while this modification was prepared; submit it again",
                          kind="stale")
    new_text = pm.spec_text
    if pm.replace_all is not None:
        if not dry_run:
            task.restart(pm.new_spec, new_text, pm.scope, *pm.replace_all, t)
        return ModifyResult(True, ("replace",), None, (Feedback("replaced", "restarted with the new spec"),),
                            _finish(ms, t0), new_text, t, dry_run)
    rel = _relevance(task, pm)
    kinds, feedback = _assess(pm, rel)
    if dry_run:
        return ModifyResult(True, tuple(kinds), pm.mods, tuple(feedback), _finish(ms, t0), new_text, t, True)
    tp = time.perf_counter()
    before_props, before_triggers = set(task.props), set(task.triggers)  # only these move to Psi_new's places
    feedback += _add(task, pm, t)
    ms["product"] = (time.perf_counter() - tp) * 1e3
    for ch, fn, names, relevant in rel:
        if relevant:
            modify_prop(task, ch, fn, names)
    task.switch(pm.new_spec, new_text, pm.scope, dict(pm.mods.path_map), before_props, before_triggers)
    if not feedback:
        feedback.append(Feedback("applied", ", ".join(kinds)))
    return ModifyResult(True, tuple(kinds), pm.mods, tuple(feedback), _finish(ms, t0, ms["product"]), new_text, t,
                        False)


# ---------------------------------------------------------------- explain (Spot's verdict, dry runs)


DISJ_COMPARE_MAX = 4
"""Largest number of components a language comparison against several running automata is attempted for
(one running automaton is compared conjunct by conjunct, which stays cheap)."""


def _readable_word(word: LassoWord, props: dict, observations: dict, focus: set[str] | None = None,
                   tag: set[str] | None = None) -> str:
    """Spot's lasso word over abstract APs (its letters, ``core.automata.LassoWord``), in the operator's
    terms: "first …; then …; from then on, at every step: …" (with a cycle of several letters: "repeating:
    …"). Inside the repeating part a reach obligation not met is *never* met. With ``focus``, only the
    literals over those APs (the added part's), the rest being whatever the running spec does."""

    def lit(name: str, value: bool, forever: bool) -> str:
        neg = not value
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

    def letter(literals: tuple[tuple[str, bool], ...], forever: bool = False) -> str:
        seen: list[str] = []
        for name, value in literals:
            if focus is not None and name not in focus:
                continue
            r = lit(name, value, forever)
            if r not in seen:
                seen.append(r)
        return ", ".join(seen) or "anything"

    out = [("first: " if not i else "then: ") + letter(step) for i, step in enumerate(word.prefix)]
    parts = [letter(p, forever=True) for p in word.cycle]
    if len(parts) == 1:
        out.append(f"{'from then on, at every step' if out else 'at every step'}: {parts[0]}")
    elif parts:
        out.append(f"{'from then on, ' if out else ''}repeating: " + "; ".join(parts))
    return "; ".join(out)


def explain(task: TaskState, pm: PreparedModification, timeout_s: float = 2.0) -> Feedback | None:
    """Spot's verdict on what an addition changes: a behaviour that the old spec and the new one disagree on
    (``exclusive_word``), computed in the helper process so it can neither stall nor outlast the budget."""
    if pm.replace_all is not None or not pm.additions:
        return None
    runs = [[c.conj.ltl for c in run.components] for run in task.runs]
    new = [list(r) for r in runs]
    props = dict(task.props)
    observations = dict(task.observations)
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
        run = (_readable_word(word, props, observations, focus) if ops == {"&"}
               else _readable_word(word, props, observations, tag=focus))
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
