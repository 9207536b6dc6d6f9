"""Safety first, by construction: which obligations give way to the invariants that still hold.

The paper's CBF-QP ranks safety rows (G, the hold side of U) above liveness rows (F, the reach side of U)
only through slack weights; a liveness obligation that cannot be met while a holding invariant holds
keeps pulling the robot into that invariant's barrier until something gives. Here that is decided before
the barrier binds (issue: a keep-out entered after an added ``F`` that no run could meet while it held):

- a reach obligation (F, U-reach) whose whole remaining window lies inside the window of a holding ``G``
  whose predicate cannot hold together with its own (interval bounds over the state box, refined by
  bisection: ``core.intervals.may_hold``) is *given up*: reported lost with the reason, no barrier, no pull;
- two holding invariants that cannot hold together over overlapping windows are a *clash*: the operator
  must say which one gives way (``give_way`` of a modification); the one named is given up.

Static and conservative: "cannot" is claimed only when the bounds prove it, with the entities where they
are now. Everything here reads a ``TaskState`` and returns values; the executor owns what is given up.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from core.intervals import Bounder, may_hold
from core.taskstate import TaskState, window

REACH = ("F", "U-reach")


@dataclass(frozen=True)
class Clash:
    """Two holding invariants ``a``, ``b`` that cannot hold together from ``start`` to ``end``."""

    a: str
    b: str
    start: float
    end: float
    text: str


def _lits(clause) -> list:
    return [(lit.pred.source, lit.sign, lit.pred.state_deps) for lit in clause]


class InvariantGuard:
    """The static checks for one state box, with a cache of pair verdicts (a proposition's function and the
    entities' positions decide one; a modification replaces the function object)."""

    def __init__(self, box: Sequence[tuple[float, float]]):
        self.box = tuple((float(lo), float(hi)) for lo, hi in box)
        self._cache: dict[tuple, tuple] = {}

    def jointly_impossible(self, task: TaskState, fa, fb, env) -> bool:
        """No clause of ``fa`` can hold together with a clause of ``fb`` anywhere inside the box."""
        key = (id(fa), id(fb), None if env is None else tuple(env))
        hit = self._cache.get(key)
        if hit is not None:
            return hit[2]
        b = Bounder(task.scope, self.box, env)
        res = all(not may_hold(b, _lits(ca) + _lits(cb)) for ca in fa.clauses for cb in fb.clauses)
        if len(self._cache) > 512:
            self._cache.clear()
        self._cache[key] = (fa, fb, res)  # the functions kept alive: their ids stay theirs
        return res

    def holding(self, task: TaskState, t: float, skip: Iterable[str] = (), potential: bool = False
                ) -> list[tuple[str, object, tuple]]:
        """(name, proposition, window) of every armed G that still holds at ``t`` and whose window is not over;
        with ``potential`` also every G under a trigger not armed now, its window from ``t`` on (the trigger
        may fire at any instant, so any later window may overlap)."""
        out = []
        skip = set(skip)
        for name, p in task.props.items():
            if p.kind != "G" or name in skip:
                continue
            st = task.pstate[name]
            w = window(p, st)
            if w is None and potential and p.trigger is not None:
                out.append((name, p, (t + p.bound.lo, float("inf"))))
                continue
            if w is None or t > w[1] or st.violated_at is not None or st.met_at is not None:
                continue
            out.append((name, p, w))
        return out

    def blocked(self, task: TaskState, t: float, env, skip: Iterable[str] = ()) -> dict[str, str]:
        """Reach obligations that cannot be met without breaking a holding G (name -> reason); ``skip``:
        invariants already given up."""
        gs = self.holding(task, t, skip)
        if not gs:
            return {}
        out: dict[str, str] = {}
        for name, p in task.props.items():
            if p.kind not in REACH:
                continue
            st = task.pstate[name]
            w = window(p, st)
            if w is None or t > w[1] or st.met_at is not None or st.violated_at is not None:
                continue
            lo = max(t, w[0])
            for _gname, g, gw in gs:
                if gw[0] <= lo and w[1] <= gw[1] and self.jointly_impossible(task, p.function, g.function, env):
                    out[name] = (f"{p.text} cannot be met while {g.text} holds (until t = {gw[1]:.1f} s): "
                                 f"given up for the invariant")
                    break
        return out

    def clashes(self, task: TaskState, t: float, env, skip: Iterable[str] = ()) -> list[Clash]:
        """Pairs of holding invariants whose windows overlap (from ``t`` on) while they cannot hold together,
        an invariant its trigger may still arm included."""
        gs = self.holding(task, t, skip, potential=True)
        out = []
        for i, (na, pa, wa) in enumerate(gs):
            for nb, pb, wb in gs[i + 1:]:
                lo, hi = max(wa[0], wb[0], t), min(wa[1], wb[1])
                if lo <= hi and self.jointly_impossible(task, pa.function, pb.function, env):
                    when = (f"from t = {lo:.1f} to {hi:.1f} s" if hi < float("inf")
                            else "once the trigger arms it")
                    out.append(Clash(na, nb, lo, hi, f"{pa.text} ({na}) and {pb.text} ({nb}) cannot hold together "
                                                     f"{when}"))
        return out
