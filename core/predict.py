"""The predictor: "will this obligation be met, and when?", answered by rolling the closed loop forward.

A rollout runs a copy of the executor (``Executor.clone``: same spec, automata and controller, its own
obligation state and QP) on the model from the current state, at a coarser step, until every obligation
it has armed is decided or the horizon (the latest pending deadline plus a margin, capped) is reached.
The running executor is never touched, and nothing here runs inside ``Executor.step``: the session calls
``Predictor.forecast`` off the control loop and hands the result to the executor (``Executor.forecast``,
read by preFailure, and ``Executor.lost``).

Static checks need no rollout (``core.intervals``): a proposition whose every clause has a literal that
cannot hold anywhere inside the state limits is *impossible* (reported as lost, and the controller stops
pursuing it); two armed obligations whose windows overlap while their predicates cannot hold together are
a *conflict*. A suggested bound is offered only when a rollout with that bound meets the obligation.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from core import ast as A
from core.clock import past, reached, step_time
from core.intervals import Bounder, Iv, clause_blocker
from core.prefailure import TaskWarning, suggest_bound, window_text
from core.printer import format_formula
from core.taskstate import window

Advance = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
EnvStep = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""(x before, x after, env) -> env after: how the world's entities respond to the robot (a grasp)."""
REACH = ("F", "U-reach")


@dataclass(frozen=True)
class PredictorConfig:
    dt: float = 0.2
    """Rollout step (s): coarser than the control step; the CBFs' exponential rate (kappa = 2) stays stable."""
    margin_s: float = 5.0
    """Seconds rolled past the latest deadline in view."""
    max_horizon_s: float = 150.0
    """Longest look-ahead (s) of one rollout."""
    fix_slack_s: float = 60.0
    """How much later than its deadline an obligation may be met for a bound change to count as a fix."""
    max_steps: int = 6000
    """Rollout steps one ``forecast`` (or ``feasibility``) call may take over all its rollouts, bound
    searches included: its work is bounded like Spot's (the predictor's budget), whatever the task."""
    timeout_s: float = 20.0
    """Wall-clock bound of one call besides the step budget (a loaded machine); the forecast says truncated."""
    validate_max_steps: int = 1500
    """The step budget of Validate's look-ahead (``feasibility``): an operator waits for that answer."""


class Budget:
    """What one forecast call may still spend: rollout steps, a deadline, and a cancel event (set by the
    session when a modification, a Validate or close must not wait behind the prediction)."""

    __slots__ = ("steps", "deadline", "cancel", "spent_out", "pace")

    def __init__(self, cfg: PredictorConfig, cancel: threading.Event | None = None, steps: int | None = None,
                 pace: Callable[[], float] | None = None):
        self.steps = cfg.max_steps if steps is None else steps
        self.deadline = time.monotonic() + cfg.timeout_s
        self.cancel = cancel
        self.spent_out = False
        self.pace = pace
        """Called before each step; returns the seconds it waited (background work yielding to foreground
        work, see sim2d.task.foreground), which move the deadline: waiting is not work."""

    def spend(self) -> bool:
        """One rollout step: False (and from then on) once the budget is spent, the deadline passed or cancelled."""
        if self.spent_out:
            return False
        if self.pace is not None:
            self.deadline += self.pace()
        self.steps -= 1
        if self.steps < 0 or (self.steps % 64 == 0 and time.monotonic() > self.deadline) or (
                self.cancel is not None and self.cancel.is_set()):
            self.spent_out = True
            return False
        return True


@dataclass(frozen=True)
class Outcome:
    """One obligation's predicted fate: armed at ``armed_at`` (now or later in the rollout), decided at
    ``met_at`` or ``missed_at`` (both None: undecided within the horizon)."""

    name: str
    text: str
    kind: str
    armed_at: float
    deadline: float
    met_at: float | None
    missed_at: float | None

    def to_dict(self) -> dict:
        def f(v):
            return None if v is None or not math.isfinite(v) else round(v, 3)

        return {"name": self.name, "text": self.text, "kind": self.kind, "armed_at": f(self.armed_at),
                "deadline": f(self.deadline), "met_at": f(self.met_at), "missed_at": f(self.missed_at)}


