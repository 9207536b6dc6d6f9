"""Time-varying CBF templates, instantiated per active proposition at run time.

A template is re-initialised (new start value and target time) when its proposition becomes active,
is re-armed by its trigger, or is changed by a modification, instead of re-synthesising anything.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.control import KAPPA, Row, max_rate

SAFETY_MARGIN = 0.02
"""A holding invariant's barrier is h >= SAFETY_MARGIN (in the predicate's units), not h >= 0. Why: the CBF
condition holds for the commanded planar velocity, but the differential drive turns toward it while it
moves, and physics integrates that over a 50 ms step; hugging a keep-out while going round it put the
base 7 mm inside (measured: ``bench/safety.py``). With the margin the predicate itself stays true."""
LEAD = 1.3  # aim to finish in LEAD x the minimum time at full control
PAD = 2.0  # seconds added to that: time for a differential drive to turn toward a new goal


@dataclass(frozen=True)
class Schedule:
    """gamma(t): holds ``h0`` until ``t_start``, then ramps linearly to ``eps`` at ``t_goal``."""

    t_start: float
    t_goal: float
    h0: float
    eps: float

    def gamma(self, t: float) -> tuple[float, float]:
        if self.h0 >= self.eps:
            return 0.0, 0.0
        if t <= self.t_start:
            return self.h0, 0.0
        if t >= self.t_goal:
            return self.eps, 0.0
        rate = (self.eps - self.h0) / (self.t_goal - self.t_start)
        return self.h0 + rate * (t - self.t_start), rate


def time_needed(h: float, target: float, a: np.ndarray, drift_term: float, u_min, u_max) -> float:
    """Seconds to raise h to ``target`` at the bounded control, to first order."""
    if h >= target:
        return 0.0
    rate = max_rate(a, drift_term, u_min, u_max)
    if rate <= 1e-9:
        return float("inf")
    return (target - h) / rate


def make_schedule(t: float, h: float, eps: float, need: float, lo: float, hi: float) -> Schedule:
    """Ramp so that h reaches eps by max(window start, now + LEAD*need + PAD), but before the deadline."""
    margin = min(0.5, 0.1 * max(hi - lo, 0.0))
    span = LEAD * need + PAD
    goal = max(lo, t + span)
    goal = min(goal, hi - margin) if np.isfinite(hi) else goal
    goal = max(goal, t + 1e-3)
    start = max(t, goal - LEAD * need)  # hold for PAD first (a diff drive turns before it gets going)
    return Schedule(start, goal, h, eps)


def barrier_row(prop: str, h: float, a: np.ndarray, drift_term: float, sched: Schedule | None, t: float,
                safety: bool = False, margin: float = 0.0) -> Row:
    """Exponential CBF on b = h - gamma(t):  a u - dgamma/dt >= -kappa (h - gamma) - drift; without a
    schedule gamma is the constant ``margin``."""
    if sched is None:
        return Row(prop, a, -KAPPA * (h - margin) - drift_term, safety)
    g, gdot = sched.gamma(t)
    return Row(prop, a, gdot - KAPPA * (h - g) - drift_term, safety)


def circulate(u_nom: np.ndarray, a: np.ndarray, cols: tuple[int, int]) -> np.ndarray:
    """Turn the part of u_nom that pushes into a safety barrier into motion along it (planar columns).

    Why: with a goal straight behind an obstacle, CBF-QP control stops at the obstacle (the classic
    deadlock); sliding along the barrier's tangent keeps the same speed and goes around it.
    """
    i, j = cols
    inward = float(a @ u_nom)
    n2 = a[i] * a[i] + a[j] * a[j]
    if inward >= 0.0 or n2 < 1e-12:
        return u_nom
    out = u_nom - (inward / float(a @ a)) * a
    n = np.hypot(a[i], a[j])
    ti, tj = -a[j] / n, a[i] / n
    # Why a dead band: with the pull straight into the barrier (a goal at a keep-out's centre) the tangential
    # remainder is rounding noise, its sign flipped every step, and the base was commanded +-full speed
    # sideways in turn; the differential drive, chasing that, broke through the barrier by 3 cm. Near
    # head-on the side is fixed (counter-clockwise), so the base slides one way.
    if out[i] * ti + out[j] * tj < -0.1 * abs(inward) / n:
        ti, tj = -ti, -tj
    out = out.copy()
    out[i] += abs(inward) / n * ti
    out[j] += abs(inward) / n * tj
    return out
