"""The running task's state: the one owner of everything a control step or a modification changes.

What it holds: the spec and its scope with a ``version``; the prepared propositions, observations and
triggers with their mutable state (``pstate``, ``tstate``, ``obs_truth``); the list B of running automata
(``runs``, each an implicit product of translated components with current states); the name allocator;
and whether the ``commit`` disjunction method has committed. ``core.runtime`` steps it (observe, judge,
advance, activate) and ``core.modify`` changes it (register, intersect_b, add_run, change_prop, switch,
restart); neither writes its fields directly. The invariants its methods keep:

- every proposition has one ``PropState`` and every trigger one ``TriggerState`` (same keys);
- every run holds one current state set per component; a component added to a run starts at its
  automaton's initial state;
- ``version`` goes up by one whenever the spec changes (a prepared modification is valid for one version);
- ``committed`` is true only after the commit method dropped all runs but one; a new run clears it;
- a rising trigger edge arms a new instance of its propositions (G(alpha -> Psi) requires Psi at every
  edge): an instance still open is kept and binds first (the new one is queued behind it, ``queued``); a
  decided one is replaced by a fresh obligation, keeping the violation count; an instance decided while
  later ones are queued hands over to the next (``closed`` records it, its violation is counted);
- a proposition whose predicate or bound changes, or that becomes active, re-initialises its barriers;
- ``copy()`` shares what is immutable (spec, automata, compiled propositions, the allocator, so names stay
  unique over every copy) and owns every mutable part, so stepping or modifying a copy never touches this.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from core import ast as A
from core.automata import Automaton
from core.clock import in_window, past
from core.errors import RetaskError
from core.predicates import Scope
from core.prep import ConjunctLTL, NameAllocator, Path, Prepared, Proposition, StateFunction, TriggerDef
from core.printer import format_spec


class Component:
    """One translated conjunct: a canonical Spot automaton plus the real names of its APs."""

    def __init__(self, aut: Automaton, conj: ConjunctLTL):
        self.aut = aut
        self.conj = conj
        self.names = tuple(conj.names[int(a[1:])] for a in aut.aps)  # Spot's AP c<i> is conj.names[i]
        """The real name of each of the automaton's APs, in its order (bit i of a mask is names[i])."""
        self.bits = tuple((1 << i, n) for i, n in enumerate(self.names))
        self.unc_mask = sum(b for b, n in self.bits if not n.startswith("p"))
        self.props = tuple(n for n in self.names if n.startswith("p"))
        self._required: dict[tuple[int, int], tuple[str, ...]] = {}

    def mask(self, truth: dict[str, bool]) -> int:
        m = 0
        for b, n in self.bits:
            if truth.get(n, False):
                m |= b
        return m

    def required(self, e) -> tuple[str, ...]:
        key = (e.pos, e.neg)
        r = self._required.get(key)
        if r is None:
            ctrl = e.pos & ~self.unc_mask
            r = tuple(n for b, n in self.bits if ctrl & b)
            self._required[key] = r
        return r

    def reachable_names(self, states: frozenset[int]) -> frozenset[str]:
        """Real names of APs that appear (with either sign) on an edge reachable from ``states``."""
        m = self.aut.reachable_mask(states)
        return frozenset(n for b, n in self.bits if m & b)


@dataclass
class Run:
    """One automaton of the paper's list B: an implicit product of components with current states."""

    components: list[Component]
    states: list[frozenset[int]]
    label: str

    @classmethod
    def start(cls, components: list[Component], label: str) -> Run:
        """A run of ``components``, each at its automaton's initial state."""
        return cls(list(components), [frozenset([c.aut.initial]) for c in components], label)

    def copy(self) -> Run:
        return Run(list(self.components), list(self.states), self.label)

    def step(self, truth: dict[str, bool], only: frozenset[str] | None = None) -> None:
        """Advance every component on the valuation ``truth`` (with ``only``: the components reading one of
        those names); a component with no enabled edge keeps its states."""
        for i, comp in enumerate(self.components):
            if only is not None and not any(n in only for n in comp.names):
                continue
            nxt = comp.aut.step(self.states[i], comp.mask(truth))
            if nxt:
                self.states[i] = nxt


