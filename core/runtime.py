"""The paper's Algo. 1: one ``Executor.step`` per control step, with online modifications between steps.

The executor composes: the running task's state lives in core.taskstate (one owner), findMods in
core.findmods, modify in core.modify, pickT/chooseProps in core.pick, the barriers in core.barriers, the
QP in core.control and preFailure in core.prefailure. Per step (``Executor._step``, each a named method
below): observe events and trigger predicates and arm obligations on rising edges; evaluate every
controlled proposition (window semantics); advance every automaton on the actual valuation; pickT per
automaton, chooseProps across the list B (scored by ``_Scores``); build the chosen propositions' barrier
rows and the nominal control, settle just-met obligations; generateControl (the QP); status and
preFailure. Deterministic for equal inputs (no randomness, no wall-clock dependence except step_ms).
"""

from __future__ import annotations

import copy
import math
import threading
import time
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from core import ast as A
from core import modify as _modify
from core.automata import start_budget_worker, translate, translate_all_with_budget
from core.barriers import SAFETY_MARGIN, Schedule, barrier_row, circulate, make_schedule, time_needed
from core.clock import past, reached
from core.control import SLACK_TOL, BarrierQP, QPResult, Row, generate_control
from core.errors import RetaskError
from core.invariants import InvariantGuard
from core.model import Model, control_weights, realized_matrix
from core.pick import BIG, PROGRESS_S, RunChoice, choose_props, pick_run
from core.predicates import Scope
from core.prefailure import StepView, TaskWarning, WarningBoard, pre_failure
from core.prep import Literal, Prepared, Proposition, event_ap, prep_spec
from core.printer import format_formula
from core.taskstate import Component, PropState, PropStatus, Run, TaskState
from core.vocabulary import Vocabulary

NOMINAL_GAIN = 1.0
TURN_GAIN = 2.0
"""rad/s of nominal turn per rad of heading error near a safety barrier (``Executor._turn_toward``)."""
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
        return {"prop": self.prop, "pred": format_formula(self.pred), "sign": self.sign,
                "h": round(self.h, 6), "gamma": round(self.gamma, 6), "qp_slack": round(self.qp_slack, 6)}


@dataclass(frozen=True)
class StepResult:
    t: float
    u: np.ndarray
    followed: int
    active: tuple[PropStatus, ...]
    props: tuple[PropStatus, ...]
    warnings: tuple[TaskWarning, ...]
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


class _ReadOnly:
    """A read-only view of one mutable record (a PropState, a TriggerState): attributes read through, its
    dicts as MappingProxyType and its lists and sets as tuples and frozensets; assignment raises."""

    __slots__ = ("_r",)

    def __init__(self, record: object):
        object.__setattr__(self, "_r", record)

    def __getattr__(self, k: str):
        v = getattr(self._r, k)
        if isinstance(v, dict):
            return MappingProxyType(v)
        if isinstance(v, list):
            return tuple(v)
        if isinstance(v, set):
            return frozenset(v)
        return v

    def __setattr__(self, k: str, v: object) -> None:
        raise AttributeError(f"read-only view: {k!r} is changed only by its owner (core.taskstate through the "
                             "executor)")

    def __repr__(self) -> str:
        return f"ReadOnly({self._r!r})"


class _FrozenRecords(Mapping):
    """Name -> read-only view of a record, over the owner's live dict (nothing copied but what is read)."""

    __slots__ = ("_d",)

    def __init__(self, d: dict):
        self._d = d

    def __getitem__(self, k: str) -> _ReadOnly:
        return _ReadOnly(self._d[k])

    def __iter__(self):
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)


class _FrozenRun(NamedTuple):
    """One run of the list B as readers see it: its components and a copy of its current states."""

    components: tuple[Component, ...]
    states: tuple[frozenset[int], ...]
    label: str


def _new_props(pm: _modify.PreparedModification) -> list[Prepared]:
    """The Prepared parts a modification adds (its conjuncts and disjuncts, or the whole new task)."""
    out = [pr for _add, pr, _c in pm.additions]
    if pm.replace_all is not None:
        out.append(pm.replace_all[0])
    return out


def _resolve_props(task: TaskState, refs: Iterable[str]) -> set[str]:
    """Proposition names from names or texts (as the console shows them); RetaskError for one that is neither."""
    by_text = {p.text: n for n, p in task.props.items()}
    out = set()
    for r in refs:
        if not isinstance(r, str):
            raise RetaskError(f"give_way entries are proposition names or texts, got {r!r}", kind="bad_request")
        n = r if r in task.props else by_text.get(r.strip())
        if n is None:
            raise RetaskError(f"give_way: no proposition {r!r} in the modified task", kind="bad_request")
        out.add(n)
    return out


def _row_cost(fns: list, x: np.ndarray, env: np.ndarray) -> float:
    """CPU milliseconds one step spends on state functions' rows at (x, env): each one's robustness and every
    literal's value and gradient (an upper bound: a step builds rows for the attaining clause only)."""
    c0 = time.thread_time()
    for fn in fns:
        fn.best(x, env)
        for clause in fn.clauses:
            for lit in clause:
                lit.pred.value_grad(x, env)
    return (time.thread_time() - c0) * 1e3


def _row_ops(fns: Iterable) -> int:
    """What ``_row_cost`` runs, counted: the compiled operations of every literal of every function."""
    return sum(lit.pred.ops for fn in fns for clause in fn.clauses for lit in clause)