@dataclass(frozen=True)
class Conflict:
    a: str
    b: str
    start: float
    end: float
    text: str


@dataclass(frozen=True)
class Forecast:
    t: float
    version: int
    horizon: float
    outcomes: tuple[Outcome, ...]
    impossible: Mapping[str, str]
    conflicts: tuple[Conflict, ...]
    warnings: tuple[TaskWarning, ...]
    lost: Mapping[str, object] = field(default_factory=dict)
    """Proposition name -> the Proposition object judged impossible (a modification replaces the object,
    so a changed predicate is pursued again until the next forecast)."""
    ms: float = 0.0
    blocked: Mapping[str, str] = field(default_factory=dict)
    """Reach obligations that cannot be met while a holding invariant holds (core.invariants), with the
    reason: the entities as they are at the forecast (the executor checks only when the task changes)."""
    truncated: bool = False
    """The work budget (``PredictorConfig.max_steps`` / ``timeout_s``) or a cancel ended a rollout early."""

    def outcome(self, name: str) -> Outcome | None:
        return next((o for o in self.outcomes if o.name == name), None)

    def to_dict(self) -> dict:
        return {"t": round(self.t, 3), "version": self.version, "horizon": round(self.horizon, 3),
                "outcomes": [o.to_dict() for o in self.outcomes], "impossible": dict(self.impossible),
                "conflicts": [c.text for c in self.conflicts], "ms": round(self.ms, 1)}


# ---------------------------------------------------------------- static checks


def _literals(clause) -> list[tuple[A.Pred, int, frozenset[int]]]:
    return [(lit.pred.source, lit.sign, lit.pred.state_deps) for lit in clause]


def _reason(ex, b: Bounder, pred: A.Pred, sign: int, box, words: Mapping[str, str]) -> str:
    """'d > 1.5 is beyond the 1.1 m reach' (a single limited variable), else a generic sentence."""
    text = format_formula(pred if sign > 0 else A.Not(pred))
    names = ex.vocab.state
    deps = [i for i, n in enumerate(names) if n in _names_in(ex, pred)]
    if len(deps) == 1:
        i = deps[0]
        lo, hi = box[i]
        if math.isfinite(lo) and math.isfinite(hi):
            at = [b.with_box([*b.box[:i], Iv(v, v), *b.box[i + 1:]]).pred(pred).hi * sign for v in (lo, hi)]
            word = words.get(names[i], f"limit of {names[i]}")
            if at[1] >= at[0]:
                return f"{text} is beyond the {hi:g} {word}"
            return f"{text} needs {names[i]} below its minimum {lo:g}"
    return f"{text} cannot hold anywhere inside the state limits"


def _names_in(ex, pred: A.Pred) -> set[str]:
    """State variables a predicate reads (through lets and dist/bearing)."""
    vocab, lets = ex.vocab, ex.scope.lets
    out: set[str] = set()
    seen: set[str] = set()
    todo: list[A.Node] = [pred]
    while todo:
        for n in A.value_nodes(todo.pop()):
            t = type(n)
            if t is A.Name:
                if n.name in vocab.state:
                    out.add(n.name)
                elif n.name in lets and n.name not in seen:
                    seen.add(n.name)
                    todo.append(lets[n.name])
            elif t is A.Call and n.func in A.ENTITY_FUNCTIONS:
                out.update(vocab.position)
                if n.func == "bearing" and vocab.heading:
                    out.add(vocab.heading)
    return out


def impossible_props(ex, box, env, words: Mapping[str, str] = {}) -> dict[str, str]:  # noqa: B006
    """Propositions that cannot hold anywhere inside ``box`` (every clause blocked), with the reason."""
    b = Bounder(ex.scope, box, env)
    out: dict[str, str] = {}
    for name, p in ex.props.items():
        reasons = []
        for clause in p.function.clauses:
            blk = clause_blocker(b, _literals(clause))
            if blk is None:
                break
            reasons.append(_reason(ex, b, blk[0], blk[1], box, words))
        else:
            out[name] = "; ".join(dict.fromkeys(reasons))
    return out