@dataclass
class PropState:
    armed_at: float | None = None
    met_at: float | None = None
    violated_at: float | None = None
    truth: bool = False
    active: bool = False
    schedules: dict = field(default_factory=dict)
    violations: int = 0
    """Violations of earlier armings (a re-arm starts a fresh obligation but the record stays)."""
    queued: tuple[float, ...] = ()
    """Arming times of later instances still open, oldest first: the fields above are the oldest open
    instance's (the binding one: its deadline comes first), these wait behind it."""
    closed: tuple[tuple[float, float | None, float | None], ...] = ()
    """(armed_at, met_at, violated_at) of instances decided while a later one was queued (the last
    ``MAX_CLOSED``); cleared by a fresh arming."""

    def copy(self) -> PropState:
        return replace(self, schedules=dict(self.schedules))

    @property
    def missed(self) -> bool:
        """This instance or an earlier one it took over from was violated."""
        return self.violated_at is not None or any(v is not None for _a, _m, v in self.closed)

    def fate(self, armed_at: float) -> tuple[float | None, float | None] | None:
        """(met_at, violated_at) of the instance armed at ``armed_at`` once decided; None while it is open
        (or unknown here)."""
        if self.armed_at is not None and abs(self.armed_at - armed_at) <= 1e-9:
            decided = self.met_at is not None or self.violated_at is not None
            return (self.met_at, self.violated_at) if decided else None
        for a, m, v in self.closed:
            if abs(a - armed_at) <= 1e-9:
                return m, v
        return None


MAX_CLOSED = 32
"""Decided instances a proposition remembers while later ones run (their violations are counted anyway)."""


def _next_instance(st: PropState) -> PropState:
    """The binding instance is decided and a later one is queued: that one binds now (fresh barriers)."""
    closed = (*st.closed, (st.armed_at, st.met_at, st.violated_at))[-MAX_CLOSED:]
    return PropState(armed_at=st.queued[0], queued=st.queued[1:], closed=closed, active=st.active,
                     violations=st.violations + (st.violated_at is not None))


@dataclass
class TriggerState:
    prev: bool = False
    last_rise: float | None = None


@dataclass(frozen=True)
class PropStatus:
    name: str
    text: str
    kind: str
    armed_at: float | None
    window: tuple[float, float] | None
    deadline: float | None
    robustness: float
    slack: float | None
    active: bool
    met_at: float | None
    truth: bool
    violated: bool
    score: float | None = None
    """The robustness pickT ranks by: h for a proposition that holds, else its time slack (None: unbounded)."""
    queued: tuple[tuple[float, float], ...] = ()
    """(armed_at, deadline) of later instances still open behind this one (a trigger that fired again)."""
    lost: str | None = None
    """Why the executor gave this obligation up (``Executor.lost``): no barrier, no pull; None: pursued."""

    def to_dict(self) -> dict:
        def f(v):
            if v is None:
                return None
            return None if not math.isfinite(v) else round(v, 6)

        return {
            "name": self.name, "text": self.text, "kind": self.kind, "armed_at": f(self.armed_at),
            "window": None if self.window is None else [f(self.window[0]), f(self.window[1])],
            "deadline": f(self.deadline), "robustness": f(self.robustness), "slack": f(self.slack),
            "active": self.active, "met_at": f(self.met_at), "truth": self.truth, "violated": self.violated,
            "score": f(self.score), "queued": [[f(a), f(d)] for a, d in self.queued], "lost": self.lost,
        }


def _changed(record, **fields):
    """``dataclasses.replace`` of a frozen record without ``__post_init__`` (a proposition, an observation):
    a tenth of its cost (~10 us each), which was a third of applying a change of one bound."""
    new = object.__new__(type(record))
    new.__dict__.update(record.__dict__)
    new.__dict__.update(fields)
    return new