def _within_budget(cpu: float, budget: float) -> None:
    """Refuse a modification whose control step would take ``cpu`` ms of CPU, over ``budget`` ms."""
    if cpu > budget:
        raise RetaskError(f"refused: with this modification one control step takes {cpu:.1f} ms of CPU on the "
                          f"current state, over the step budget of {budget:g} ms; simplify it or split the task",
                          kind="budget")


def _op_cost_ms(fns: list, n: int, m: int) -> float:
    """CPU milliseconds per compiled operation of a step's rows, measured once on ``fns`` (the task's own
    functions, at a generic state x = 0.25, env = 1, away from the singular points of dist and bearing; the
    smallest of three passes): the unit of the step-budget check of a predicate change, which then costs a
    sum, not a measurement."""
    ops = _row_ops(fns)
    if not ops:
        return 0.0
    x, env = np.full(n, 0.25), np.ones(m)
    return min(_row_cost(fns, x, env) for _ in range(3)) / ops


class _Scores:
    """pickT's view of one step, computed lazily and once per proposition: the literals of the clause its
    robustness came from with h, dh/dx g and dh/dx f at this state; the time they need at full control;
    and the score pickT ranks by (h for a proposition that holds, else its time slack). ``rob``, ``clauses``
    and ``windows`` are ``TaskState.judge``'s (windows computed once: ~25 look-ups per step use them)."""

    __slots__ = ("task", "lost", "t", "x", "env", "rob", "clauses", "windows", "u_min", "u_max", "drift", "G",
                 "_lits", "_scores", "_needs", "_model", "_real")

    def __init__(self, ex: Executor, t: float, x: np.ndarray, env: np.ndarray, judged: tuple[dict, dict, dict]):
        self.task, self.lost, self.t, self.x, self.env = ex.task, ex._lost, t, x, env
        self.rob, self.clauses, self.windows = judged
        self.u_min, self.u_max = ex.u_min, ex.u_max
        self.drift = ex.model.drift(x)
        self.G = ex.model.input_matrix(x)
        self._model = ex.model
        self._real: np.ndarray | None | bool = False  # not asked yet
        self._lits: dict[str, list] = {}
        self._scores: dict[str, float] = {}
        self._needs: dict[str, float] = {}

    def literals(self, pname: str) -> list[tuple[Literal, float, np.ndarray, float]]:
        d = self._lits.get(pname)
        if d is None:
            d = []
            for lit in self.clauses[pname]:  # the clause the robustness came from, evaluated once this step
                hv, gr = lit.pred.value_grad(self.x, self.env)
                hv *= lit.sign
                gr = gr * lit.sign
                d.append((lit, hv, gr @ self.G, float(gr @ self.drift)))
            self._lits[pname] = d
        return d

    def realized(self, lit: Literal) -> np.ndarray | None:
        """dh/dx times the plant's realized input matrix (``core.model.realized_matrix``), None when the plant
        moves as modelled or the two agree for this literal. Why: a differential drive moves its centre
        along its heading only; a safety row on the commanded velocity let the base through a keep-out by
        3 cm while it turned (bench/safety.py)."""
        if self._real is False:
            self._real = realized_matrix(self._model, self.x)
        if self._real is None:
            return None
        _hv, gr = lit.pred.value_grad(self.x, self.env)
        gr = gr * lit.sign
        a = gr @ self._real
        if not np.all(np.isfinite(a)) or np.allclose(a, gr @ self.G, rtol=0.0, atol=1e-12):
            return None  # the plant moves this literal's variables as modelled (the arm, the gripper)
        return a

    def need(self, pname: str) -> float:
        n = self._needs.get(pname)
        if n is None:  # Why cached: pickT, the statuses and preFailure's what-if each ask (~5 us of numpy a time)
            n = self._needs[pname] = max((time_needed(hv, 0.0, a, dr, self.u_min, self.u_max)
                                          for lit, hv, a, dr in self.literals(pname)), default=0.0)
        return n

    def score(self, pname: str) -> float:
        s = self._scores.get(pname)
        if s is not None:
            return s
        t, task = self.t, self.task
        p = task.props[pname]
        st = task.pstate[pname]
        w = self.windows[pname]
        h = self.rob[pname]
        if self.lost.get(pname) is p and st.met_at is None:
            s = -BIG
        elif p.kind in ("F", "U-reach"):
            if st.met_at is not None:
                s = BIG
            elif w is None or past(t, w[1]):
                s = -BIG
            elif h >= 0.0 and reached(t, w[0]):
                s = h
            else:
                s = w[1] - max(t + self.need(pname), w[0])
        elif w is None or past(t, w[1]) or st.met_at is not None or (
                p.kind == "U-hold" and task.pstate[p.partner].met_at is not None):
            s = BIG
        elif h >= 0.0 or reached(t, w[0]):
            s = h
        else:
            s = w[0] - t - self.need(pname)
        self._scores[pname] = s
        return s


class _Barrier(NamedTuple):
    """One QP row with what it came from (a tuple: several are made every step)."""

    row: Row
    lit: Literal
    h: float
    gamma: float


class QPRows(NamedTuple):
    """This step's barrier rows, each carrying its metadata; rows of a proposition with a predicate that
    is not finite here (``bad``) are left out (OSQP would refuse the whole problem)."""

    barriers: tuple[_Barrier, ...]
    bad: frozenset[str]

    @property
    def rows(self) -> list[Row]:
        return [b.row for b in self.barriers]