def _hold_span(ex, name: str, w: tuple[float, float]) -> tuple[float, float] | None:
    """When a proposition must hold throughout: a G's window; an F must hold at *some* instant, so it is
    pinned only where another obligation covers its whole window."""
    p = ex.props[name]
    return w if p.kind in ("G", "U-hold") else None


def conflicts(ex, box, env, t: float) -> list[Conflict]:
    """Armed, undecided obligations whose windows overlap while their predicates cannot hold together."""
    b = Bounder(ex.scope, box, env)
    live = _live(ex, t)
    out = []
    for i, (na, pa, wa) in enumerate(live):
        for nb, pb, wb in live[i + 1:]:
            if pa.kind in REACH and pb.kind in REACH:
                continue  # two F's may be met at different instants
            span = _overlap(ex, na, wa, nb, wb)
            if span is None or not _jointly_impossible(b, pa, pb):
                continue
            out.append(Conflict(na, nb, span[0], span[1],
                                f"{pa.text} cannot hold together with {pb.text} (t = {span[0]:.1f} to "
                                f"{span[1]:.1f} s)"))
    return out


def covering_holds(ex, box, env, name: str, span: tuple[float, float], t: float) -> list[tuple[str, float]]:
    """Armed holds (G, the hold side of U) covering all of ``span`` whose predicates cannot hold together
    with ``name``'s: (their name, window end). For an obligation the rollout arms later."""
    b = Bounder(ex.scope, box, env)
    p = ex.props[name]
    out = []
    for n, q in ex.props.items():
        if n == name or q.kind not in ("G", "U-hold"):
            continue
        st = ex.pstate[n]
        w = window(q, st)
        if w is None or past(t, w[1]) or st.violated_at is not None:
            continue
        if w[0] <= span[0] and span[1] <= w[1] and _jointly_impossible(b, p, q):
            out.append((n, w[1]))
    return out


def _overlap(ex, na, wa, nb, wb) -> tuple[float, float] | None:
    ha, hb = _hold_span(ex, na, wa), _hold_span(ex, nb, wb)
    if ha is not None and hb is not None:
        lo, hi = max(ha[0], hb[0]), min(ha[1], hb[1])
        return (lo, hi) if lo <= hi else None
    hold, reach = (ha, wb) if ha is not None else (hb, wa)
    if hold is None:
        return None
    return reach if hold[0] <= reach[0] and reach[1] <= hold[1] else None


def _jointly_impossible(b: Bounder, pa, pb) -> bool:
    return all(clause_blocker(b, _literals(ca) + _literals(cb)) is not None
               for ca in pa.function.clauses for cb in pb.function.clauses)


# ---------------------------------------------------------------- rollout


def _live(ex, t: float) -> list[tuple[str, object, tuple[float, float]]]:
    """(name, proposition, window) of every armed obligation not yet decided at ``t``: its window not over,
    not violated, a reach not met, a U's hold side whose reach side is not met."""
    out = []
    pstate = ex.pstate
    for name, p in ex.props.items():
        st = pstate[name]
        w = window(p, st)
        if w is None or st.violated_at is not None or past(t, w[1]):
            continue
        if p.kind in REACH and st.met_at is not None:
            continue
        if p.kind == "U-hold" and pstate[p.partner].met_at is not None:
            continue
        out.append((name, p, w))
    return out


def _pending(ex, t: float) -> list[tuple[str, float]]:
    """(name, deadline) of every armed, undecided obligation."""
    return [(name, w[1]) for name, _p, w in _live(ex, t)]


