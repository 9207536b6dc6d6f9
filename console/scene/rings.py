"""The level sets on the floor: for each active proposition whose predicates are planar distances, the zero
level set of h (thin, grey) and the safe set {x : h(x) >= gamma(t)} (coloured by the proposition's slack,
HIGHLIGHT when selected), with a clickable band under it. ``RingLayer`` owns those handles, the geometry
of the task they were drawn from and which propositions have a ring around which entity."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from console.loop import time_slack
from console.scene.geometry import analyse_formula
from console.scene.shapes import GREY, HIGHLIGHT, RING_HIT, annulus, paint, slack_colour, unit_circle

log = logging.getLogger("retask.console.scene")


class RingLayer:
    """The rings of the task a Session published (``update`` on the render thread, under the scene's lock);
    ``entity_props`` (entity -> propositions with a ring around it) is replaced whole at each update, so a
    click on viser's loop reads one whole map."""

    def __init__(self, server: Any, clicked: Callable[..., Callable[[Any], Any]]):
        self.server = server
        self._clicked = clicked
        self.props: dict[str, dict] = {}
        """'<proposition>_<i>' -> its handles: ``zero``, ``safe`` (line segments) and ``hit`` (the band)."""
        self.entity_props: dict[str, list[str]] = {}
        self._unit = unit_circle()
        self._band = annulus(*RING_HIT)
        self._ring_colour: dict[str, tuple] = {}  # what each barrier ring was last painted in
        self._geom_task: Any = None  # the TaskView the geometry below was built from
        self._geom: dict[str, tuple[list, list]] = {}

    def entity_of(self, prop: str | None) -> str | None:
        """The entity around which ``prop``'s ring is drawn now, if any."""
        return next((e for e, names in self.entity_props.items() if prop in names), None)

    def _geometry(self, task: Any) -> dict[str, tuple[list, list]]:
        """Circles and gauges per proposition of ``task`` (``Session.task``, replaced whole at every
        modification: read without its lock), rebuilt only when that task changes."""
        if task is None or task is self._geom_task:
            return self._geom
        out: dict[str, tuple[list, list]] = {}
        try:
            for name, formula in task.props:
                out[name] = analyse_formula(formula, task.lets)
        except Exception:  # a drawing aid: a failure leaves the rings out, never the scene
            log.exception("proposition geometry failed")
        self._geom_task, self._geom = task, out
        return out

    def _centre(self, c: tuple, ents: dict) -> tuple[float, float] | None:
        if c[0] == "point":
            return c[1], c[2]
        e = ents.get(c[1]) if isinstance(ents, dict) else None
        if not isinstance(e, dict):
            return None
        try:
            return float(e["x"]), float(e["y"])
        except (KeyError, TypeError, ValueError):
            return None

    def _circle(self, key: str, colour: tuple, thickness: float) -> Any:
        return self.server.scene.add_line_segments(
            f"/levelsets/{key}", self._unit, colour, thickness=thickness, thickness_units="screen"
        )

    def _ring(self, key: str, name: str, colour: tuple) -> dict:
        """The two circles of a planar predicate (zero level set, barrier) and the clickable band under the
        barrier ring (a click on it selects the obligation in the panel)."""
        band = self.server.scene.add_mesh_simple(
            f"/levelsets/{key}/hit", *self._band, color=colour, opacity=0.1, side="double",
            cast_shadow=False, receive_shadow=False,
        )
        band.on_click(self._clicked(prop=name))
        return {"zero": self._circle(f"{key}/zero", GREY, 1.5), "safe": self._circle(f"{key}/safe", colour, 3.5),
                "hit": band}

    def _draw_rings(self, name: str, circles: list, colour: tuple, ents: dict, gammas: dict, seen: set,
                    at: dict[str, list[str]]) -> None:
        """The rings of one proposition; ``gammas``: gamma(t) per (proposition, predicate text) this step."""
        thick = 6.0 if colour == HIGHLIGHT else 3.5  # the selected obligation's ring stands out by width too
        for i, c in enumerate(circles):
            centre = self._centre(c["center"], ents)
            if centre is None:
                continue
            key = f"{name}_{i}"
            seen.add(key)
            v = self.props.get(key)
            if v is None:
                v = self.props[key] = self._ring(key, name, colour)
            r = c["r"]
            r_safe = c["circle"].safe_radius(gammas.get((name, c["pred"])))
            cx, cy = centre
            v["zero"].position = (cx, cy, 0.015)
            v["zero"].scale = (max(r, 0.01), max(r, 0.01), 1.0)
            v["safe"].position = v["hit"].position = (cx, cy, 0.02)
            v["safe"].scale = v["hit"].scale = (r_safe, r_safe, 1.0)
            v["safe"].thickness = thick
            if self._ring_colour.get(key) != colour:
                paint(v["safe"], colour)
                v["hit"].color = colour
                self._ring_colour[key] = colour
            for h in v.values():
                h.visible = True
            if c["center"][0] == "entity" and name not in at.setdefault(c["center"][1], []):
                at[c["center"][1]].append(name)

    def update(self, snap: dict, task: Any, st: dict | None, slow: bool, highlight: str | None) -> list[str]:
        """Draw the rings of ``snap``'s active propositions (``task``: the TaskView they come from); returns
        the gauge lines (non-planar predicates still to do, when ``slow``) for the label beside the robot."""
        geom = self._geometry(task)
        # gamma(t) per (proposition, predicate) from the published step's barriers (StepResult.barriers)
        gammas = {(b.get("prop"), b.get("pred")): b.get("gamma") for b in snap.get("barriers") or ()
                  if isinstance(b, dict)}
        ents = snap.get("entities") or {}
        seen: set[str] = set()
        gauge_lines: list[str] = []
        at: dict[str, list[str]] = {}  # entity -> propositions with a ring around it
        for p in snap.get("active") or snap.get("active_props") or []:
            if not isinstance(p, dict):
                continue
            name = str(p.get("name"))
            circles, gauges = geom.get(name, ([], []))
            slack, rob = time_slack(p), p.get("robustness")
            colour = HIGHLIGHT if name == highlight else slack_colour(slack, rob)
            self._draw_rings(name, circles, colour, ents, gammas, seen, at)
            # the label beside the robot: only what is still to do (not met, not already violated)
            if gauges and st is not None and slow and p.get("met_at") is None and not p.get("violated"):
                gauge_lines += [_gauge_line(g, st, slack, rob) for g in gauges]
        for key, v in self.props.items():
            if key not in seen:
                for h in v.values():
                    h.visible = False
        self.entity_props = at  # one assignment: a click on viser's loop reads a whole map
        return gauge_lines


def _gauge_line(g: dict, st: dict, slack: float | None, rob: Any) -> str:
    vals = ", ".join(f"{k} = {float(st.get(k, float('nan'))):.2f}" for k in g["vars"])
    sl = f"{slack:.1f} s to spare" if slack is not None else ""
    h = f"h = {rob:.2f}" if isinstance(rob, (int, float)) else ""
    extra = "  ".join(x for x in (f"[{vals}]" if vals else "", h, sl) if x)
    return f"{g['pred']}   {extra}"