class _RowBuilder:
    """Collects barrier rows (with metadata) and the safety barriers the robot is near (for circulate)."""

    __slots__ = ("_barriers", "near")

    def __init__(self) -> None:
        self._barriers: list[_Barrier] = []
        self.near: list[np.ndarray] = []

    def add(self, row: Row, lit: Literal, h: float, gamma: float) -> None:
        self._barriers.append(_Barrier(row, lit, h, gamma))

    def build(self) -> QPRows:
        bs = self._barriers
        bad = frozenset(b.row.prop for b in bs if not (math.isfinite(b.row.rhs) and np.all(np.isfinite(b.row.a))))
        if bad:
            bs = [b for b in bs if b.row.prop not in bad]
        return QPRows(tuple(bs), bad)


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
        ih = vocab.state_index(vocab.heading) if vocab.heading else None
        self._yaw = None if ih is None or realized_matrix(model, np.zeros(len(vocab.state))) is None else (
            ih, int(np.argmax(np.abs(G0[ih]))))
        """(heading state, its control) when the plant realizes motion along its heading only: near a safety
        barrier the nominal control turns the base toward the direction it is to slide along."""
        self._lock = threading.RLock()
        self.history: list = []
        self.board = WarningBoard()
        self.t = t0
        self._t_start = t0
        self.task = TaskState(spec, Scope.for_spec(spec, vocab))
        """The running task's state (core.taskstate): stepped here, changed by core.modify."""
        self.followed = 0
        self.run_scores: tuple[float, ...] = ()
        self._follow_h: tuple | None = None  # (run, required props, their summed h, score) last step
        self._last_input: tuple | None = None  # (t, x, env, events) of the last step, for dry-run steps
        self._last_cpu_ms = 0.0  # this executor's CPU time in its last step
        prepared = prep_spec(spec.formula, self.task.scope, self.task.alloc)
        self.task.check_size(len(prepared.props) + len(prepared.observations), self.options.max_propositions, 0)
        comps = self.translate_prepared(prepared)
        self.task.register(prepared, t0)
        self.task.start(comps)
        self._op_ms = _op_cost_ms([*(p.function for p in self.task.props.values()),
                                   *(o.function for o in self.task.observations.values())],
                                  len(vocab.state), vocab.env_size)
        """CPU ms per compiled operation of the rows (``_op_cost_ms``), for the step-budget check."""
        self.last: StepResult | None = None
        self._forecast = None
        self._lost: dict[str, Proposition] = {}
        """Obligations given up (no barrier, no pull, ranked last by pickT): the union of the three below."""
        self._impossible: dict[str, Proposition] = {}  # the predictor proved them impossible
        self._blocked: dict[str, Proposition] = {}  # they cannot be met while a holding G holds
        self._blocked_at: dict[str, float | None] = {}  # the arming each was given up in
        self._given_way: dict[str, Proposition] = {}  # invariants the operator let give way (give_way)
        self._why: dict[str, str] = {}
        self.guard: InvariantGuard | None = None
        """The static safety-first checks (core.invariants) for the state box ``set_state_box`` gave."""
        self._guard_sig: tuple | None = None  # (version, trigger rises) the guard last ran for
        self._last_x: np.ndarray | None = None  # this step's state (the heading, for _turn_toward)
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

    # ------------------------------------------------------------ what is given up (owned here)

    @property
    def forecast(self):
        """The latest ``core.predict.Forecast`` handed over by ``adopt_forecast``; preFailure reads it."""
        return self._forecast

    @property
    def lost(self) -> Mapping[str, Proposition]:
        """Obligations given up (read-only): proved impossible by the predictor, unmeetable while a holding
        invariant holds (core.invariants), or invariants the operator let give way."""
        return MappingProxyType(self._lost)

    @property
    def given_way(self) -> frozenset[str]:
        """Invariants the operator let give way (``give_way`` of a modification)."""
        return frozenset(self._given_way)

    def lost_reason(self, name: str) -> str | None:
        return self._why.get(name) if name in self._lost else None

    def set_state_box(self, box: Sequence[tuple[float, float]]) -> None:
        """The robot's state limits (one (lo, hi) per state variable) the safety-first checks bound over."""
        with self._lock:
            self.guard = InvariantGuard(box)
            self._guard_sig = None

    def recheck(self) -> None:
        """Run the safety-first checks again at the next step (the world changed: an entity moved)."""
        self._guard_sig = None

    def adopt_forecast(self, fc) -> None:
        """Take a forecast made off the loop on a clone (``core.predict``): preFailure reads it, and what it
        proved impossible or found blocked by a holding invariant is given up. Call with the lock that guards
        this executor held; a forecast of another version changes nothing but the warnings' fallback."""
        with self._lock:
            self._forecast = fc
            if fc.version != self.task.version:
                return
            props = self.task.props
            self.mark_impossible({n: fc.impossible.get(n, "proved impossible") for n, p in fc.lost.items()
                                  if props.get(n) is p})
            self._set_blocked(fc.blocked)
            self._union_lost()

    def mark_impossible(self, reasons: Mapping[str, str]) -> None:
        """Give up the obligations the predictor proved impossible (name -> why); replaces the last such set."""
        props = self.task.props
        self._impossible = {n: props[n] for n in reasons if n in props}
        self._why.update({n: f"it cannot be met: {why}" for n, why in reasons.items() if n in props})
        self._union_lost()

    def _set_blocked(self, blocked: Mapping[str, str]) -> None:
        """The reach obligations given up for a holding invariant; one given up stays so until it is decided
        or re-armed (the checks look only at undecided ones), or its proposition changes."""
        props, pstate = self.task.props, self.task.pstate
        keep = {n: p for n, p in self._blocked.items() if props.get(n) is p and n not in blocked
                and (pstate[n].violated_at is not None or pstate[n].met_at is not None)
                and pstate[n].armed_at == self._blocked_at.get(n)}
        self._blocked = {**keep, **{n: props[n] for n in blocked if n in props}}
        self._blocked_at = {n: pstate[n].armed_at for n in self._blocked}
        self._why.update({n: why for n, why in blocked.items() if n in props})

    def _union_lost(self) -> None:
        self._lost = {**self._impossible, **self._blocked, **self._given_way}

    def _guard_step(self, t: float, env: np.ndarray) -> None:
        """Safety first (core.invariants): a reach obligation that cannot be met while a holding G holds is
        given up when it is armed or changed (before its pull reaches the invariant's barrier), not when the
        barrier binds. Runs when the version or a trigger's arming changed, or after ``recheck``."""
        task = self.task
        sig = (task.version, tuple([ts.last_rise for ts in task.tstate.values()]))
        if sig == self._guard_sig or self.guard is None:
            return
        self._guard_sig = sig
        self._set_blocked(self.guard.blocked(task, t, env, skip=self._given_way))
        self._union_lost()

    def _lost_warnings(self, t: float) -> tuple[TaskWarning, ...]:
        out = []
        for n, p in self._lost.items():
            if n in self._impossible:
                continue  # the forecast's own "impossible" warning speaks for it
            st = self.task.pstate.get(n)
            if st is None or self.task.props.get(n) is not p or st.violated_at is not None or st.met_at is not None:
                continue
            out.append(TaskWarning("lost", n, f"{p.text} reported lost: {self._why.get(n, 'given up')}; the "
                                   "controller no longer pursues it", None, t))
        return tuple(out)

    # ------------------------------------------------------------ the task's state (read-only views)

    @property
    def spec(self) -> A.Spec:
        """The running spec."""
        return self.task.spec

    @property
    def scope(self) -> Scope:
        return self.task.scope

    @property
    def version(self) -> int:
        """Goes up by one with every change of the spec."""
        return self.task.version

    # Why read-only: these were live dicts, so a reader (the session, a console) could write the executor's
    # state without its owner knowing (``lost`` set from outside dropped barriers). A view of a mutable
    # record (PropState, TriggerState) is a frozen copy; the owner itself works on ``self.task``.

    @property
    def props(self) -> Mapping[str, Proposition]:
        return MappingProxyType(self.task.props)

    @property
    def pstate(self) -> Mapping[str, PropState]:
        return _FrozenRecords(self.task.pstate)

    @property
    def observations(self) -> Mapping:
        return MappingProxyType(self.task.observations)

    @property
    def triggers(self) -> Mapping:
        return MappingProxyType(self.task.triggers)

    @property
    def tstate(self) -> Mapping:
        return _FrozenRecords(self.task.tstate)

    @property
    def obs_truth(self) -> Mapping[str, bool]:
        return MappingProxyType(self.task.obs_truth)

    @property
    def runs(self) -> tuple[Run, ...]:
        """The paper's list B (frozen copies of each run's current states)."""
        return tuple(_FrozenRun(tuple(r.components), tuple(r.states), r.label) for r in self.task.runs)

    @property
    def spec_text(self) -> str:
        """The running spec as text (printed once per version)."""
        return self.task.spec_text

    @property
    def events(self) -> tuple[str, ...]:
        names = set()
        for tr in self.task.triggers.values():
            names.update(tr.events)
        return tuple(sorted(names))

    def run_props(self, run: Run) -> set[str]:
        return self.task.run_props(run)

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

    def _translate_budgeted(self, prepared: Prepared, timings: dict, deadline: float | None) -> list[list[Component]]:
        return self.translate_prepared(prepared, timings, budgeted=True, deadline=deadline)

    def dry_copy(self) -> Executor:
        """A copy to try a modification and a step on without touching this executor (call with the lock
        held). What a step or an apply mutates is copied; compiled propositions, automata and the model are
        shared (immutable). Its QP solvers are the dry-run ones (OSQP keeps warm-start state, which must not
        leak into the live loop, and is not thread-safe: step copies only while holding ``dry_lock``); kept
        between modifications, so a dry-run step does not pay OSQP's set-up (~0.7 ms) every time."""
        c = _copy_containers(self)
        c._lock = threading.RLock()
        c._qp = self._dry_qp
        c.task = self.task.copy()
        c.board = _copy_containers(self.board)
        return c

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
            c.task = self.task.copy()
            for k in ("_lost", "_impossible", "_blocked", "_blocked_at", "_given_way", "_why"):
                setattr(c, k, dict(getattr(self, k)))
            c._forecast = None
            return c

    # ------------------------------------------------------------ the control step

    def step(self, t: float, x: np.ndarray, env: np.ndarray, events: Collection[str] = (), *,
             report: bool = True) -> StepResult:
        """One control step. ``report=False`` (the predictor's rollout, which reads only ``u`` and the task's
        state): no propositions' statuses, barriers or preFailure in the result (a fifth of a step's work)."""
        with self._lock:
            c0 = time.thread_time()
            x, env, events = np.array(x, float), np.array(env, float), frozenset(events)  # copies: kept
            res = self._step(t, x, env, events, report)
            self._last_input = (t, x, env, events)
            self._last_cpu_ms = (time.thread_time() - c0) * 1e3  # what a predicate change's check adds to
            return res

    def _step(self, t: float, x: np.ndarray, env: np.ndarray, events: frozenset[str], report: bool = True
              ) -> StepResult:
        t_wall = time.perf_counter()
        self.t = t
        self._last_x = x
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(env))):
            raise RetaskError("state or environment contains NaN/inf: run-stop", kind="runstop")
        task = self.task
        truth: dict[str, bool] = {event_ap(e): True for e in events}
        task.observe(t, x, env, events, truth)  # observation and arming
        self._guard_step(t, env)  # safety first: what cannot be met while a holding G holds is given up now
        judged = task.judge(t, x, env, truth)  # window semantics
        task.advance(truth)  # every automaton on the actual valuation
        sc = _Scores(self, t, x, env, judged)
        best = self._choose(t, truth, sc)  # pickT per automaton, chooseProps over B
        active = self._active(best)
        active_set = set(active)
        task.activate(active_set)
        rows, u_nom = self._barriers(t, active, sc)
        self._settle(t, best, active_set, sc, u_nom)
        qrows, qp, u = self._control(rows, u_nom)
        if not report:
            return StepResult(t, u, self.followed, (), (), (), qp.status, (time.perf_counter() - t_wall) * 1e3,
                              task.satisfied(), ())
        return self._status(t, t_wall, sc, active_set, qrows, qp, u)

    def _choose(self, t: float, truth: dict[str, bool], sc: _Scores) -> RunChoice:
        """pickT per automaton, chooseProps across B (with the commit method's one-time choice)."""
        task = self.task
        unc: dict[int, int] = {}
        for run in task.runs:
            for comp in run.components:
                unc[id(comp)] = comp.mask(truth) & comp.unc_mask
        choices = [pick_run(i, run, unc.__getitem__, sc.score) for i, run in enumerate(task.runs)]
        best: RunChoice = choose_props(choices, *self._progress(t, choices, sc.rob))
        if self.options.disjunction == "commit" and len(task.runs) > 1 and not task.committed:
            task.commit(best.run)
            best = replace(best, run=0)
        self.followed = best.run
        self.run_scores = tuple(c.score for c in choices)  # each alternative's robustness, for the console
        return best

    def _active(self, best: RunChoice) -> list[str]:
        """The chosen propositions, in move order; a U's reach side brings its hold side."""
        props = self.task.props
        active: list[str] = []
        for mv in best.moves:
            for pname in mv.required:
                if pname not in active:
                    active.append(pname)
                partner = props[pname].partner
                if props[pname].kind == "U-reach" and partner not in active:
                    active.append(partner)
        return active

    def _pull(self, u_nom: np.ndarray, a: np.ndarray, hv: float, goal: float) -> None:
        """Nominal control toward h = goal along the weighted least-effort direction: cheap controls (the arm)
        before costly ones (the base)."""
        wa = self._winv * a
        n2 = float(a @ wa)
        if n2 > 1e-12 and math.isfinite(n2) and math.isfinite(hv):
            u_nom += wa * (NOMINAL_GAIN * (goal - hv) / n2)

    def _barriers(self, t: float, active: list[str], sc: _Scores) -> tuple[_RowBuilder, np.ndarray]:
        """The active propositions' barrier rows (one per literal of the chosen clause) and nominal pull."""
        rows = _RowBuilder()
        u_nom = np.zeros(len(self.u_min))
        task = self.task
        for pname in active:
            p = task.props[pname]
            st = task.pstate[pname]
            w = sc.windows[pname]
            if w is None or past(t, w[1]):
                continue
            if p.kind in ("F", "U-reach", "G") and st.met_at is not None:
                continue
            if p.kind == "U-hold" and task.pstate[p.partner].met_at is not None:
                continue
            if self._lost.get(pname) is p:
                continue  # given up: pulling toward it only costs the obligations (and invariants) that can hold
            self._literal_rows(rows, u_nom, t, p, st, w, sc)
        return rows, u_nom

    def _literal_rows(self, rows: _RowBuilder, u_nom: np.ndarray, t: float, p: Proposition, st: PropState,
                      w: tuple[float, float], sc: _Scores) -> None:
        """F ramps h - gamma(t) >= 0 to a margin (a schedule made when it becomes active); G holds h >= 0,
        ramping in first while its window has not started."""
        reach = p.kind in ("F", "U-reach")
        for lit, hv, a, dr in sc.literals(p.name):
            sched: Schedule | None = self.task.schedule(p.name, lit)
            if reach or not reached(t, w[0]):
                if sched is None:
                    eps = 0.5 * lit.goal
                    nd = time_needed(hv, eps, a, dr, self.u_min, self.u_max)
                    hi = w[1] if reach else w[0]
                    sched = make_schedule(t, hv, eps, nd if math.isfinite(nd) else (hi - t), w[0] if reach else t, hi)
                    self.task.set_schedule(p.name, lit, sched)
                rows.add(barrier_row(p.name, hv, a, dr, sched, t, safety=not reach), lit, hv, sched.gamma(t)[0])
            else:
                rows.add(barrier_row(p.name, hv, a, dr, None, t, safety=True, margin=SAFETY_MARGIN), lit, hv,
                         SAFETY_MARGIN)
                real = sc.realized(lit)
                if real is not None:  # the same barrier for the motion the plant really makes of u
                    rows.add(barrier_row(p.name, hv, real, dr, None, t, safety=True, margin=SAFETY_MARGIN), lit,
                             hv, SAFETY_MARGIN)
                if hv < max(0.3, 2 * lit.goal):
                    rows.near.append(a)
            if reach and hv < lit.goal and (reached(t, w[0]) or sched is None or t >= sched.t_start):
                self._pull(u_nom, a, hv, lit.goal)

    def _settle(self, t: float, best: RunChoice, active_set: set[str], sc: _Scores, u_nom: np.ndarray) -> None:
        """A just-met F obligation keeps a nominal push (no barrier) for SETTLE_S toward half its goal, so the
        robot does not stop on the boundary (a grasp needs the arm aligned, not 0.0999 rad off)."""
        task = self.task
        for pname in task.run_props(task.runs[best.run]):
            p = task.props[pname]
            st = task.pstate[pname]
            if p.kind != "F" or st.met_at is None or t - st.met_at > SETTLE_S or pname in active_set:
                continue
            w = sc.windows[pname]
            if w is None or past(t, w[1]):
                continue
            for lit, hv, a, _dr in sc.literals(pname):
                if hv < 0.5 * lit.goal:
                    self._pull(u_nom, a, hv, lit.goal)

    def _turn_toward(self, u_nom: np.ndarray) -> np.ndarray:
        """Turn the heading toward the planar nominal velocity. Why: a safety row on the motion the base
        really makes (along its heading) forbids driving on while the heading points into the barrier, and
        the base, commanded to slide along it, stood still against it (a keep-out between it and its goal)."""
        (ih, cy), (ci, cj) = self._yaw, self._planar_cols
        dx, dy = float(u_nom[ci]), float(u_nom[cj])
        if dx * dx + dy * dy < 1e-8:
            return u_nom
        err = math.remainder(math.atan2(dy, dx) - float(self._last_x[ih]), 2 * math.pi)
        if abs(err) > 0.5 * math.pi:  # backing up along the heading serves as well as driving forward
            err = math.remainder(err + math.pi, 2 * math.pi)
        out = u_nom.copy()
        out[cy] += TURN_GAIN * err
        return out

    def _control(self, rows: _RowBuilder, u_nom: np.ndarray) -> tuple[QPRows, QPResult, np.ndarray]:
        """generateControl: circulate around near safety barriers, the QP over the finite rows; holds still
        if the QP fails."""
        for a in rows.near:
            u_nom = circulate(u_nom, a, self._planar_cols)
        ci, cj = self._planar_cols
        if self._yaw is not None and any(a[ci] * a[ci] + a[cj] * a[cj] > 1e-12 for a in rows.near):
            u_nom = self._turn_toward(u_nom)  # only beside a planar barrier (a keep-out), not a held grasp
        qrows = rows.build()
        if not np.all(np.isfinite(u_nom)):
            u_nom = np.zeros(len(self.u_min))
        qp: QPResult = generate_control(qrows.rows, u_nom, self._qp)
        return qrows, qp, qp.u if qp.ok else np.zeros(len(self.u_min))

    def _status(self, t: float, t_wall: float, sc: _Scores, active_set: set[str], qrows: QPRows, qp: QPResult,
                u: np.ndarray) -> StepResult:
        """Every proposition's status, the barriers with their QP slack, preFailure; the step's result."""
        task = self.task
        bars = qrows.barriers
        slacks = qp.slack if len(qp.slack) == len(bars) else np.zeros(len(bars))
        barriers = tuple([BarrierStatus(b.row.prop, b.lit.pred.source, b.lit.sign, b.h, b.gamma, float(s))
                          for b, s in zip(bars, slacks)])
        slack_rows = tuple([(b.row.prop, float(s)) for b, s in zip(bars, qp.slack) if s > SLACK_TOL])
        statuses = self._statuses(t, sc, active_set)
        satisfied = task.satisfied()
        followed = task.run_props(task.runs[self.followed]) if task.runs else frozenset()
        warnings = pre_failure(StepView(t, task, statuses, slack_rows, qp.ok, qp.status, qrows.bad, satisfied,
                                        followed, self._forecast, sc.need,
                                        self._lost_warnings(t) if self._lost else ()), self.board)
        res = StepResult(
            t, u, self.followed, tuple(s for s in statuses if s.active), statuses, warnings,
            qp.status, (time.perf_counter() - t_wall) * 1e3, satisfied,
            tuple(tuple(tuple(sorted(s)) for s in run.states) for run in task.runs), barriers,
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
            pstate = self.task.pstate
            progressing = any(pstate[n].met_at is not None and t - pstate[n].met_at <= PROGRESS_S
                              for n in self.task.run_props(self.task.runs[cur]))
        return cur, progressing

    def _statuses(self, t: float, sc: _Scores, active_set: set[str]) -> tuple[PropStatus, ...]:
        """Status of every proposition. ``slack`` is always seconds: the time to spare of a pending
        obligation (window end - earliest completion at full control), else None."""
        out = []
        rob, windows, pstate = sc.rob, sc.windows, self.task.pstate
        for name, p in self.task.props.items():
            st = pstate[name]
            w = windows[name]
            sl = None
            scv = None
            pending = w is not None and not past(t, w[1]) and st.violated_at is None
            if p.kind in ("F", "U-reach") and pending and st.met_at is None:
                sl = w[1] - max(t + sc.need(name), w[0])
            elif p.kind in ("G", "U-hold") and pending and not reached(t, w[0]) and rob[name] < 0:
                sl = w[0] - t - sc.need(name)
            if sl is not None and not math.isfinite(sl):
                sl = None
            if name in active_set or sl is not None:
                v = sc.score(name)
                scv = None if abs(v) >= BIG else v
            out.append(PropStatus(
                name, p.text, p.kind, st.armed_at, w, None if w is None else w[1], rob[name], sl,
                name in active_set, st.met_at, st.truth, st.missed, scv, self._queued(p, st),
                self._why.get(name) if self._lost.get(name) is p else None,
            ))
        return tuple(out)

    @staticmethod
    def _queued(p: Proposition, st: PropState) -> tuple[tuple[float, float], ...]:
        """(armed_at, deadline) of the later instances waiting behind the binding one."""
        return tuple((a, a + p.bound.hi) for a in st.queued)  # every kind's window ends at arming + b

    # ------------------------------------------------------------ modifications (core.modify)

    def prepare(self, text: str, *, replace_spec: bool = False) -> _modify.PreparedModification:
        """Parse, findMods and translate (mutates nothing; call it off the control loop); refused if the
        modified task's control step would exceed the step budget."""
        pm = _modify.prepare(self.task, self.vocab, text, self._translate_budgeted,
                             max_propositions=self.options.max_propositions,
                             timeout_s=self.options.translate_timeout_s, replace_spec=replace_spec)
        return self._check_step(pm)

    def apply(self, prepared: _modify.PreparedModification, t: float | None = None,
              give_way: Iterable[str] = ()) -> _modify.ModifyResult:
        """Switch a prepared modification in (call between steps); RetaskError kind "stale" if the spec moved on,
        kind "conflict" if two invariants that still hold could no longer hold together and ``give_way``
        (proposition names or texts) does not name one of each such pair: the one named gives way (lost)."""
        with self._lock:
            t = self.t if t is None else t
            gave, _twin = self._invariant_check(prepared, t, give_way, refuse=True)
            before = set(self._blocked)
            res = _modify.apply(self.task, prepared, t)
            self._given_way.update({n: self.task.props[n] for n in gave if n in self.task.props})
            self._why.update({n: f"it gives way to the invariants it clashes with ({why})" for n, why in gave.items()})
            self._guard_sig = None
            if self._last_input is not None:  # safety first now, not at the next step's arming
                self._guard_step(t, self._last_input[2])
            fb = [_modify.Feedback("given-way", f"{self.task.props[n].text} gives way: {why}; no longer enforced, "
                                   "reported lost") for n, why in gave.items() if n in self.task.props]
            fb += [_modify.Feedback("lost", self._why[n]) for n in self._blocked if n not in before]
            if fb:
                res = replace(res, feedback=res.feedback + tuple(fb))
            self._record(res)
            return res

    def modify(self, text: str, t: float | None = None, dry_run: bool = False,
               replace_spec: bool = False, give_way: Iterable[str] = ()) -> _modify.ModifyResult:
        """Validate and (unless dry_run) apply a modification; raises SpecError and changes nothing
        on bad input. A dry run reports what Apply would refuse (invariants that clash) or give up."""
        prepared = self.prepare(text, replace_spec=replace_spec)
        if not dry_run:
            return self.apply(prepared, t, give_way)
        return self.dry_run(prepared, t, give_way)

    def dry_run(self, prepared: _modify.PreparedModification, t: float | None = None,
                give_way: Iterable[str] = ()) -> _modify.ModifyResult:
        """What applying a prepared modification would do (nothing changes), with Spot's language verdict
        (computed off the lock) and what Apply would refuse or give up. The same ``prepared`` may then be
        applied, or tried on a clone."""
        lang = _modify.explain(self.task, prepared)
        with self._lock:
            t = self.t if t is None else t
            res = _modify.apply(self.task, prepared, t, dry_run=True)
            safety = self._safety_feedback(prepared, t, give_way)
        return replace(res, feedback=res.feedback + ((lang,) if lang is not None else ()) + safety)

    def _invariant_check(self, pm: _modify.PreparedModification, t: float, give_way: Iterable[str],
                         refuse: bool) -> tuple[dict[str, str], Executor | None]:
        """(invariants named to give way -> the clash, the modified twin or None) for ``pm`` switched into a
        copy of this executor. With ``refuse``, a clash of holding invariants not resolved by ``give_way``
        raises RetaskError(kind="conflict") naming both; so does a name that resolves no clash."""
        give_way = list(give_way)
        gs = sum(p.kind == "G" for p in self.task.props.values()) + sum(
            p.kind == "G" for pr in _new_props(pm) for p in pr.props)
        if self.guard is None or (gs < 2 and not give_way):
            if give_way and refuse:
                raise RetaskError("give_way names invariants, but this modification makes none clash",
                                  kind="bad_request")
            return {}, None
        twin = self.dry_copy()
        _modify.apply(twin.task, pm, t)
        names = _resolve_props(twin.task, give_way)
        env = None if self._last_input is None else self._last_input[2]
        skip = set(self._given_way)
        clashes = self.guard.clashes(twin.task, t, env, skip=skip)
        open_ = [c for c in clashes if c.a not in names and c.b not in names]
        if open_ and refuse:
            raise RetaskError("refused: two invariants that still hold would clash: " + "; ".join(
                f"{c.text}: confirm which one gives way (give_way: [\"{c.a}\"] or [\"{c.b}\"])" for c in open_),
                kind="conflict")
        gave = {n: "; ".join(c.text for c in clashes if n in (c.a, c.b)) for n in names}
        idle = [n for n, why in gave.items() if not why]
        if idle and refuse:
            raise RetaskError(f"give_way names {', '.join(idle)}, which clashes with no holding invariant "
                              "(nothing needs to give way)", kind="bad_request")
        twin._given_way.update({n: twin.task.props[n] for n in names})
        twin._union_lost()
        return {n: why for n, why in gave.items() if why}, twin

    def _safety_feedback(self, pm: _modify.PreparedModification, t: float, give_way: Iterable[str]
                         ) -> tuple[_modify.Feedback, ...]:
        """Validate's safety-first verdict: clashing invariants (Apply refuses them unless one gives way),
        the ones named to give way, and the obligations that would be given up for a holding invariant."""
        try:
            gave, twin = self._invariant_check(pm, t, give_way, refuse=False)
        except RetaskError as e:
            return (_modify.Feedback("conflict", e.message),)
        if self.guard is None:
            return ()
        if twin is None:
            twin = self.dry_copy()
            _modify.apply(twin.task, pm, t)
        env = None if self._last_input is None else self._last_input[2]
        out = []
        for c in self.guard.clashes(twin.task, t, env, skip=set(twin._given_way)):
            out.append(_modify.Feedback("conflict", f"{c.text}: Apply is refused unless give_way names the one that "
                                        f"gives way ([\"{c.a}\"] or [\"{c.b}\"])"))
        out += [_modify.Feedback("given-way", f"{twin.task.props[n].text} would give way: {why}")
                for n, why in gave.items()]
        for n, why in self.guard.blocked(twin.task, t, env, skip=twin._given_way).items():
            if n not in self._blocked:
                out.append(_modify.Feedback("lost", f"{why} (would be reported lost at once)"))
        return tuple(out)

    def _record(self, res: _modify.ModifyResult) -> None:
        self.history.append(res)
        if len(self.history) > self.options.history_limit:
            del self.history[: len(self.history) - self.options.history_limit]

    def _check_step(self, pm: _modify.PreparedModification) -> _modify.PreparedModification:
        """Refuse a modification whose control step would exceed ``step_budget_ms``. A predicate change (no
        addition) is judged on its changed rows (``_check_rows``); otherwise the modification is switched
        into a copy of the executor (``dry_copy``), which steps once on the inputs of the last step.
        Measured as this thread's CPU time, so neither a loaded machine nor the control loop holding the GIL
        inflates it; a first figure over the budget is measured once more and the smaller kept. Before the
        first step there is no state to measure on, and the check is skipped; so it is for a change of timing
        bounds only (the step does the same work as before)."""
        budget = self.options.step_budget_ms
        if budget is None or pm.bounds_only:
            return pm
        t0 = time.perf_counter()
        with self._lock:
            last = self._last_input
            if last is None or self.task.version != pm.version:  # a stale modification is refused by apply
                return pm
            if pm.replace_all is None and not pm.additions:
                return self._check_rows(pm, budget, t0)
            twin = self.dry_copy()
        t, x, env, events = last
        _modify.apply(twin.task, pm, t)  # the invariant check is apply's own; this measures the step
        cpu = math.inf
        try:
            with self.dry_lock:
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
        _within_budget(cpu, budget)
        return pm

    def _check_rows(self, pm: _modify.PreparedModification, budget: float, t0: float
                    ) -> _modify.PreparedModification:
        """The step-budget check of a predicate change (no proposition or automaton is added), computed, not
        measured: the last step's CPU time plus what the changed rows cost more, i.e. the compiled operations
        of each changed proposition's new state function (its robustness and every literal's value and
        gradient, an upper bound of its rows) less the old one's, at the CPU cost per operation measured on
        this task when the executor was made (``_op_ms``). Called with the lock held. Timing the rows on the
        last state instead took a fifth of the modification (four CPU-clock reads, each a system call
        here), and a whole trial step on a copy before that two thirds, measuring the unchanged 95 % again."""
        new_fns, old_fns = [], []
        for ch, fn in pm.changes:
            if fn is not None:  # None: bounds only, the same rows
                new_fns.extend(fn if isinstance(fn, tuple) else (fn,))
                old_fns.extend(self._old_functions(ch))
        extra = (_row_ops(new_fns) - _row_ops(old_fns)) * self._op_ms
        cpu = self._last_cpu_ms + max(extra, 0.0)
        pm.ms["step_check"] = (time.perf_counter() - t0) * 1e3
        _within_budget(cpu, budget)
        return pm

    def _old_functions(self, ch) -> list:
        """The running state functions a pi change replaces."""
        task = self.task
        if ch.target == "temporal":
            return [task.props[n].function for n in task.props_at(ch.old_path)]
        trig = [tr for tr in task.triggers.values() if tr.path == ch.old_path]
        return [task.observations[trig[0].observations[ch.index]].function] if trig else []

    # ------------------------------------------------------------ reporting

    def automata(self) -> list[dict]:
        """Each run's automata now: label, and per component its size, current states and LTL (what a
        console's telemetry shows; cheaper than ``snapshot``, which also converts props and history)."""
        with self._lock:
            return [
                {"label": r.label,
                 "components": [{"states": c.aut.num_states, "edges": c.aut.num_edges,
                                 "current": sorted(s), "ltl": c.conj.ltl}
                                for c, s in zip(r.components, r.states)]}
                for r in self.task.runs
            ]

    def snapshot(self) -> dict:
        with self._lock:
            last = self.last
            return {
                "t": self.t,
                "spec": self.spec_text,
                "events": list(self.events),
                "followed": self.followed,
                "run_scores": list(self.run_scores),
                "automata": self.automata(),
                "props": [p.to_dict() for p in (last.props if last else ())],
                "warnings": [w.to_dict() for w in self.board.current()],
                "satisfied_so_far": self.task.satisfied(),
                "history": [h.to_dict() for h in self.history[-50:]],
            }
