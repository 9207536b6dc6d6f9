"""The entities in the scene: their bodies, labels and drag handles, who may drag them, and which one is
marked as the selected obligation's. ``EntityLayer`` owns all of it (``entities``, the drag worker, the
refusals); the scene's render thread calls ``update``, viser's loop the drag callbacks."""

from __future__ import annotations

import concurrent.futures
import math
import time
from collections.abc import Callable
from typing import Any

from console.scene.shapes import HIGHLIGHT, cone_mesh

ENTITY_COLOURS = {
    "object": [(210, 40, 40), (40, 90, 210), (150, 60, 200), (20, 150, 150)],
    "depot": [(150, 110, 60), (110, 140, 70), (120, 90, 140)],
    "cone": [(250, 120, 20)],
}
LABEL_CLEARANCE_M = 1.2
LABEL_STACK_M = 0.3
"""Entity labels closer than LABEL_CLEARANCE_M on the floor are raised LABEL_STACK_M above each other."""
HANDLE_MIN_SCALE = 0.6
"""Smallest drag handle (m): the old 0.35 m arrows were hard to grab beside a 0.1 m object."""


def drag_readout(name: str, x: float, y: float) -> str:
    """The label an entity carries while it is dragged: where it would go, in the arena's metres."""
    return f"{name} ({x:.2f}, {y:.2f}) m"


