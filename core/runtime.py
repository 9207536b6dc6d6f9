"""The paper's Algo. 1: one ``Executor.step`` per control step, with online modifications between steps.

Per step: observe events and trigger predicates; arm obligations on rising edges; evaluate every
controlled proposition (window semantics); advance every automaton on the actual valuation; pickT per
automaton, chooseProps across the list B; generateControl from the chosen propositions' CBFs; and
preFailure. Deterministic for equal inputs (no randomness, no wall-clock dependence except step_ms).
"""

from __future__ import annotations

import copy
import math
import threading
import time
from collections.abc import Collection
from dataclasses import dataclass, field, replace

import numpy as np

from core import ast as A
from core import modify as _modify  # imported here, not on the first modification (~11 ms cold)
from core.automata import Automaton, start_budget_worker, translate, translate_all_with_budget
from core.barriers import Schedule, barrier_row, circulate, make_schedule, time_needed
from core.control import SLACK_TOL, BarrierQP, QPResult, generate_control
from core.errors import RetaskError
from core.model import Model, control_weights
from core.pick import BIG, PROGRESS_S, RunChoice, choose_props, pick_run
from core.predicates import Scope
from core.prefailure import Warning, WarningBoard, pre_failure
from core.prep import ConjunctLTL, NameAllocator, Prepared, Proposition, event_ap, prep_spec
from core.printer import format_spec
from core.vocabulary import Vocabulary

NOMINAL_GAIN = 1.0
SETTLE_S = 2.0


MIN_SPEED_SCALE = 0.1
"""The lowest speed limit an operator may set (10 % of the model's velocity bounds)."""


@dataclass(frozen=True)
class ExecutorOptions:
    """``translate_timeout_s``: Spot time per modification (all its new conjuncts together, in the helper
    process); ``max_states``: per translated conjunct. ``step_budget_ms``: CPU time one control step of a
    modified task may take, measured on a copy at the current state before switching (None: not checked);
    half the 50 ms control period leaves the rest to the simulator and the console. ``max_propositions``:
    controlled plus observed propositions per task (each costs per-step work; 1,408 of them ran the loop at
    3.3 Hz instead of 20 Hz)."""

    disjunction: str = "re-evaluate"  # or "commit" (the paper's two methods)
    translate_timeout_s: float = 5.0
    max_states: int = 20000
    history_limit: int = 1000
    step_budget_ms: float | None = 25.0
    max_propositions: int = 256
    speed_scale: float = 1.0
    """Fraction (0.1–1] of the model's velocity bounds the QP may use: the operator's speed limit. It scales
    u_min/u_max themselves, so the deadline predictions (time needed) slow down with the robot."""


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
            "score": f(self.score),
        }


@dataclass(frozen=True)
class BarrierStatus:
    """One barrier row of this step's QP: b = h - gamma(t) >= 0 for one literal of an active proposition.
    For a planar predicate, {x : h(x) >= gamma} is the current time-varying safe set the console draws."""

    prop: str
    pred: A.Pred
    sign: int
    h: float
    gamma: float
    qp_slack: float

    def to_dict(self) -> dict:
        from core.printer import format_formula

        return {"prop": self.prop, "pred": format_formula(self.pred), "sign": self.sign,
                "h": round(self.h, 6), "gamma": round(self.gamma, 6), "qp_slack": round(self.qp_slack, 6)}


@dataclass(frozen=True)
class StepResult:
    t: float
    u: np.ndarray
    followed: int
    active: tuple[PropStatus, ...]
    props: tuple[PropStatus, ...]
    warnings: tuple[Warning, ...]
    qp_status: str
    step_ms: float
    satisfied_so_far: bool
    states: tuple[tuple[tuple[int, ...], ...], ...]
    barriers: tuple[BarrierStatus, ...] = ()


def _warm_budget_worker() -> None:
    try:
        start_budget_worker()
    except Exception:  # noqa: BLE001 - a failed start is retried (and reported) by the first budgeted call
        pass


def _copy_containers(obj):
    """A shallow copy of ``obj`` whose dict, list and set attributes are copies too."""
    c = copy.copy(obj)
    for k, v in vars(obj).items():
        if isinstance(v, (dict, list, set)):
            setattr(c, k, copy.copy(v))
    return c


