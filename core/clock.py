"""Time at the ends of windows (issue 18 §5): the one rule the executor, the predictor and the monitor share.

The paper's system is discrete in time (§II-A, x_{t+1} = f(x_t) + g(x_t) u_t): an obligation's window
[t_e + a, t_e + b] is judged on the control steps whose times lie in it, ends included (a point window
[16, 16] is the one step at 16 s). Step times are made from an integer step count (``step_time``: k * dt,
not a running sum, which drifts: 320 sums of 0.05 give 16.000000000000092), and a time is compared with a
window end within ``TIME_EPS``, so the float error of t_e + a (or of a time read back from the log)
never moves a step across an end. TIME_EPS (1 us) is far below any control step and far above the float
error of times within a day (~1e-11 s), so the rule is the exact one on the step grid.

Every function works on floats and, element-wise, on numpy arrays (the monitor judges whole traces).
"""

from __future__ import annotations

TIME_EPS = 1e-6
"""Seconds: two times closer than this are the same instant."""


def step_time(k: int, dt: float, t0: float = 0.0) -> float:
    """The time of control step ``k`` (an integer count from ``t0``): one multiplication, no drift."""
    return t0 + k * dt


def reached(t, start):
    """``t`` is at or after ``start`` (a window has begun at t)."""
    return t >= start - TIME_EPS


def past(t, end):
    """``t`` is after ``end`` (a window that ends at ``end`` is over at t; at ``end`` itself it is not)."""
    return t > end + TIME_EPS


def in_window(t, start, end):
    """``t`` lies in [start, end], both ends included (``start == end``: a point window)."""
    return (t >= start - TIME_EPS) & (t <= end + TIME_EPS)