def _note_outcomes(ex, first: dict[tuple[str, float], Outcome], t0: float) -> list[float]:
    """After one rollout step: decide the outcomes followed so far (by arming time: a later instance of a
    re-fired trigger may have taken over, ``PropState.fate``), and follow the first instance of every
    proposition armed now or later, with every instance queued behind one followed (a trigger that fired
    again while it was open). Returns the finite deadlines of the outcomes added."""
    out = []
    followed = {n for n, _a in first}
    for key, o in list(first.items()):
        if o.met_at is None and o.missed_at is None:
            fate = ex.pstate[o.name].fate(o.armed_at)
            if fate is not None:
                first[key] = replace(o, met_at=fate[0] if o.kind in REACH else None, missed_at=fate[1])
    for name, p in ex.props.items():
        st = ex.pstate[name]
        if st.armed_at is None:
            continue
        if name not in followed:
            w = window(p, st)
            done = st.violated_at if p.kind not in REACH or st.met_at is None else st.met_at
            if w is None or (done is not None and done < t0):
                continue  # decided before the rollout began: nothing to predict until it is re-armed
            first[(name, st.armed_at)] = Outcome(name, p.text, p.kind, st.armed_at, w[1],
                                                 st.met_at if p.kind in REACH else None, st.violated_at)
            out.append(w[1])
        elif (name, st.armed_at) not in first:
            continue  # re-armed afresh after the followed instance was decided (as before: not followed)
        for a in st.queued:
            if (name, a) not in first:
                first[(name, a)] = Outcome(name, p.text, p.kind, a, a + p.bound.hi, None, None)
                out.append(a + p.bound.hi)
    return [d for d in out if math.isfinite(d)]


def rollout(ex, t: float, x: np.ndarray, env: np.ndarray, events: Collection[str], advance: Advance,
            cfg: PredictorConfig, env_step: EnvStep | None = None, budget: Budget | None = None
            ) -> tuple[list[Outcome], float]:
    """Run the (cloned) executor forward; the first outcome per obligation armed now or later (with the
    instances queued behind it), and the time reached (short of the horizon when ``budget`` ran out).
    ``ex`` is consumed."""
    first: dict[tuple[str, float], Outcome] = {}
    t0 = t
    t_cap = t + cfg.max_horizon_s
    pend = _pending(ex, t)
    t_end = min(t_cap, max((d for _, d in pend if math.isfinite(d)), default=t) + cfg.margin_s)
    ev = frozenset(events)
    idle = 0.0
    x = np.array(x, float)
    env = np.array(env, float)
    k = 0
    while not past(t, t_end):
        if budget is not None and not budget.spend():
            break
        r = ex.step(t, x, env, ev)
        ev = frozenset(e for e in ev if e in events)  # pulses are gone after the first step
        for dl in _note_outcomes(ex, first, t0):
            t_end = min(t_cap, max(t_end, dl + cfg.margin_s))
        x1 = advance(x, r.u, cfg.dt)
        if env_step is not None:
            env = env_step(x, x1, env)
        x = x1
        k += 1
        t = step_time(k, cfg.dt, t0)  # a step count, not a running sum (core.clock)
        idle = idle + cfg.dt if not _live(ex, t) else 0.0
        if idle > 3.0:  # nothing left to do: nothing moves, no trigger can rise
            break
    return list(first.values()), t


def _g_outcomes(outcomes: list[Outcome], t_reached: float) -> list[Outcome]:
    """A G whose window ended inside the rollout without a violation held: mark it met at the window end."""
    out = []
    for o in outcomes:
        if o.kind in ("G", "U-hold") and o.missed_at is None and reached(t_reached, o.deadline):
            o = replace(o, met_at=o.deadline)
        out.append(o)
    return out


# ---------------------------------------------------------------- the predictor


