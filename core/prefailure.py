"""preFailure: warn before a deadline is missed, and say what modification would fix it.

Kinds: ``deadline`` (an active obligation's time slack is negative: "F[0,30](d_obj < 1) needs 8.2 s
more", with a suggested bound as ready-to-apply spec text), ``what-if`` (an event trigger that is not
true now would, if it fired now, arm an obligation that cannot be met), ``qp-slack`` (a barrier needed
the QP's slack: the bounded control cannot follow it), ``violation`` (a deadline passed or a G/U was
broken), ``branch`` (the same, in a disjunction's alternative that is not followed while another one still
holds), ``barrier`` (a predicate is not finite in this state, so it is left out of the QP) and ``solver``
(the QP failed; the robot holds still). Warnings are deduplicated by
(kind, proposition), keep the time they first appeared, and disappear when they no longer hold.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Set
from dataclasses import dataclass
from typing import Protocol

from core import ast as A
from core.prep import Proposition, node_at, replace_at, with_bound
from core.printer import format_number, format_spec
from core.taskstate import PropStatus, TaskState

SLACK_WARN = 0.05
SLACK_PERSIST_S = 0.5


@dataclass(frozen=True)
class TaskWarning:
    kind: str
    prop: str | None
    text: str
    suggestion: str | None
    t: float

    def to_dict(self) -> dict:
        return {"kind": self.kind, "prop": self.prop, "text": self.text, "suggestion": self.suggestion,
                "t": round(self.t, 6)}


class SpecHolder(Protocol):
    """What a suggested bound is computed from: the running spec and its propositions (the task state, or
    an executor, which exposes its task's)."""

    @property
    def spec(self) -> A.Spec: ...

    @property
    def props(self) -> Mapping[str, Proposition]: ...


@dataclass(frozen=True)
class StepView:
    """What preFailure reads of one control step: the task after the step, the statuses the step reported,
    the QP's outcome, and the forecast in force. ``need(p)`` is the first-order time p's predicates need to
    hold from the current state at full control (inf: the control cannot change them)."""

    t: float
    task: TaskState
    statuses: tuple[PropStatus, ...]
    slack_rows: tuple[tuple[str, float], ...]
    """(proposition, slack) of each barrier row whose QP slack was used."""
    qp_ok: bool
    qp_status: str
    bad_rows: frozenset[str]
    """Propositions left out of the QP because a predicate is not finite in this state."""
    satisfied: bool
    followed_props: Set[str]
    forecast: object | None
    """The latest ``core.predict.Forecast`` (any version; preFailure checks it against the task's)."""
    need: Callable[[str], float]
    lost: tuple[TaskWarning, ...] = ()
    """The executor's ``lost`` reports (obligations given up, with the reason), raised as they are."""


class WarningBoard:
    """Current warnings keyed by (kind, prop): first-seen time kept, cleared when no longer raised."""

    def __init__(self) -> None:
        self._current: dict[tuple[str, str | None], TaskWarning] = {}
        self.log: list[TaskWarning] = []
        self.slack_since: dict[str, float] = {}

    def update(self, raised: list[TaskWarning]) -> tuple[TaskWarning, ...]:
        new: dict[tuple[str, str | None], TaskWarning] = {}
        for w in raised:
            key = (w.kind, w.prop)
            old = self._current.get(key)
            if old is None:
                self.log.append(w)
                if len(self.log) > 2000:
                    del self.log[:1000]
                new[key] = w
            else:
                new[key] = TaskWarning(w.kind, w.prop, w.text, w.suggestion, old.t)
        self._current = new
        return tuple(new.values())

    def current(self) -> tuple[TaskWarning, ...]:
        return tuple(self._current.values())


def window_text(lo: float, hi: float) -> str:
    """A time window for a sentence, ``[0, 26]``, its numbers as the printer writes them in the spec."""
    return f"[{format_number(lo)}, {format_number(hi)}]"


def suggest_bound(task: SpecHolder, pname: str, extra: float, bound: A.Bound | None = None
                  ) -> tuple[str | None, A.Bound | None]:
    """The running spec with this proposition's upper bound raised by ``extra`` seconds (rounded up), or
    set to ``bound``."""
    p = task.props[pname]
    try:
        node = node_at(task.spec.formula, p.path)
    except (IndexError, TypeError):
        return None, None
    if not isinstance(node, (A.Eventually, A.Always, A.Until)):
        return None, None
    hi = node.bound.hi + 1.2 * extra + 1.0 if bound is None else bound.hi
    if not math.isfinite(hi):  # unreachable (the control cannot change h) or unbounded: no bound helps
        return None, None
    new_bound = A.Bound(node.bound.lo, float(math.ceil(hi)))
    formula = replace_at(task.spec.formula, p.path, with_bound(node, new_bound))
    return format_spec(A.Spec(task.spec.lets, formula)), new_bound


_PREDICTED = ("deadline", "predicted-miss", "impossible")


def _needed(task: TaskState, fc) -> frozenset[str] | None:
    """The propositions whose predicted miss matters: with alternatives (the list B) of which the rollout
    meets one (none of its propositions missed or impossible), only those of the alternatives it meets;
    None (all matter) with one run, or when every alternative is predicted to fail (the disjunction is at
    risk: each alternative's warnings say why)."""
    if len(task.runs) < 2:
        return None
    missed = {o.name for o in fc.outcomes if o.missed_at is not None} | set(fc.impossible)
    ok = [props for props in map(task.run_props, task.runs) if not props & missed]
    return frozenset().union(*ok) if ok else None


def _forecast_warnings(task: TaskState, fc) -> list[TaskWarning]:
    """The predictor's warnings that still apply: an obligation met or violated since is dropped (the
    violation warning speaks for it), and so is one re-armed since the prediction. Why ``_needed``: a
    predicted miss in an alternative the disjunction does not need is noise (the depot-1 branch warned for
    30 s while the robot, rightly, delivered to depot 2)."""
    out = []
    needed = _needed(task, fc)
    for w in fc.warnings:
        st = task.pstate.get(w.prop) if w.prop is not None else None
        if st is None or (needed is not None and w.kind in _PREDICTED and w.prop not in needed):
            continue
        if w.kind in ("deadline", "impossible") and (st.violated_at is not None or st.met_at is not None
                                                     or st.armed_at is None):
            continue
        o = fc.outcome(w.prop) if w.kind == "deadline" else None
        if o is not None and abs(o.armed_at - st.armed_at) > 1e-6:
            continue  # about an instance decided since (a later one of a re-fired trigger binds now)
        out.append(w)
    return out


def _status_warnings(v: StepView, first_order: bool) -> list[TaskWarning]:
    """Violations (``branch`` in an alternative no longer needed) and, without a forecast, deadlines an
    active obligation is behind on."""
    out: list[TaskWarning] = []
    t = v.t
    for s in v.statuses:
        p = v.task.props[s.name]
        if s.violated:
            what = "missed its deadline" if p.kind in ("F", "U-reach") else "was violated"
            st = v.task.pstate[s.name]
            missed = [a for a, _m, vio in st.closed if vio is not None] if st.violated_at is None else []
            if missed and st.armed_at is not None:  # a trigger that fired again: say which instance, and what runs
                what += (f" (the instance armed at t = {missed[-1]:.1f} s; the one armed at t = {st.armed_at:.1f} s "
                         "runs on)")
            if s.name not in v.followed_props and v.satisfied:
                # a disjunction's alternative that is no longer needed: say so, but it is no failure
                out.append(TaskWarning("branch", s.name, f"alternative not taken: {p.text} {what}; the task "
                                       "continues on the other alternative", None, t))
            else:
                out.append(TaskWarning("violation", s.name, f"{p.text} {what}", None, t))
            continue
        if (first_order and s.active and p.kind in ("F", "U-reach") and s.met_at is None and s.slack is not None
                and s.slack < 0):
            sugg, nb = suggest_bound(v.task, s.name, -s.slack)
            tail = f"; suggest {window_text(nb.lo, nb.hi)}" if nb else ""
            out.append(TaskWarning("deadline", s.name, f"{p.text} needs {-s.slack:.1f} s more{tail}", sugg, t))
    return out


def _what_if(v: StepView) -> list[TaskWarning]:
    """Event triggers that are not true now: would an obligation they arm be met if they fired now?"""
    out: list[TaskWarning] = []
    task = v.task
    for tname, tr in task.triggers.items():
        if task.tstate[tname].prev or tr.observations or not tr.events:
            continue
        for pname, p in task.props.items():
            if p.trigger != tname or p.kind not in ("F", "U-reach"):
                continue
            st = task.pstate[pname]
            if st.armed_at is not None and st.met_at is None and st.violated_at is None:
                continue  # armed and pending: its own deadline warning speaks for it
            need = v.need(pname)
            if need > p.bound.hi:
                sugg, nb = suggest_bound(task, pname, need - p.bound.hi)
                tail = f"; suggest {window_text(nb.lo, nb.hi)}" if nb else ""
                out.append(TaskWarning(
                    "what-if", pname,
                    f"if {tr.text} happened now, {p.text} would need {need:.1f} s "
                    f"(window {format_number(p.bound.hi)} s){tail}", sugg, v.t))
    return out


def _slack_warnings(v: StepView, since: dict[str, float]) -> list[TaskWarning]:
    """Barriers that have needed the QP's slack for SLACK_PERSIST_S (``since``: when each started to)."""
    worst: dict[str, float] = {}
    for pname, sl in v.slack_rows:
        worst[pname] = max(worst.get(pname, 0.0), sl)
    for pname in list(since):
        if worst.get(pname, 0.0) <= SLACK_WARN:
            del since[pname]
    out: list[TaskWarning] = []
    t = v.t
    for pname, sl in worst.items():
        if sl <= SLACK_WARN:
            continue
        first = since.setdefault(pname, t)
        if t - first >= SLACK_PERSIST_S:  # a barrier re-initialised mid-motion may need slack for a step or two
            out.append(TaskWarning("qp-slack", pname,
                                   f"barrier of {v.task.props[pname].text} has needed QP slack for {t - first:.1f} s "
                                   f"(now {sl:.2f}): the bounded control cannot follow it", None, first))
    return out


def pre_failure(v: StepView, board: WarningBoard) -> tuple[TaskWarning, ...]:
    """The paper's preFailure on one step; returns the current (deduplicated) warnings of ``board``."""
    task = v.task
    raised: list[TaskWarning] = [
        TaskWarning("barrier", p, f"{task.props[p].text} is not finite in this state (overflow, 0/0 or the like): "
                    "it cannot be enforced", None, v.t) for p in sorted(v.bad_rows)]
    fc = v.forecast
    if fc is not None and fc.version != task.version:
        fc = None  # made before the latest modification: the first-order estimate speaks until the next one
    if fc is not None:
        raised.extend(_forecast_warnings(task, fc))
    raised.extend(_status_warnings(v, fc is None))
    raised.extend(_what_if(v))
    raised.extend(_slack_warnings(v, board.slack_since))
    raised.extend(v.lost)
    if not v.qp_ok:
        raised.append(TaskWarning("solver", None, f"QP failed ({v.qp_status}); holding still", None, v.t))
    return board.update(raised)