class EntityLayer:
    """Each entity's scene nodes and drag handle; ``entities`` maps its name to them and to where the
    Session has it. A drag goes to ``on_move`` (in order, on one worker thread) when ``may_move`` allows
    the dragging client, else it is put back (``refused_drags`` counts those)."""

    def __init__(self, server: Any, entity_specs: dict, clicked: Callable[..., Callable[[Any], Any]], *,
                 on_move: Callable[[str, float, float, Any], None] | None = None,
                 may_move: Callable[[Any], bool] | None = None):
        self.server = server
        self._entity_specs = entity_specs
        self._clicked = clicked
        self.on_move = on_move
        self.may_move = may_move
        self.refused_drags = 0
        self.entities: dict[str, dict] = {}
        self._moves = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="retask-drag")  # in order
        self._last_notice: dict[Any, float] = {}
        self._marked: str | None = None  # the entity drawn HIGHLIGHT now

    def add(self, name: str, e: dict) -> None:
        s = self.server.scene
        kind = e.get("kind", "object")
        spec = self._entity_specs.get(name)
        r = float(e.get("radius", getattr(spec, "radius", 0.05)) or 0.05)
        z = float(e.get("z", 0.0) or 0.0)
        height = float(getattr(spec, "height", 0.0) or 0.0)
        same_kind = [n for n, v in self.entities.items() if v["kind"] == kind]
        palette = ENTITY_COLOURS.get(kind, [(128, 128, 128)])
        colour = palette[len(same_kind) % len(palette)]
        base = f"/entities/{name}"
        ctrl = s.add_transform_controls(
            base,
            scale=max(HANDLE_MIN_SCALE, 3.5 * r),  # big enough to grab on a laptop screen
            active_axes=(True, True, False),
            disable_rotations=True,
            disable_sliders=False,
            depth_test=False,
            position=(float(e["x"]), float(e["y"]), 0.0),
        )
        body = disc = None
        if kind in ("object", "cone"):  # a floor disc, so that small things are visible from afar
            disc = s.add_cylinder(
                f"{base}/disc",
                radius=max(0.15, 1.5 * r),
                height=0.006,
                color=colour,
                opacity=0.45,
                position=(0, 0, 0.004),
                cast_shadow=False,
                receive_shadow=False,
            )
        if kind == "object":
            s.add_cylinder(
                f"{base}/stand",
                radius=0.01,
                height=max(z - 0.03, 0.01),
                color=(180, 180, 180),
                position=(0, 0, max(z - 0.03, 0.01) / 2),
            )
            body = s.add_box(f"{base}/body", color=colour, dimensions=(2 * r, 2 * r, 0.06), position=(0, 0, z))
        elif kind == "depot":
            hh = height or z or 0.5
            body = s.add_cylinder(
                f"{base}/body", radius=r, height=hh, color=colour, position=(0, 0, hh / 2), opacity=0.85
            )
        elif kind == "cone":
            verts, faces = cone_mesh(r, height or 0.45)
            body = s.add_mesh_simple(f"{base}/body", verts, faces, color=colour)
        label_z0 = max(z, height, 0.3) + 0.2
        label = s.add_label(f"{base}/label", name, position=(0, 0, label_z0), font_screen_scale=0.8)
        mark = disc if disc is not None else body  # what turns HIGHLIGHT when its obligation is selected
        self.entities[name] = {
            "kind": kind,
            "ctrl": ctrl,
            "body": body,
            "mark": mark,
            "mark_colour": colour,
            "mark_opacity": getattr(mark, "opacity", None),
            "label": label,
            "drag_until": 0.0,
            "label_z0": label_z0,
            "level": 0,
            "z": z,
            "last_sent": 0.0,
            "x": float(e["x"]),
            "y": float(e["y"]),
        }

        self._stack_labels()

        @ctrl.on_update
        async def _(event: Any, name: str = name) -> None:
            self.gate_drag(name, event)

        for h in (disc, body):
            if h is not None:
                h.on_click(self._clicked(entity=name))

    def _stack_labels(self) -> None:
        """Neighbours' labels stacked, not drawn over each other (cone1 and cone2 stand 0.6 m apart; a moved
        entity may land beside another): in creation order, each label takes the lowest level that no earlier
        entity within LABEL_CLEARANCE_M holds."""
        placed: list[dict] = []
        for v in self.entities.values():
            taken = {u["level"] for u in placed
                     if math.hypot(u["x"] - v["x"], u["y"] - v["y"]) < LABEL_CLEARANCE_M}
            level = next(k for k in range(len(taken) + 1) if k not in taken)
            if level != v["level"]:
                v["label"].position = (0.0, 0.0, v["label_z0"] + LABEL_STACK_M * level)
            v["level"] = level
            placed.append(v)

    def gate_drag(self, name: str, event: Any) -> None:
        """On viser's loop, after viser applied a client's drag to the shared handle and before it is
        broadcast to the other viewers: a client that may not move things gets the handle put back where
        the Session has the entity (so the broadcast carries the true position); others' drags go on
        to ``op_move`` in order on one worker thread."""
        client = getattr(event, "client", None)
        if self.may_move is None or self.may_move(client):
            self._moves.submit(self.on_drag, name, event)
            return
        self.refused_drags += 1
        ent = self.entities.get(name)
        if ent is not None:
            event.target.position = (ent["x"], ent["y"], 0.0)
        key = getattr(client, "client_id", None)
        now = time.monotonic()
        if client is not None and now - self._last_notice.get(key, -1e9) > 2.0:
            self._last_notice[key] = now
            try:
                client.add_notification(
                    "Locked",
                    "Enter the operator token under 'Operator access' first; nothing moved.",
                    auto_close_seconds=5.0,
                    color="red",
                )
            except Exception:
                pass

    def on_drag(self, name: str, event: Any) -> None:
        ent = self.entities.get(name)
        if ent is None:
            return
        ent["drag_until"] = time.monotonic() + 1.0
        phase = getattr(event, "phase", "update")
        now = time.monotonic()
        x, y = float(event.target.position[0]), float(event.target.position[1])
        label = ent.get("label")
        if label is not None:  # the coordinates under the handle while it moves; the plain name after
            label.text = name if phase == "end" else drag_readout(name, x, y)
        if phase != "end" and now - ent["last_sent"] < 0.1:  # at most 10 moves a second while dragging
            return
        ent["last_sent"] = now
        if self.on_move is not None:
            self.on_move(name, x, y, getattr(event, "client", None))
        if phase == "end":
            ent["drag_until"] = time.monotonic() + 0.3


    def update(self, snap: dict, now: float) -> None:
        ents = snap.get("entities")
        if not isinstance(ents, dict):
            return
        moved = False
        for name, e in ents.items():
            v = self.entities.get(name)
            if v is None or not isinstance(e, dict):
                continue
            try:
                x, y = float(e["x"]), float(e["y"])
            except (KeyError, TypeError, ValueError):
                continue
            moved = moved or (x, y) != (v["x"], v["y"])
            v["x"], v["y"] = x, y  # where the Session has it: what a refused drag is put back to
            if now < v["drag_until"]:
                continue
            v["ctrl"].position = (x, y, 0.0)
            if v["kind"] == "object" and v["body"] is not None:
                z = float(e.get("z", v["z"]) or 0.0)
                v["body"].position = (0.0, 0.0, z)
        if moved:
            self._stack_labels()

    def mark(self, want: str | None) -> None:
        """``want`` (the entity around which the selected obligation's ring is drawn, or None) turns
        HIGHLIGHT; the one marked before gets its own colour back (one at a time)."""
        if want == self._marked:
            return
        for name, on in ((self._marked, False), (want, True)):
            v = self.entities.get(name) if name is not None else None
            if v is None or v["mark"] is None:
                continue
            v["mark"].color = HIGHLIGHT if on else v["mark_colour"]
            if v["mark_opacity"] is not None:
                v["mark"].opacity = 0.9 if on else v["mark_opacity"]
        self._marked = want
