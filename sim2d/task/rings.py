"""Level-set rings: which predicates are circles on the floor, how big the barrier ring is, what colour an
obligation's ring is. One copy for the console's 3-D page (console/scene.py) and the Foxglove scene of the
MCAP log (sim2d/task/foxglove_scene.py).

Why one copy: the two had drifted. The page read a ``Neg(Num)`` literal (``dist(-(1), 2)``) and the log
did not, lets were followed 20 deep on the page and 32 in the log, the log coloured a ring by any slack
(the page by a reach's only) in colours without the page's 3:1 contrast against the floor.

A planar predicate compares a planar distance (``dist(E)``, ``dist(px, py)``, or a let naming one) with a
number: h = sign * (dist - r), sign -1 for a reach (the goal is the disc of radius r) and +1 for a keep-out.
The barrier ring is the edge of the current safe set {x : h(x) >= gamma(t)}: radius r - gamma for a reach,
r + gamma for a keep-out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from core import ast as A

MAX_LET_DEPTH = 32
"""Lets referring to lets: how deep a distance is looked for (a valid spec has no cycles; this bounds it)."""

FLOOR = (235, 235, 230)
"""The floor's colour: every ring colour keeps a contrast of at least RING_CONTRAST_MIN against it."""
RING_CONTRAST_MIN = 3.0
"""WCAG 2's minimum for graphics (1.4.11). Why: the old green (2.5:1) and amber (1.8:1) rings nearly
vanished on the light floor, so a ring that turned from red to amber or green after a fix looked gone."""
GREEN = (20, 130, 50)
AMBER = (180, 100, 0)
RED = (200, 30, 30)
GREY = (110, 110, 110)
SLACK_TIGHT_S = 5.0
"""Slack (seconds) below which a goal is drawn amber."""
SAFE_RADIUS_RANGE = (0.01, 100.0)
"""The barrier ring's radius is clipped to this (m): a huge gamma must not draw a ring across the world."""


@dataclass(frozen=True)
class Circle:
    """A planar predicate as a circle on the floor: h = sign * (dist(centre) - r).

    ``centre`` is ``("entity", E)`` or ``("point", x, y)``; ``sign`` is -1 for a reach, +1 for a keep-out.
    """

    centre: tuple
    r: float
    sign: int

    @property
    def inside(self) -> bool:
        """True for a reach (the goal is inside the circle)."""
        return self.sign < 0

    def safe_radius(self, gamma: float | None) -> float:
        """The barrier ring's radius at gamma(t): r - gamma (reach) or r + gamma (keep-out), clipped to
        SAFE_RADIUS_RANGE; r itself when gamma is unknown."""
        lo, hi = SAFE_RADIUS_RANGE
        if not isinstance(gamma, (int, float)) or not math.isfinite(gamma):
            return max(lo, min(self.r, hi))
        return max(lo, min(self.r + self.sign * gamma, hi))


def literal(e: Any) -> float | None:
    """The value of a number literal (``2``, ``-1.5``, ``-(1.5)``: ``Neg(Num)``), else None."""
    if isinstance(e, A.Num):
        return float(e.value)
    if isinstance(e, A.Neg) and isinstance(e.arg, A.Num):
        return -float(e.arg.value)
    return None


def planar_centre(expr: Any, lets: Mapping[str, Any]) -> tuple | None:
    """``("entity", E)`` or ``("point", x, y)`` if ``expr`` is a planar distance (through lets), else None."""
    depth = 0
    while isinstance(expr, A.Name) and expr.name in lets and depth < MAX_LET_DEPTH:
        expr, depth = lets[expr.name], depth + 1
    if not (isinstance(expr, A.Call) and expr.func == "dist"):
        return None
    if len(expr.args) == 1 and isinstance(expr.args[0], A.Name):
        return ("entity", expr.args[0].name)
    xy = [literal(a) for a in expr.args]
    if len(xy) == 2 and None not in xy:
        return ("point", xy[0], xy[1])
    return None


def planar_circle(pred: Any, lets: Mapping[str, Any]) -> Circle | None:
    """The circle of a predicate that compares a planar distance with a number (either side, through
    ``lets``: every let in force, parsed); None for any other predicate (d, z, beta, two distances...)."""
    r_right, r_left = literal(pred.right), literal(pred.left)
    if r_right is not None:
        dist_side, r, dist_left = pred.left, r_right, True
    elif r_left is not None:
        dist_side, r, dist_left = pred.right, r_left, False
    else:
        return None
    centre = planar_centre(dist_side, lets)
    if centre is None or not (math.isfinite(r) and r >= 0):
        return None
    below = pred.op in ("<", "<=")  # h = right - left for < and <=, left - right for > and >=
    return Circle(centre, r, -1 if below == dist_left else 1)


def slack_colour(slack: float | None, robustness: float | None) -> tuple[int, int, int]:
    """Green / amber / red for an obligation: by time slack when known, else by the sign of h (grey: unknown)."""
    if slack is not None and math.isfinite(slack):
        if slack < 0:
            return RED
        if slack < SLACK_TIGHT_S:
            return AMBER
        return GREEN
    if robustness is not None and math.isfinite(robustness):
        return GREEN if robustness >= 0 else RED
    return GREY


def _field(p: Any, name: str) -> Any:
    return p.get(name) if isinstance(p, Mapping) else getattr(p, name, None)


def reach_slack(p: Any) -> float | None:
    """Seconds to spare of a reach obligation (F or the reach side of U) that is not met yet, else None;
    ``p`` is a proposition's status (``core.runtime.PropStatus`` or its telemetry dict).

    The core's ``PropStatus.slack`` is always seconds (None when there is no pending deadline); this keeps
    the rings (and the console's panels) to reach obligations, the ones a deadline warning is about."""
    try:
        sl = float(_field(p, "slack"))
    except (TypeError, ValueError):
        return None
    if not math.isfinite(sl) or _field(p, "kind") not in ("F", "U-reach") or _field(p, "met_at") is not None:
        return None
    return sl


def obligation_colour(p: Any) -> tuple[int, int, int]:
    """The ring colour of a proposition's status: ``slack_colour`` of its reach slack and robustness."""
    rob = _field(p, "robustness")
    return slack_colour(reach_slack(p), rob if isinstance(rob, (int, float)) else None)


def rgba(colour: tuple[int, int, int], alpha: float = 1.0) -> tuple[float, float, float, float]:
    """An sRGB colour of 0-255 channels as 0-1 floats with ``alpha`` (Foxglove's Color)."""
    return (colour[0] / 255, colour[1] / 255, colour[2] / 255, float(alpha))


def contrast_ratio(a: tuple[int, int, int], b: tuple[int, int, int]) -> float:
    """WCAG 2 contrast ratio of two sRGB colours (1 = the same, 21 = black on white)."""

    def lum(c: tuple[int, int, int]) -> float:
        ch = [v / 255 for v in c]
        lin = [v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4 for v in ch]
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]

    hi, lo = sorted((lum(a), lum(b)), reverse=True)
    return (hi + 0.05) / (lo + 0.05)