class Component:
    """One translated conjunct: a canonical Spot automaton plus the real names of its APs."""

    def __init__(self, aut: Automaton, conj: ConjunctLTL):
        self.aut = aut
        self.conj = conj
        real = {f"c{i}": n for i, n in enumerate(conj.names)}
        self.names = tuple(real[a] for a in aut.aps)
        self._real = dict(zip(aut.aps, self.names))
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
        return frozenset(self._real[lit.lstrip("!")] for lit in self.aut.reachable_literals(states))


@dataclass
class Run:
    """One automaton of the paper's list B: an implicit product of components with current states."""

    components: list[Component]
    states: list[frozenset[int]]
    label: str

    def copy(self) -> Run:
        return Run(list(self.components), list(self.states), self.label)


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


@dataclass
class TriggerState:
    prev: bool = False
    last_rise: float | None = None


class Executor:
    """Runs an Event-based STL spec on a control-affine model; see the module docstring."""

    def __init__(self, spec: A.Spec, vocab: Vocabulary, model: Model, options: ExecutorOptions | None = None,
                 t0: float = 0.0):
        self.vocab = vocab
        self.model = model
        self.options = options or ExecutorOptions()
        self._w = control_weights(model)
        self._winv = 1.0 / self._w
        u_min, u_max = np.asarray(model.u_min, float), np.asarray(model.u_max, float)
        self._qp = BarrierQP(u_min, u_max, self._w)
        self._dry_qp = BarrierQP(u_min, u_max, self._w)  # dry-run steps only (see dry_copy)
        self.dry_lock = threading.Lock()
        self.set_speed_scale(self.options.speed_scale)
        G0 = np.asarray(model.input_matrix(np.zeros(len(vocab.state))))
        ix, iy = (vocab.state_index(n) for n in vocab.position)
        self._planar_cols = (int(np.argmax(np.abs(G0[ix]))), int(np.argmax(np.abs(G0[iy]))))
        self._alloc = NameAllocator()
        self._lock = threading.RLock()
        self.version = 0
        self.history: list = []
        self.board = WarningBoard()
        self.t = t0
        self._t_start = t0
        self.spec = spec
        self.scope = Scope.for_spec(spec, vocab)
        self.props: dict[str, Proposition] = {}
        self.pstate: dict[str, PropState] = {}
        self.observations: dict = {}
        self.triggers: dict = {}
        self.tstate: dict[str, TriggerState] = {}
        self.obs_truth: dict[str, bool] = {}
        self.runs: list[Run] = []
        self.followed = 0
        self.run_scores: tuple[float, ...] = ()
        self._follow_h: tuple | None = None  # (run, required props, their summed h, score) last step
        self._committed = False
        self._last_input: tuple | None = None  # (t, x, env, events) of the last step, for dry-run steps
        prepared = prep_spec(spec.formula, self.scope, self._alloc)
        self.check_size(len(prepared.props) + len(prepared.observations), 0)
        comps = self.translate_prepared(prepared)
        self.register(prepared, t0)
        for i, d in enumerate(comps):
            self.runs.append(Run(d, [frozenset([c.aut.initial]) for c in d], f"B{i}"))
        self.last: StepResult | None = None
        self.forecast = None
        """The latest ``core.predict.Forecast`` (set by the session, off the control loop); preFailure reads it."""
        self.lost: dict[str, Proposition] = {}
        """Obligations the predictor proved impossible: no barrier, no pull, ranked last by pickT."""
        # start Spot's helper process now, in the background, so the first modification does not pay for it
        threading.Thread(target=_warm_budget_worker, name="spot-helper-start", daemon=True).start()

    def set_speed_scale(self, scale: float) -> None:
        """Scale the velocity bounds (base and joints) the QP and the time-needed estimates use; the caller
        holds the session lock, so a step sees either the old bounds or the new ones."""
        scale = float(scale)
        if not (math.isfinite(scale) and MIN_SPEED_SCALE <= scale <= 1.0):
            raise RetaskError(f"speed scale must be between {MIN_SPEED_SCALE:g} and 1, got {scale!r}",
                              kind="bad_request")
        self.speed_scale = scale
        self.u_min = np.asarray(self.model.u_min, float) * scale
        self.u_max = np.asarray(self.model.u_max, float) * scale
        for qp in (self._qp, self._dry_qp):
            qp.u_min, qp.u_max = self.u_min, self.u_max

    # ------------------------------------------------------------ construction helpers

    def translate_prepared(self, prepared: Prepared, timings: dict | None = None,
                           budgeted: bool = False, deadline: float | None = None) -> list[list[Component]]:
        """Spot translation of each conjunct (cached by canonical LTL).

        With ``budgeted`` (a modification, while the task runs) every uncached conjunct goes to the helper
        process under the time and size budget, so a slow Spot call can neither stall the control loop
        (Spot holds the GIL) nor run unbounded; ~1 ms more than in-process. The time budget is one
        ``deadline`` (``time.monotonic()``) for the whole modification, not one per conjunct (six conjuncts
        just under a per-conjunct budget took 22 s). The AP count does not bound the cost: an 8-AP trigger
        with a disjunction of F's takes Spot ~14 s (tests/test_budget.py). Without ``budgeted``
        (construction) conjuncts translate in-process.
        """
        t0 = time.perf_counter()
        conjs = [conj for disj in prepared.disjuncts for conj in disj]
        if budgeted:  # all at once: the helper translates them back to back (one round trip)
            auts = iter(translate_all_with_budget([c.canonical for c in conjs], self.options.translate_timeout_s,
                                                  self.options.max_states, deadline=deadline))
        else:
            auts = (translate(c.canonical, max_states=self.options.max_states) for c in conjs)
        out = [[Component(next(auts), conj) for conj in disj] for disj in prepared.disjuncts]
        if timings is not None:
            timings["translate"] = timings.get("translate", 0.0) + (time.perf_counter() - t0) * 1e3
        return out

    def check_size(self, new: int, kept: int | None = None) -> None:
        """Refuse a task above ``max_propositions`` (``new`` propositions added to ``kept`` existing ones,
        default all of this task's), before any Spot work is spent on it."""
        kept = len(self.props) + len(self.observations) if kept is None else kept
        cap = self.options.max_propositions
        if kept + new > cap:
            raise RetaskError(f"the task would have {kept + new} propositions ({new} new), over the cap of {cap} "
                              "per task (each costs work in every control step); split it or replace the spec",
                              kind="budget")

    def dry_copy(self) -> Executor:
        """A copy to try a modification and a step on without touching this executor (call with the lock
        held). What a step or an apply mutates is copied; compiled propositions, automata and the model are
        shared (immutable). Its QP solvers are the dry-run ones (OSQP keeps warm-start state, which must not
        leak into the live loop, and is not thread-safe: step copies only while holding ``dry_lock``); kept
        between modifications, so a dry-run step does not pay OSQP's set-up (~0.7 ms) every time."""
        c = _copy_containers(self)
        c._lock = threading.RLock()
        c._qp = self._dry_qp
        c.pstate = {n: replace(st, schedules=dict(st.schedules)) for n, st in self.pstate.items()}
        c.tstate = {n: replace(ts) for n, ts in self.tstate.items()}
        c.runs = [r.copy() for r in self.runs]
        c.board = _copy_containers(self.board)
        return c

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

    @property
    def spec_text(self) -> str:
        return format_spec(self.spec)

    @property
    def events(self) -> tuple[str, ...]:
        names = set()
        for tr in self.triggers.values():
            names.update(tr.events)
        return tuple(sorted(names))

    # ------------------------------------------------------------ the control step

    def step(self, t: float, x: np.ndarray, env: np.ndarray, events: Collection[str] = ()) -> StepResult:
        with self._lock:
            x, env, events = np.array(x, float), np.array(env, float), frozenset(events)  # copies: kept
            res = self._step(t, x, env, events)
            self._last_input = (t, x, env, events)
            return res

    def _window(self, p: Proposition, st: PropState) -> tuple[float, float] | None:
        if st.armed_at is None:
            return None
        if p.kind == "U-hold":
            return (st.armed_at, st.armed_at + p.bound.hi)
        return (st.armed_at + p.bound.lo, st.armed_at + p.bound.hi)

    def _eval_cond(self, f: A.StateFormula, events: frozenset[str], obs: list[str], idx: list[int]) -> bool:
        if isinstance(f, A.Event):
            return f.name in events
        if isinstance(f, A.Pred):
            name = obs[idx[0]]
            idx[0] += 1
            return self.obs_truth[name]
        if isinstance(f, A.Not):
            return not self._eval_cond(f.arg, events, obs, idx)
        vals = [self._eval_cond(a, events, obs, idx) for a in f.args]
        return all(vals) if isinstance(f, A.And) else any(vals)

    def _step(self, t: float, x: np.ndarray, env: np.ndarray, events: frozenset[str]) -> StepResult:
        t_wall = time.perf_counter()
        self.t = t
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(env))):
            raise RetaskError("state or environment contains NaN/inf: run-stop", kind="runstop")
        truth: dict[str, bool] = {event_ap(e): True for e in events}
        # observed trigger predicates and rising edges (re-arming)
        for name, o in self.observations.items():
            # hysteresis: an observed predicate turns true at h >= 0 but false only below -band, so a
            # robot that stops on a boundary does not re-arm the triggers it feeds every other step
            h = o.function.robustness(x, env)
            v = h >= (-o.band if self.obs_truth.get(name, False) else 0.0)
            self.obs_truth[name] = v
            truth[name] = v
        for tname, tr in self.triggers.items():
            ts = self.tstate[tname]
            v = self._eval_cond(tr.cond, events, list(tr.observations), [0])
            if v and not ts.prev:
                ts.last_rise = t
                for pname, p in self.props.items():
                    if p.trigger == tname:
                        old = self.pstate[pname]
                        self.pstate[pname] = PropState(
                            armed_at=t, violations=old.violations + (old.violated_at is not None))
            ts.prev = v
        # controlled propositions: window semantics (F latched once met)
        rob: dict[str, float] = {}
        clauses: dict[str, tuple] = {}
        for name, p in self.props.items():
            st = self.pstate[name]
            h, clauses[name] = p.function.best(x, env)
            rob[name] = h
            w = self._window(p, st)
            if p.kind in ("F", "U-reach"):
                if st.met_at is None and w is not None and w[0] <= t <= w[1] and h >= 0.0:
                    st.met_at = t
                if st.met_at is None and w is not None and t > w[1] and st.violated_at is None:
                    st.violated_at = t
                st.truth = st.met_at is not None
        for name, p in self.props.items():
            st = self.pstate[name]
            if p.kind not in ("G", "U-hold"):
                continue
            w = self._window(p, st)
            h = rob[name]
            if p.kind == "U-hold" and self.pstate[p.partner].met_at is not None:
                st.truth = True
                continue
            if p.kind == "G" and st.met_at is None and st.violated_at is None and w is not None and t > w[1]:
                st.met_at = t  # held through its window: decided (a later bound change does not reopen it)
            inside = st.met_at is None and w is not None and w[0] <= t <= w[1]
            st.truth = (not inside) or h >= 0.0
            if inside and h < 0.0 and st.violated_at is None:
                st.violated_at = t
        for name, st in self.pstate.items():
            truth[name] = st.truth
        # advance every automaton on the actual valuation
        for run in self.runs:
            for i, comp in enumerate(run.components):
                nxt = comp.aut.step(run.states[i], comp.mask(truth))
                if nxt:
                    run.states[i] = nxt
        # pickT per automaton, chooseProps over B
        cache: dict[str, float] = {}
        grads: dict[str, list] = {}
        f_drift = self.model.drift(x)
        G = self.model.input_matrix(x)

        def literal_data(pname: str):
            d = grads.get(pname)
            if d is None:
                clause = clauses[pname]  # the clause the robustness came from, evaluated once this step
                d = []
                for lit in clause:
                    hv, gr = lit.pred.value_grad(x, env)
                    hv *= lit.sign
                    gr = gr * lit.sign
                    d.append((lit, hv, gr @ G, float(gr @ f_drift)))
                grads[pname] = d
            return d

        def need(pname: str) -> float:
            return max((time_needed(hv, 0.0, a, dr, self.u_min, self.u_max)
                        for lit, hv, a, dr in literal_data(pname)), default=0.0)

        def score(pname: str) -> float:
            s = cache.get(pname)
            if s is not None:
                return s
            p = self.props[pname]
            st = self.pstate[pname]
            w = self._window(p, st)
            h = rob[pname]
            if self.lost.get(pname) is p and st.met_at is None:
                s = -BIG
            elif p.kind in ("F", "U-reach"):
                if st.met_at is not None:
                    s = BIG
                elif w is None or t > w[1]:
                    s = -BIG
                elif h >= 0.0 and t >= w[0]:
                    s = h
                else:
                    s = w[1] - max(t + need(pname), w[0])
            else:
                if w is None or t > w[1] or st.met_at is not None or (
                        p.kind == "U-hold" and self.pstate[p.partner].met_at is not None):
                    s = BIG
                elif h >= 0.0:
                    s = h
                elif t < w[0]:
                    s = w[0] - t - need(pname)
                else:
                    s = h
            cache[pname] = s
            return s

        unc_cache: dict[int, int] = {}

        def true_unc(comp_id: int) -> int:
            return unc_cache[comp_id]

        for run in self.runs:
            for comp in run.components:
                unc_cache[id(comp)] = comp.mask(truth) & comp.unc_mask
        choices = [pick_run(i, run, true_unc, score) for i, run in enumerate(self.runs)]
        best: RunChoice = choose_props(choices, *self._progress(t, choices, rob))
        if self.options.disjunction == "commit" and len(self.runs) > 1 and not self._committed:
            self.runs = [self.runs[best.run]]
            best = replace(best, run=0)
            self._committed = True
        self.followed = best.run
        self.run_scores = tuple(c.score for c in choices)  # each alternative's robustness, for the console
        active: list[str] = []
        for mv in best.moves:
            for pname in mv.required:
                if pname not in active:
                    active.append(pname)
                partner = self.props[pname].partner
                if self.props[pname].kind == "U-reach" and partner not in active:
                    active.append(partner)
        # generateControl
        rows = []
        row_meta: list[tuple] = []
        safety_near: list[np.ndarray] = []
        u_nom = np.zeros(len(self.u_min))
        active_set = set(active)
        for name, st in self.pstate.items():
            was = st.active
            st.active = name in active_set
            if st.active and not was:
                st.schedules.clear()
        for pname in active:
            p = self.props[pname]
            st = self.pstate[pname]
            w = self._window(p, st)
            if w is None or t > w[1]:
                continue
            if p.kind in ("F", "U-reach", "G") and st.met_at is not None:
                continue
            if p.kind == "U-hold" and self.pstate[p.partner].met_at is not None:
                continue
            if self.lost.get(pname) is p:
                continue  # proved impossible: pulling toward it only costs the obligations that can be met
            for lit, hv, a, dr in literal_data(pname):
                eps = 0.5 * lit.goal
                key = id(lit)
                sched: Schedule | None = st.schedules.get(key)
                if p.kind in ("F", "U-reach") or t < w[0]:
                    if sched is None:
                        nd = time_needed(hv, eps, a, dr, self.u_min, self.u_max)
                        hi = w[1] if p.kind in ("F", "U-reach") else w[0]
                        sched = make_schedule(t, hv, eps, nd if math.isfinite(nd) else (hi - t), w[0]
                                              if p.kind in ("F", "U-reach") else t, hi)
                        st.schedules[key] = sched
                    rows.append(barrier_row(pname, hv, a, dr, sched, t, safety=p.kind in ("G", "U-hold")))
                    row_meta.append((pname, lit, hv, sched.gamma(t)[0]))
                else:
                    rows.append(barrier_row(pname, hv, a, dr, None, t, safety=True))
                    row_meta.append((pname, lit, hv, 0.0))
                    if hv < max(0.3, 2 * lit.goal):
                        safety_near.append(a)
                if p.kind in ("F", "U-reach") and hv < lit.goal and (t >= w[0] or sched is None
                                                                       or t >= sched.t_start):
                    # weighted least-effort direction: cheap controls (the arm) before costly ones (base)
                    wa = self._winv * a
                    n2 = float(a @ wa)
                    if n2 > 1e-12 and math.isfinite(n2) and math.isfinite(hv):
                        u_nom += wa * (NOMINAL_GAIN * (lit.goal - hv) / n2)
        # settle: a just-met F obligation keeps a nominal push (no barrier) for SETTLE_S toward half its goal,
        # so the robot does not stop on the boundary (a grasp needs the arm aligned, not 0.0999 rad off)
        for pname in self.run_props(self.runs[best.run]):
            p = self.props[pname]
            st = self.pstate[pname]
            if p.kind != "F" or st.met_at is None or t - st.met_at > SETTLE_S or pname in active_set:
                continue
            w = self._window(p, st)
            if w is None or t > w[1]:
                continue
            for lit, hv, a, _dr in literal_data(pname):
                if hv < 0.5 * lit.goal:
                    wa = self._winv * a
                    n2 = float(a @ wa)
                    if n2 > 1e-12 and math.isfinite(n2) and math.isfinite(hv):
                        u_nom += wa * (NOMINAL_GAIN * (lit.goal - hv) / n2)
        for a in safety_near:
            u_nom = circulate(u_nom, a, self._planar_cols)
        # a predicate that is not finite here (e.g. 10^300 * 10^300, sqrt of a negative) cannot be a barrier:
        # leave its rows out of the QP (OSQP would refuse the whole problem) and say so
        bad_rows = {r.prop for r in rows if not (math.isfinite(r.rhs) and np.all(np.isfinite(r.a)))}
        if bad_rows:
            keep = [i for i, r in enumerate(rows) if r.prop not in bad_rows]
            rows = [rows[i] for i in keep]
            row_meta = [row_meta[i] for i in keep]
        if not np.all(np.isfinite(u_nom)):
            u_nom = np.zeros(len(self.u_min))
        qp: QPResult = generate_control(rows, u_nom, self._qp)
        slack_rows = [(r.prop, float(s)) for r, s in zip(rows, qp.slack) if s > SLACK_TOL]
        barriers = []
        for (pname, lit, hv, g), slk in zip(row_meta, qp.slack if len(qp.slack) == len(rows) else
                                            np.zeros(len(rows))):
            barriers.append(BarrierStatus(pname, lit.pred.source, lit.sign, hv, g, float(slk)))
        u = qp.u
        if not qp.ok:
            u = np.zeros(len(self.u_min))
        # preFailure
        statuses = self._statuses(t, rob, score, need, active_set)
        satisfied = self._satisfied()
        warnings = pre_failure(self, t, x, env, statuses, slack_rows, qp, active_set, literal_data, bad_rows,
                               satisfied)
        res = StepResult(
            t, u, self.followed, tuple(s for s in statuses if s.active), tuple(statuses), warnings,
            qp.status, (time.perf_counter() - t_wall) * 1e3, satisfied,
            tuple(tuple(tuple(sorted(s)) for s in run.states) for run in self.runs),
            tuple(barriers),
        )
        self.last = res
        return res

    def _progress(self, t: float, choices: list[RunChoice], rob: dict[str, float]) -> tuple[int | None, bool]:
        """The automaton followed last step and whether it is progressing (chooseProps' hysteresis): the
        robustness of what it requires rose or its score did not fall since last step, or it met an obligation
        within PROGRESS_S."""
        cur = self.followed if len(choices) > 1 and self.followed < len(choices) else None
        if cur is None:
            self._follow_h = None
            return None, False
        names = tuple(n for mv in choices[cur].moves for n in mv.required)
        h, sc = sum(rob[n] for n in names), choices[cur].score
        prev, self._follow_h = self._follow_h, (cur, names, h, sc)
        # on track: getting closer (h rose), or not losing time (the score, its slack, did not fall)
        progressing = prev is not None and prev[:2] == (cur, names) and (h > prev[2] + 1e-9 or sc >= prev[3] - 1e-9)
        if not progressing:
            progressing = any(self.pstate[n].met_at is not None and t - self.pstate[n].met_at <= PROGRESS_S
                              for n in self.run_props(self.runs[cur]))
        return cur, progressing

    def _statuses(self, t, rob, score, need, active_set) -> list[PropStatus]:
        """Status of every proposition. ``slack`` is always seconds: the time to spare of a pending
        obligation (window end - earliest completion at full control), else None."""
        out = []
        for name, p in self.props.items():
            st = self.pstate[name]
            w = self._window(p, st)
            sl = None
            sc = None
            pending = w is not None and t <= w[1] and st.violated_at is None
            if p.kind in ("F", "U-reach") and pending and st.met_at is None:
                sl = w[1] - max(t + need(name), w[0])
            elif p.kind in ("G", "U-hold") and pending and t < w[0] and rob[name] < 0:
                sl = w[0] - t - need(name)
            if sl is not None and not math.isfinite(sl):
                sl = None
            if name in active_set or sl is not None:
                v = score(name)
                sc = None if abs(v) >= BIG else v
            out.append(PropStatus(
                name, p.text, p.kind, st.armed_at, w, None if w is None else w[1], rob[name], sl,
                name in active_set, st.met_at, st.truth, st.violated_at is not None, sc,
            ))
        return out

    def run_props(self, run: Run) -> set[str]:
        return {n for c in run.components for n in c.props}

    def _satisfied(self) -> bool:
        for run in self.runs:
            if not any(self.pstate[n].violated_at is not None or self.pstate[n].violations
                       for n in self.run_props(run)):
                return True
        return False

    def clone(self) -> Executor:
        """A copy for look-ahead (core.predict) and dry runs: the same spec, automata, propositions and
        controller, with its own obligation, trigger and automaton state, schedules, warnings and QP, so
        stepping or modifying it never touches this executor. Taken under this executor's lock."""
        with self._lock:
            c = Executor.__new__(Executor)
            c.__dict__.update(self.__dict__)
            c._lock = threading.RLock()
            c._qp = BarrierQP(self.u_min, self.u_max, self._w)
            c.board = WarningBoard()
            c.history = []
            c.props = dict(self.props)
            c.observations = dict(self.observations)
            c.triggers = dict(self.triggers)
            c.pstate = {n: replace(st, schedules=dict(st.schedules)) for n, st in self.pstate.items()}
            c.tstate = {n: replace(ts) for n, ts in self.tstate.items()}
            c.obs_truth = dict(self.obs_truth)
            c.runs = [r.copy() for r in self.runs]
            c.lost = dict(self.lost)
            c.forecast = None
            return c

    # ------------------------------------------------------------ modifications (core.modify)

    def prepare(self, text: str, *, replace_spec: bool = False):
        """Parse, findMods and translate (mutates nothing; call it off the control loop)."""
        return _modify.prepare(self, text, replace_spec=replace_spec)

    def apply(self, prepared, t: float | None = None):
        with self._lock:
            return _modify.apply(self, prepared, self.t if t is None else t)

    def modify(self, text: str, t: float | None = None, dry_run: bool = False, replace_spec: bool = False):
        """Validate and (unless dry_run) apply a modification; raises SpecError and changes nothing
        on bad input."""
        prepared = _modify.prepare(self, text, replace_spec=replace_spec)
        if not dry_run:
            with self._lock:
                return _modify.apply(self, prepared, self.t if t is None else t)
        lang = _modify.explain(self, prepared)  # a dry run also asks Spot what the edit changes (off the lock)
        with self._lock:
            res = _modify.apply(self, prepared, self.t if t is None else t, dry_run=True)
        return res if lang is None else replace(res, feedback=res.feedback + (lang,))

    # ------------------------------------------------------------ reporting

    def snapshot(self) -> dict:
        with self._lock:
            last = self.last
            return {
                "t": self.t,
                "spec": self.spec_text,
                "events": list(self.events),
                "followed": self.followed,
                "run_scores": list(self.run_scores),
                "automata": [
                    {"label": r.label,
                     "components": [{"states": c.aut.num_states, "edges": c.aut.num_edges,
                                     "current": sorted(s), "ltl": c.conj.ltl}
                                    for c, s in zip(r.components, r.states)]}
                    for r in self.runs
                ],
                "props": [p.to_dict() for p in (last.props if last else ())],
                "warnings": [w.to_dict() for w in self.board.current()],
                "satisfied_so_far": self._satisfied(),
                "history": [h.to_dict() for h in self.history[-50:]],
            }