class Predictor:
    """Forecasts for one model: state box, advance function and configuration (no per-run state but a
    cache of bound suggestions, so a persisting miss does not cost two extra rollouts every refresh)."""

    def __init__(self, box: Sequence[tuple[float, float]], advance: Advance, config: PredictorConfig | None = None,
                 limit_words: Mapping[str, str] | None = None, env_model: Callable[[], EnvStep] | None = None):
        self.box = tuple((float(lo), float(hi)) for lo, hi in box)
        self.advance = advance
        self.cfg = config or PredictorConfig()
        self.words = dict(limit_words or {})
        self.env_model = env_model
        """Called once per rollout (the world's state now) for that rollout's ``EnvStep``; None: entities stay."""
        self._fix_cache: dict[tuple, tuple[str | None, str]] = {}

    def forecast(self, ex, t: float, x: np.ndarray, env: np.ndarray, events: Collection[str] = (),
                 cancel: threading.Event | None = None, max_steps: int | None = None,
                 pace: Callable[[], float] | None = None) -> Forecast:
        """``ex`` is the running executor: it is cloned (under its lock) and never changed. The work is
        bounded by ``PredictorConfig.max_steps``/``timeout_s`` and ends early when ``cancel`` is set
        (``Forecast.truncated``); ``pace`` is called between rollout steps (see ``Budget.pace``)."""
        t0 = time.perf_counter()
        budget = Budget(self.cfg, cancel, max_steps, pace)
        base = ex.clone()
        imp = impossible_props(base, self.box, env, self.words)
        base.mark_impossible(imp)
        blocked = {} if base.guard is None else base.guard.blocked(base.task, t, env, skip=base.given_way)
        base.recheck()  # the rollout checks what gives way with the entities where they are now
        con = conflicts(base, self.box, env, t)
        outcomes, t_reached = rollout(base.clone(), t, x, env, events, self.advance, self.cfg, self._env_step(),
                                      budget)
        outcomes = _g_outcomes(outcomes, t_reached)
        warns = self._warnings(base, t, x, env, events, outcomes, imp, con, budget)
        return Forecast(t, base.version, t_reached, tuple(outcomes), imp, tuple(con), tuple(warns),
                        {n: base.props[n] for n in imp}, (time.perf_counter() - t0) * 1e3, blocked,
                        budget.spent_out)

    def _env_step(self) -> EnvStep | None:
        return None if self.env_model is None else self.env_model()

    def _warnings(self, ex, t, x, env, events, outcomes, imp, con, budget: Budget | None = None
                  ) -> list[TaskWarning]:
        out: list[TaskWarning] = []
        for name, why in imp.items():
            p = ex.props[name]
            st = ex.pstate[name]
            if st.violated_at is not None or (p.kind in REACH and st.met_at is not None):
                continue
            out.append(TaskWarning("impossible", name, f"{p.text} cannot be met: {why}; reported as lost (the "
                               "controller no longer pursues it); no bound helps", None, t))
        blocked: dict[str, str] = {}
        for c in con:
            out.append(TaskWarning("conflict", c.a, c.text, None, t))
            for n, other in ((c.a, c.b), (c.b, c.a)):
                blocked.setdefault(n, f"it conflicts with {ex.props[other].text} until t = {c.end:.1f} s")
        warned: set[str] = set()
        for o in outcomes:
            if o.missed_at is None or o.name in imp or o.name in ex.lost or o.name in warned:
                continue  # given up (its own report speaks for it), or already warned: one warning per
                # proposition, its earliest missed instance (the board keys by name)
            warned.add(o.name)
            p = ex.props[o.name]
            armed = o.armed_at <= t + 1e-9  # armed now (a pending pulse arms in the rollout's first step)
            kind = "deadline" if armed else "predicted-miss"
            when = (f"predicted to miss its deadline t = {o.deadline:.1f} s" if p.kind in REACH else
                    f"predicted to break at t = {o.missed_at:.1f} s")
            if not armed:
                when = f"(armed at t = {o.armed_at:.1f} s in the prediction) " + when
            if o.name not in blocked and p.kind in REACH:
                w = (o.armed_at + p.bound.lo, o.deadline)
                for n, end in covering_holds(ex, self.box, env, o.name, w, t):
                    blocked[o.name] = f"it conflicts with {ex.props[n].text} until t = {end:.1f} s"
            sugg, why = (None, blocked[o.name]) if o.name in blocked else (None, "")
            if not why and p.kind in REACH:
                sugg, why = self._fix(ex, o, t, x, env, events, budget)
            elif not why:
                why = "a longer window does not help an invariant that breaks"
            out.append(TaskWarning(kind, o.name, f"{p.text} {when}; {why}", sugg, t))
        return out

    def _fix(self, ex, o: Outcome, t, x, env, events, budget: Budget | None = None) -> tuple[str | None, str]:
        """(suggested spec text, sentence): a bound the rollout confirms, or why none is offered."""
        p = ex.props[o.name]
        key = (o.name, ex.version, p.bound, round(o.armed_at, 3))
        hit = self._fix_cache.get(key)
        if hit is not None:
            return hit
        if len(self._fix_cache) > 256:
            self._fix_cache.clear()
        res = self._search_fix(ex, o, t, x, env, events, budget)
        if budget is None or not budget.spent_out:  # a search cut short is not an answer to remember
            self._fix_cache[key] = res
        return res

    def _search_fix(self, ex, o: Outcome, t, x, env, events, budget: Budget | None = None
                    ) -> tuple[str | None, str]:
        p = ex.props[o.name]
        loose = A.Bound(p.bound.lo, p.bound.hi + self.cfg.fix_slack_s)
        met = self._met_with(ex, o, loose, t, x, env, events, budget)
        if budget is not None and budget.spent_out:
            return None, "the prediction's work budget ran out before a bound could be checked"
        if met is None:
            return None, f"no bound up to {window_text(loose.lo, loose.hi)} helps in the prediction"
        need = met - o.armed_at
        hi = float(math.ceil(max(need * 1.1, need + 1.0)))
        nb = A.Bound(p.bound.lo, max(hi, p.bound.hi + 1.0))
        text, sb = suggest_bound(ex, o.name, 0.0, nb)
        needs = f"needs >= {window_text(p.bound.lo, math.ceil(need))}"
        if math.ceil(need) <= p.bound.hi:  # Why: "needs [0, 20]" of a [0, 40] window contradicts itself
            needs = (f"with a longer window the prediction meets it {need:.1f} s after arming (on another course: "
                     f"its window {window_text(p.bound.lo, p.bound.hi)} is long enough for that)")
        if text is None or self._met_with(ex, o, nb, t, x, env, events, budget) is None:
            nbt = window_text(nb.lo, nb.hi)
            return None, f"{needs}, but with {nbt} the prediction still misses; no bound suggested"
        return text, f"{needs}; suggest {window_text(sb.lo, sb.hi)} (checked by the prediction)"

    def _met_with(self, ex, o: Outcome, bound: A.Bound, t, x, env, events, budget: Budget | None = None
                  ) -> float | None:
        """When the obligation is met in a rollout with its proposition (and its Until partner) given ``bound``."""
        c = ex.clone()
        p = c.props[o.name]
        for n, q in list(c.props.items()):
            if q.path == p.path and q.trigger == p.trigger:
                c.task.change_prop(n, q.function, bound, q.text)
        cfg = replace(self.cfg, max_horizon_s=max(self.cfg.max_horizon_s, bound.hi + self.cfg.margin_s))
        outs, _ = rollout(c, t, x, env, events, self.advance, cfg, self._env_step(), budget)
        hit = next((q for q in outs if q.name == o.name and abs(q.armed_at - o.armed_at) < 1e-6), None)
        return None if hit is None else hit.met_at


