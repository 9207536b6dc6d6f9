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
from dataclasses import dataclass

from core import ast as A
from core.barriers import time_needed
from core.prep import node_at, replace_at, with_bound
from core.printer import format_spec

SLACK_WARN = 0.05
SLACK_PERSIST_S = 0.5


@dataclass(frozen=True)
class Warning:
    kind: str
    prop: str | None
    text: str
    suggestion: str | None
    t: float

    def to_dict(self) -> dict:
        return {"kind": self.kind, "prop": self.prop, "text": self.text, "suggestion": self.suggestion,
                "t": round(self.t, 6)}


class WarningBoard:
    """Current warnings keyed by (kind, prop): first-seen time kept, cleared when no longer raised."""

    def __init__(self) -> None:
        self._current: dict[tuple[str, str | None], Warning] = {}
        self.log: list[Warning] = []
        self.slack_since: dict[str, float] = {}

    def update(self, raised: list[Warning]) -> tuple[Warning, ...]:
        new: dict[tuple[str, str | None], Warning] = {}
        for w in raised:
            key = (w.kind, w.prop)
            old = self._current.get(key)
            if old is None:
                self.log.append(w)
                if len(self.log) > 2000:
                    del self.log[:1000]
                new[key] = w
            else:
                new[key] = Warning(w.kind, w.prop, w.text, w.suggestion, old.t)
        self._current = new
        return tuple(new.values())

    def current(self) -> tuple[Warning, ...]:
        return tuple(self._current.values())


def fmt_bound(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def suggest_bound(ex, pname: str, extra: float, bound: A.Bound | None = None) -> tuple[str | None, A.Bound | None]:
    """The running spec with this proposition's upper bound raised by ``extra`` seconds (rounded up), or
    set to ``bound``."""
    p = ex.props[pname]
    try:
        node = node_at(ex.spec.formula, p.path)
    except (IndexError, TypeError):
        return None, None
    if not isinstance(node, (A.Eventually, A.Always, A.Until)):
        return None, None
    hi = node.bound.hi + 1.2 * extra + 1.0 if bound is None else bound.hi
    if not math.isfinite(hi):  # unreachable (the control cannot change h) or unbounded: no bound helps
        return None, None
    new_bound = A.Bound(node.bound.lo, float(math.ceil(hi)))
    formula = replace_at(ex.spec.formula, p.path, with_bound(node, new_bound))
    return format_spec(A.Spec(ex.spec.lets, formula)), new_bound


def _forecast_warnings(ex, fc) -> list[Warning]:
    """The predictor's warnings that still apply: an obligation met or violated since is dropped (the
    violation warning speaks for it), and so is one re-armed since the prediction."""
    out = []
    for w in fc.warnings:
        st = ex.pstate.get(w.prop) if w.prop is not None else None
        if st is None:
            continue
        if w.kind in ("deadline", "impossible") and (st.violated_at is not None or st.met_at is not None
                                                     or st.armed_at is None):
            continue
        out.append(w)
    return out


def pre_failure(ex, t, x, env, statuses, slack_rows, qp, active_set, literal_data,
                bad_rows=frozenset(), satisfied: bool = True) -> tuple[Warning, ...]:
    """The paper's preFailure; returns the current (deduplicated) warnings."""
    raised: list[Warning] = [
        Warning("barrier", p, f"{ex.props[p].text} is not finite in this state (overflow, 0/0 or the like): "
                "it cannot be enforced", None, t) for p in sorted(bad_rows)]
    followed_props = ex.run_props(ex.runs[ex.followed]) if ex.runs else set()
    fc = ex.forecast
    if fc is not None and fc.version != ex.version:
        fc = None  # made before the latest modification: the first-order estimate speaks until the next one
    if fc is not None:
        raised.extend(_forecast_warnings(ex, fc))
    for s in statuses:
        p = ex.props[s.name]
        if s.violated:
            what = "missed its deadline" if p.kind in ("F", "U-reach") else "was violated"
            if s.name not in followed_props and satisfied:
                # a disjunction's alternative that is no longer needed: say so, but it is no failure
                raised.append(Warning("branch", s.name, f"alternative not taken: {p.text} {what}; the task "
                                      "continues on the other alternative", None, t))
            else:
                raised.append(Warning("violation", s.name, f"{p.text} {what}", None, t))
            continue
        if (fc is None and s.active and p.kind in ("F", "U-reach") and s.met_at is None and s.slack is not None
                and s.slack < 0):
            sugg, nb = suggest_bound(ex, s.name, -s.slack)
            tail = f"; suggest [{fmt_bound(nb.lo)}, {fmt_bound(nb.hi)}]" if nb else ""
            raised.append(Warning("deadline", s.name, f"{p.text} needs {-s.slack:.1f} s more{tail}", sugg, t))
    # what-if: event triggers that are not true now
    for tname, tr in ex.triggers.items():
        if ex.tstate[tname].prev or tr.observations or not tr.events:
            continue
        for pname, p in ex.props.items():
            if p.trigger != tname or p.kind not in ("F", "U-reach"):
                continue
            st = ex.pstate[pname]
            if st.armed_at is not None and st.met_at is None and st.violated_at is None:
                continue  # armed and pending: its own deadline warning speaks for it
            need = max((time_needed(hv, 0.0, a, dr, ex.u_min, ex.u_max)
                        for _, hv, a, dr in literal_data(pname)), default=0.0)
            if need > p.bound.hi:
                sugg, nb = suggest_bound(ex, pname, need - p.bound.hi)
                tail = f"; suggest [{fmt_bound(nb.lo)}, {fmt_bound(nb.hi)}]" if nb else ""
                raised.append(Warning(
                    "what-if", pname,
                    f"if {tr.text} happened now, {p.text} would need {need:.1f} s "
                    f"(window {fmt_bound(p.bound.hi)} s){tail}", sugg, t))
    worst: dict[str, float] = {}
    for pname, sl in slack_rows:
        worst[pname] = max(worst.get(pname, 0.0), sl)
    since = ex.board.slack_since
    for pname in list(since):
        if worst.get(pname, 0.0) <= SLACK_WARN:
            del since[pname]
    for pname, sl in worst.items():
        if sl <= SLACK_WARN:
            continue
        first = since.setdefault(pname, t)
        if t - first >= SLACK_PERSIST_S:  # a barrier re-initialised mid-motion may need slack for a step or two
            raised.append(Warning("qp-slack", pname,
                                  f"barrier of {ex.props[pname].text} has needed QP slack for {t - first:.1f} s "
                                  f"(now {sl:.2f}): the bounded control cannot follow it", None, first))
    if not qp.ok:
        raised.append(Warning("solver", None, f"QP failed ({qp.status}); holding still", None, t))
    return ex.board.update(raised)