def window(p: Proposition, st: PropState) -> tuple[float, float] | None:
    """The absolute window of an armed proposition (None while unarmed); a U's hold side runs from the
    arming to the bound's end."""
    if st.armed_at is None:
        return None
    if p.kind == "U-hold":
        return (st.armed_at, st.armed_at + p.bound.hi)
    return (st.armed_at + p.bound.lo, st.armed_at + p.bound.hi)


class TaskState:
    """See the module docstring: the running task's mutable state and the methods that keep its invariants."""

    def __init__(self, spec: A.Spec, scope: Scope, alloc: NameAllocator | None = None):
        self.spec = spec
        self.scope = scope
        self.spec_text = format_spec(spec)
        """``spec`` as text, printed once per version (telemetry and snapshots read it every step)."""
        self.alloc = NameAllocator() if alloc is None else alloc
        self.version = 0
        self.props: dict[str, Proposition] = {}
        self.pstate: dict[str, PropState] = {}
        self.observations: dict = {}
        self.triggers: dict[str, TriggerDef] = {}
        self.tstate: dict[str, TriggerState] = {}
        self.obs_truth: dict[str, bool] = {}
        self.runs: list[Run] = []
        self.committed = False

    def copy(self) -> TaskState:
        c = TaskState.__new__(TaskState)
        c.__dict__.update(self.__dict__)
        c.props, c.observations, c.triggers = dict(self.props), dict(self.observations), dict(self.triggers)
        c.pstate = {n: st.copy() for n, st in self.pstate.items()}
        c.tstate = {n: replace(ts) for n, ts in self.tstate.items()}
        c.obs_truth = dict(self.obs_truth)
        c.runs = [r.copy() for r in self.runs]
        return c

    # ------------------------------------------------------------ queries

    def size(self) -> int:
        """Controlled plus observed propositions (what the per-task cap counts)."""
        return len(self.props) + len(self.observations)

    def check_size(self, new: int, cap: int, kept: int | None = None) -> None:
        """Refuse a task above ``cap`` propositions (``new`` added to ``kept`` existing ones, default all of
        this task's), before any Spot work is spent on it."""
        kept = self.size() if kept is None else kept
        if kept + new > cap:
            raise RetaskError(f"the task would have {kept + new} propositions ({new} new), over the cap of {cap} "
                              "per task (each costs work in every control step); split it or replace the spec",
                              kind="budget")

    def run_props(self, run: Run) -> set[str]:
        return {n for c in run.components for n in c.props}

    def satisfied(self) -> bool:
        """Some run has no violated obligation (now or in an earlier arming)."""
        for run in self.runs:
            if not any(self.pstate[n].missed or self.pstate[n].violations for n in self.run_props(run)):
                return True
        return False

    def reachable_names(self) -> frozenset[str]:
        """Names of APs on an edge reachable from the current states of some run."""
        out: set[str] = set()
        for run in self.runs:
            for c, s in zip(run.components, run.states):
                out |= c.reachable_names(s)
        return frozenset(out)

    def reaches(self, names: list[str]) -> bool:
        """Whether some of ``names`` is on an edge reachable from the current states of some run (what
        ``reachable_names`` would contain, without building it)."""
        want = set(names)
        for run in self.runs:
            for c, s in zip(run.components, run.states):
                m = c.aut.reachable_mask(s)
                if any(m & b for b, n in c.bits if n in want):
                    return True
        return False

    def props_at(self, path: Path) -> list[str]:
        return [n for n, p in self.props.items() if p.path == path]

    def open_armings(self, trigger: str) -> list[float]:
        """Arming times of the instances of ``trigger`` some proposition of which is still open, oldest first."""
        times: set[float] = set()
        for n, p in self.props.items():
            if p.trigger == trigger and self._open(n):
                st = self.pstate[n]
                times.add(st.armed_at)
                times.update(st.queued)
        return sorted(times)

    def pending(self, trigger: str) -> list[str]:
        """Armed, undecided obligations under ``trigger``."""
        return [n for n, p in self.props.items() if p.trigger == trigger
                and self.pstate[n].armed_at is not None and self.pstate[n].met_at is None
                and self.pstate[n].violated_at is None]

    # ------------------------------------------------------------ one control step

    def observe(self, t: float, x: np.ndarray, env: np.ndarray, events: frozenset[str],
                truth: dict[str, bool]) -> None:
        """Observed trigger predicates (into ``truth``) and triggers' rising edges, which re-arm."""
        obs_truth = self.obs_truth
        for name, o in self.observations.items():
            # hysteresis: an observed predicate turns true at h >= 0 but false only below -band, so a
            # robot that stops on a boundary does not re-arm the triggers it feeds every other step
            h = o.function.robustness(x, env)
            v = h >= (-o.band if obs_truth.get(name, False) else 0.0)
            obs_truth[name] = v
            truth[name] = v
        for tname, tr in self.triggers.items():
            ts = self.tstate[tname]
            v = _eval_cond(tr.cond, events, tr.observations, obs_truth, [0])
            if v and not ts.prev:
                ts.last_rise = t
                self._arm(tname, t)
            ts.prev = v

    def _open(self, name: str) -> bool:
        """The proposition's binding instance is armed and undecided (a U's hold side: its reach side's)."""
        p = self.props[name]
        st = self.pstate[p.partner if p.kind == "U-hold" else name]
        return st.armed_at is not None and st.met_at is None and st.violated_at is None

    def _arm(self, trigger: str, t: float) -> None:
        """A rising edge at ``t``: a new instance of every proposition under ``trigger``. G(alpha -> Psi)
        requires Psi at every edge, so an instance still open is not given up: it keeps binding and the new
        one is queued behind it (meeting an F inside both windows meets both); a decided one is replaced."""
        names = [n for n, p in self.props.items() if p.trigger == trigger]
        still_open = {n for n in names if self._open(n)}
        for pname in names:
            old = self.pstate[pname]
            if pname in still_open:
                old.queued = (*old.queued, t)
            else:
                self.pstate[pname] = PropState(armed_at=t, violations=old.violations + (old.violated_at is not None))

    def judge(self, t: float, x: np.ndarray, env: np.ndarray, truth: dict[str, bool]
              ) -> tuple[dict[str, float], dict[str, tuple], dict[str, tuple[float, float] | None]]:
        """Window semantics: robustness, the attaining clause and the window of every proposition (valid for the
        rest of the step: only a trigger's edge re-arms), met/violated decided, the propositions' truth written
        into ``truth``. F obligations latch once met. Window ends compare by ``core.clock`` (ends included).
        An instance decided while later ones are queued hands over at once: the next is judged on the same
        sample (an F met inside both windows meets both), so the binding instance is always the oldest open
        one, and a proposition is true for its automaton only when every instance armed so far is met."""
        rob: dict[str, float] = {}
        clauses: dict[str, tuple] = {}
        windows: dict[str, tuple[float, float] | None] = {}
        pstate = self.pstate
        for name, p in self.props.items():
            h, clauses[name] = p.function.best(x, env)
            rob[name] = h
            if p.kind in ("F", "U-reach"):
                while not self._judge_reach(p, pstate[name], t, h):
                    pstate[name] = _next_instance(pstate[name])
        for name, p in self.props.items():  # after every F: a U's hold side reads its reach side's outcome
            if p.kind == "G":
                while not self._judge_hold(p, pstate[name], t, rob[name]):
                    pstate[name] = _next_instance(pstate[name])
            elif p.kind == "U-hold":
                self._judge_until_hold(name, p, t, rob[name])
        for name, st in pstate.items():
            truth[name] = st.truth
            windows[name] = window(self.props[name], st)
        return rob, clauses, windows

    @staticmethod
    def _judge_reach(p: Proposition, st: PropState, t: float, h: float) -> bool:
        """An F (or a U's reach side) on one sample; False when it was decided and a queued instance takes over."""
        w = window(p, st)
        if st.met_at is None and w is not None and in_window(t, w[0], w[1]) and h >= 0.0:
            st.met_at = t
        if st.met_at is None and w is not None and past(t, w[1]) and st.violated_at is None:
            st.violated_at = t
        st.truth = st.met_at is not None
        return not st.queued or (st.met_at is None and st.violated_at is None)

    @staticmethod
    def _judge_hold(p: Proposition, st: PropState, t: float, h: float) -> bool:
        """A G on one sample (held once past its window); False when decided with a queued instance behind.
        While the binding window is not over it contains every later window that contains t (same length,
        later start), so judging the binding instance judges them all."""
        w = window(p, st)
        if st.met_at is None and st.violated_at is None and w is not None and past(t, w[1]):
            st.met_at = t  # held through its window: decided (a later bound change does not reopen it)
        inside = st.met_at is None and w is not None and in_window(t, w[0], w[1])
        st.truth = (not inside) or h >= 0.0
        if inside and h < 0.0 and st.violated_at is None:
            st.violated_at = t
        return not st.queued or (st.met_at is None and st.violated_at is None)

    def _judge_until_hold(self, name: str, p: Proposition, t: float, h: float) -> None:
        """A U's hold side follows its reach side's instance (the U is decided by its reach side), then must
        hold from the arming until the reach side is met."""
        partner = self.pstate[p.partner]
        st = self.pstate[name]
        while st.queued and st.armed_at is not None and partner.armed_at is not None and st.armed_at < partner.armed_at:
            st = self.pstate[name] = _next_instance(st)
        if partner.met_at is not None:
            st.truth = True
            return
        w = window(p, st)
        inside = w is not None and in_window(t, w[0], w[1])
        st.truth = (not inside) or h >= 0.0
        if inside and h < 0.0 and st.violated_at is None:
            st.violated_at = t

    def advance(self, truth: dict[str, bool]) -> None:
        """Step every automaton on the actual valuation."""
        for run in self.runs:
            run.step(truth)

    def commit(self, run: int) -> None:
        """The commit method: keep only ``run`` (now run 0)."""
        self.runs = [self.runs[run]]
        self.committed = True

    def schedule(self, name: str, key: object):
        """The barrier schedule of proposition ``name``'s literal ``key`` (None: not made since the last
        re-initialisation)."""
        return self.pstate[name].schedules.get(key)

    def set_schedule(self, name: str, key: object, sched: object) -> None:
        """Keep a schedule made for literal ``key`` until the proposition's barriers are re-initialised."""
        self.pstate[name].schedules[key] = sched

    def activate(self, active: set[str]) -> None:
        """Mark the propositions chosen this step; one that just became active starts fresh barriers."""
        for name, st in self.pstate.items():
            was = st.active
            st.active = name in active
            if st.active and not was:
                st.schedules.clear()

    # ------------------------------------------------------------ modifications (core.modify decides)

    def register(self, prepared: Prepared, t: float) -> None:
        """Add prepared propositions, observations and triggers; top-level ones are armed now."""
        for p in prepared.props:
            self.props[p.name] = p
            self.pstate[p.name] = PropState(armed_at=t if p.trigger is None else None)
        for o in prepared.observations:
            self.observations[o.name] = o
        for tr in prepared.triggers:
            self.triggers[tr.name] = tr
            self.tstate[tr.name] = TriggerState()

    def start(self, disjuncts: list[list[Component]]) -> None:
        """The list B from scratch: one run per disjunct, every component at its initial state."""
        self.runs = [Run.start(d, f"B{i}") for i, d in enumerate(disjuncts)]
        self.committed = False

    def intersect_b(self, comps: list[Component]) -> None:
        """The paper's intersectB: every running automaton x the new one, from the current states.

        The product is kept implicit (components with their own current states, the new one at its initial
        state): it has the same language as Spot's explicit product started from those states (tested), and
        costs nothing to build."""
        for run in self.runs:
            for c in comps:
                run.components.append(c)
                run.states.append(frozenset([c.aut.initial]))

    def add_run(self, comps: list[Component]) -> Run:
        """A new automaton in B (a disjunct), at its initial states; the commit method may choose again."""
        run = Run.start(comps, f"B{len(self.runs)}")
        self.runs.append(run)
        self.committed = False
        return run

    def inherit_arming(self, old: str, new: TriggerDef, run: Run) -> None:
        """The new trigger ``new`` takes over the arming of the running trigger ``old``: its open instances
        (the oldest binds, the later ones queued), and ``run`` replays the rising edge (the trigger true,
        nothing met yet)."""
        ots, ts = self.tstate[old], self.tstate[new.name]
        ts.prev, ts.last_rise = ots.prev, ots.last_rise
        times = self.open_armings(old) or [ots.last_rise]
        for n, p in self.props.items():
            if p.trigger == new.name:
                self.pstate[n].armed_at, self.pstate[n].queued = times[0], tuple(times[1:])
        truth = {f"e_{e}": True for e in new.events}
        for o in new.observations:
            truth[o] = True
        run.step(truth, only=frozenset(truth))

    def change_prop(self, name: str, function: StateFunction, bound: A.Bound, text: str) -> None:
        """modifyProp on one proposition: new predicate/bound in place, barriers re-initialised; its automata
        and its arming time stay."""
        self.props[name] = _changed(self.props[name], function=function, bound=bound, text=text)
        self.pstate[name].schedules.clear()

    def change_observation(self, name: str, function: StateFunction, text: str) -> None:
        self.observations[name] = _changed(self.observations[name], function=function, text=text)

    def switch(self, spec: A.Spec, text: str, scope: Scope, path_map: dict[Path, Path], props: set[str],
               triggers: set[str]) -> None:
        """Psi := Psi_new (``text``: it printed): the given (pre-existing) propositions and triggers move to
        their places in the new spec; a new version."""
        for n in props:
            p = self.props[n]
            new = path_map.get(p.path, p.path)
            if new != p.path:  # Why: most keep their place
                self.props[n] = _changed(p, path=new)
        for n in triggers:
            tr = self.triggers[n]
            new = path_map.get(tr.path, tr.path)
            if new != tr.path:
                self.triggers[n] = _changed(tr, path=new)
        self._new_version(spec, text, scope)

    def restart(self, spec: A.Spec, text: str, scope: Scope, prepared: Prepared, disjuncts: list[list[Component]],
                t: float) -> None:
        """Restart with a new spec (``text``: it printed; its obligations armed at ``t``); a new version."""
        for d in (self.props, self.pstate, self.observations, self.triggers, self.tstate):
            d.clear()
        self.register(prepared, t)
        self.start(disjuncts)
        self._new_version(spec, text, scope)

    def _new_version(self, spec: A.Spec, text: str, scope: Scope) -> None:
        self.spec, self.spec_text, self.scope = spec, text, scope
        self.version += 1


def _eval_cond(f: A.StateFormula, events: frozenset[str], obs: tuple[str, ...], obs_truth: dict[str, bool],
               idx: list[int]) -> bool:
    """A trigger condition's truth; its predicates are read from ``obs_truth`` in pre-order (``idx``)."""
    if isinstance(f, A.Event):
        return f.name in events
    if isinstance(f, A.Pred):
        name = obs[idx[0]]
        idx[0] += 1
        return obs_truth[name]
    if isinstance(f, A.Not):
        return not _eval_cond(f.arg, events, obs, obs_truth, idx)
    vals = [_eval_cond(a, events, obs, obs_truth, idx) for a in f.args]
    return all(vals) if isinstance(f, A.And) else any(vals)