def feasibility(predictor: Predictor, ex, t: float, x: np.ndarray, env: np.ndarray,
                events: Collection[str] = (), cancel: threading.Event | None = None
                ) -> tuple[bool, str, str | None]:
    """Validate's verdict on an edited executor (a clone with the modification applied): (feasible, text,
    a confirmed fix as spec text or None)."""
    fc = predictor.forecast(ex, t, x, env, events, cancel, predictor.cfg.validate_max_steps)
    bad = [w for w in fc.warnings if w.kind in ("impossible", "conflict", "deadline", "predicted-miss")]
    past = [o for o in fc.outcomes if o.kind in REACH and o.missed_at is not None and o.deadline < t]
    lines = [f"{o.text}: the deadline t = {o.deadline:.1f} s is already past (now {t:.1f} s)" for o in past]
    lines += [w.text for w in bad]
    lines += [f"{why} (it would be reported lost)" for n, why in fc.blocked.items() if n not in ex.lost]
    note = (f" (the prediction stopped at t = {fc.horizon:.1f} s: its work budget; later obligations are not "
            "checked)") if fc.truncated else ""
    if lines:
        fix = next((w.suggestion for w in bad if w.suggestion), None)
        return False, "infeasible: " + " | ".join(dict.fromkeys(lines)) + note, fix
    n = sum(1 for o in fc.outcomes if o.met_at is not None)
    return True, (f"feasible: the prediction meets every obligation in view ({n} met by t = {fc.horizon:.1f} s, "
                  f"{fc.ms:.0f} ms){note}"), None
