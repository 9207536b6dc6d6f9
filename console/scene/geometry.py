"""Which propositions are rings on the floor and which are gauges beside the robot (pure: a proposition's
state formula and the lets in force in, circles and gauges out)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from core import ast as A
from core.printer import format_formula
from sim2d.robot.stretch import JOINT_NAMES
from sim2d.task.rings import planar_circle


def _names_read(expr: Any, lets: Mapping[str, Any]) -> set[str]:
    """The names ``expr`` reads (state variables, entities), looking through the lets it uses."""
    out: set[str] = set()
    seen: set[str] = set()
    todo = [expr]
    while todo:
        for n in A.walk(todo.pop()):
            if not isinstance(n, A.Name):
                continue
            if n.name not in lets:
                out.add(n.name)
            elif n.name not in seen:
                seen.add(n.name)
                todo.append(lets[n.name])
    return out


def analyse_formula(formula: Any, lets: Mapping[str, Any]) -> tuple[list[dict], list[dict]]:
    """Split a proposition's state formula into planar circles and non-planar gauges.

    circle: ``{"center": ("entity", E) | ("point", x, y), "r": r, "inside": bool, "pred": text, "circle":
    sim2d.task.rings.Circle}`` (``sim2d.task.rings.planar_circle``: the same rings as the Foxglove log);
    gauge: ``{"vars": ["d", ...], "pred": text}`` (the joints it reads). ``lets``: every let in force,
    parsed (``sim2d.task.session.TaskView.lets``); ``pred`` is the predicate as the barriers name it.
    """
    circles, gauges = [], []
    for p in A.predicates(formula):
        text = format_formula(p)
        c = planar_circle(p, lets)
        if c is not None:
            circles.append({"center": c.centre, "r": c.r, "inside": c.inside, "pred": text, "circle": c})
            continue
        names = _names_read(p.left, lets) | _names_read(p.right, lets)
        gauges.append({"vars": [j for j in JOINT_NAMES if j in names], "pred": text})
    return circles, gauges
