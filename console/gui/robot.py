"""The robot's folders: Robot (status, Pause / Resume / Step / Reset, the speed limit), Entities (x, y per
movable entity) and Events (one button per event of the running spec)."""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

from console.actions import DONE, REFUSED
from console.gui.text import RELEASE_LABEL, T_FMT, _mode_text, _num, _step_text, _verdict, event_names, facts, t_format
from console.wire import SPEED_PERCENT_MAX, SPEED_PERCENT_MIN
from core.errors import RetaskError


class RobotPanel:
    def __init__(self, host: Any):
        self.host = host
        self.app = host.app
        g = host.gui
        with g.add_folder("Robot"):
            self.status = g.add_markdown("")
            self.b_pause = g.add_button("Pause", icon=None)
            self.b_resume = g.add_button("Resume", color="green")
            self.b_step = g.add_button("Step 1", hint="advance one control step (only while paused)")
            self.b_reset = g.add_button("Reset…", hint="back to the scenario start and spec (asks first)")
            self.speed = g.add_slider(
                "Speed limit [%]",
                min=SPEED_PERCENT_MIN,
                max=SPEED_PERCENT_MAX,
                step=5,
                initial_value=SPEED_PERCENT_MAX,
                hint="share of the base and joint velocity bounds the controller may use",
            )
        if self.app.replay is not None:  # Why: a replay has no robot to step, reset or slow (issue 21 §4)
            self.b_step.visible = self.b_reset.visible = self.speed.visible = False
        self.b_pause.on_click(self._on_pause)
        self.b_resume.on_click(host.queued("Resume", lambda ev: _mode_text(host.call("resume"))))
        self.b_step.on_click(host.queued("Step 1", lambda ev: _step_text(host.call("step", n=1))))
        self.b_reset.on_click(self._on_reset_click)
        self.speed.on_update(self._on_speed)

    def update(self, snap: dict) -> None:
        con, mode, _, _ = facts(snap)
        replay = self.app.replay is not None
        self.b_pause.disabled = mode != "running"
        self.b_resume.disabled = mode == "running"
        self.b_step.disabled = mode != "paused" or replay
        self.b_resume.label = (
            "Play" if replay else RELEASE_LABEL if mode == "run-stopped" else "Resume"
        )
        rate = con.get("step_rate_hz")
        sms = snap.get("step_ms") if isinstance(snap.get("step_ms"), dict) else {}
        last_ms = sms.get("last", con.get("step_ms_last"))
        med_ms = sms.get("median", con.get("step_ms_median"))
        p99_ms = sms.get("p99", con.get("step_ms_max"))
        hz = 1 / con["dt"] if con.get("dt") else None
        self.status.content = (
            f"**t = {_num(snap.get('t'), t_format(con.get('dt')))} s** · **{mode}** · control step {_num(last_ms)} ms "
            f"(median {_num(med_ms)}, p99 {_num(p99_ms)} ms) · "
            f"{_num(rate, '{:.0f}')} of {_num(hz, '{:.0f}')} steps/s"
            + (f" · {con.get('overruns')} overruns" if con.get("overruns") else "")
            + _verdict(snap)
        )
        sp = snap.get("speed_scale")
        if isinstance(sp, (int, float)) and abs(float(self.speed.value) - sp * 100.0) > 1e-6:
            self.speed.value = round(sp * 100.0)  # another browser, the API, or a reset changed it
        if replay:  # a replay changes nothing: every control that would is off (the ops refuse them too)
            self.b_reset.disabled = self.speed.disabled = True

    def _on_pause(self, ev: Any) -> None:
        """Not queued either: pausing must not wait behind a Validate (thread pool, as on main: it may wait
        one control period for a step in progress, which viser's event loop must not)."""
        r = self.host.run(ev, "Pause", "pause")
        if r is not None:
            self.host.actions.record("Pause", DONE, _mode_text(r), getattr(ev, "client_id", None))

    async def _on_reset_click(self, ev: Any) -> None:
        """Reset asks first, in a dialog shown only to the browser that clicked."""
        client = getattr(ev, "client", None)
        if client is None or not self.host.allowed(ev):
            return
        modal = client.gui.add_modal("Reset the run?")
        with modal:
            client.gui.add_markdown(
                "Back to the scenario's start and its starting spec: the robot, the entities, every "
                "modification and event so far are discarded. A RUN-STOP stays engaged."
            )
            yes = client.gui.add_button("Reset now", color="red")
            no = client.gui.add_button("Cancel")

        async def confirm(e: Any) -> None:
            modal.close()
            self.host.submit(e, "Reset", lambda: self._do_reset(e))

        async def cancel(e: Any) -> None:
            modal.close()
            self.host.actions.record("Reset", REFUSED, "cancelled", getattr(e, "client_id", None))

        yes.on_click(confirm)
        no.on_click(cancel)

    def _do_reset(self, ev: Any) -> str:
        r = self.host.call("reset")
        draft = self.host.draft_of(getattr(ev, "client_id", None))
        if draft is not None:
            draft.show("", None)
        if r.get("mode") == "run-stopped":
            return f"back to the start; RUN-STOP is still engaged ('{RELEASE_LABEL}' releases it)"
        return "back to the start; paused (Resume to run)"

    async def _on_speed(self, ev: Any) -> None:
        pct = float(self.speed.value)
        self.host.submit(ev, f"Speed limit {pct:.0f} %", lambda: self._do_speed(pct))

    def _do_speed(self, pct: float) -> str:
        r = self.host.call("speed", percent=pct)
        return f"the controller may use {r['speed_percent']:.0f} % of the velocity bounds"


class EntitiesPanel:
    """Entities: per browser (``client.gui``, like a draft), x, y fields per movable entity and a "Move" button
    that commits both as one move. The fields follow the world until that browser types into them.

    Why per browser and a button: shared fields moved the entity on every field's update — x then y typed
    made two moves, and the browser's echo of positions the server showed it (an object carried by the
    gripper moves every step) came back as "moves" nobody made, refused and acknowledged as the operator's."""

    def __init__(self, host: Any):
        self.host = host
        self.folder = host.gui.add_folder("Entities")
        with self.folder:
            self.help = host.gui.add_markdown(
                "Type where an entity should be, then Move (or drag it by its red, green or blue handle in the "
                "scene: the legend under Obligations says which is which)."
            )
        self.editors: dict[int, _EntityEditor] = {}
        self._lock = threading.Lock()

    def add_client(self, client: Any) -> None:
        with self._lock:
            self.editors[client.client_id] = _EntityEditor(self, client)
        self.update(self.host.app.loop.snapshot())

    def drop_client(self, client: Any) -> None:
        with self._lock:
            self.editors.pop(client.client_id, None)

    def update(self, snap: dict) -> None:
        ents = snap.get("entities")
        if not isinstance(ents, dict):
            return
        shown = {}
        for name, e in ents.items():
            if not isinstance(e, dict) or name == "robot" or not e.get("movable", True):
                continue
            try:
                shown[name] = (round(float(e["x"]), 3), round(float(e["y"]), 3))
            except (KeyError, TypeError, ValueError):
                continue
        with self._lock:
            editors = list(self.editors.values())
        for ed in editors:
            ed.show(shown)


class _EntityEditor:
    """One browser's fields: ``typed`` holds the entities whose fields that browser changed (not followed)."""

    def __init__(self, panel: EntitiesPanel, client: Any):
        self.panel = panel
        self.client = client
        self.fields: dict[str, Any] = {}
        self.buttons: list[Any] = []
        self.shown: dict[str, deque] = {}  # recent positions sent to the page: their echoes are not typing
        self.typed: set[str] = set()
        self._lock = threading.Lock()

    def show(self, where: dict[str, tuple[float, float]]) -> None:
        with self._lock:
            for name, xy in where.items():
                f = self.fields.get(name)
                if f is None:
                    self._add(name, xy)
                elif name not in self.typed and self.shown[name][-1] != xy:
                    self.shown[name].append(xy)
                    f.value = xy

    def _add(self, name: str, xy: tuple[float, float]) -> None:
        g = self.client.gui
        with self.panel.folder:
            f = g.add_vector2(f"{name} x, y [m]", initial_value=xy, step=0.05, hint=f"type where {name} should be")
            b = g.add_button(f"Move {name}", hint=f"move {name} to the x, y above (one move)")
        self.fields[name] = f
        self.buttons.append(b)
        self.shown[name] = deque([xy], maxlen=64)
        f.on_update(self._on_typed(name, f))
        b.on_click(self.panel.host.queued(f"Move {name}", lambda ev: self._move(name)))

    def _on_typed(self, name: str, field: Any) -> Any:
        async def cb(ev: Any) -> None:
            xy = tuple(round(float(v), 3) for v in field.value)
            with self._lock:
                if not any(abs(xy[0] - s[0]) < 1e-3 and abs(xy[1] - s[1]) < 1e-3 for s in self.shown[name]):
                    self.typed.add(name)  # the operator's own: the field stops following the world

        return cb

    def _move(self, name: str) -> str:
        x, y = (round(float(v), 3) for v in self.fields[name].value)
        try:
            self.panel.host.call("move", entity=name, x=x, y=y)
        except RetaskError:  # refused (a wall, the arena): the field shows where the entity really is again
            world = self._world(name)
            with self._lock:
                self.typed.discard(name)
                if world is not None:
                    self.shown[name].append(world)
                    self.fields[name].value = world
            raise
        with self._lock:  # the field shows the new place already: follow the world from there
            self.typed.discard(name)
            self.shown[name].append((x, y))
        return f"to ({x:.2f}, {y:.2f}) m"

    def _world(self, name: str) -> tuple[float, float] | None:
        e = (self.panel.host.app.loop.snapshot().get("entities") or {}).get(name) or {}
        if isinstance(e.get("x"), (int, float)) and isinstance(e.get("y"), (int, float)):
            return round(float(e["x"]), 3), round(float(e["y"]), 3)
        return None


class EventsPanel:
    def __init__(self, host: Any):
        self.host = host
        self.folder = host.gui.add_folder("Events")
        with self.folder:
            self.help = host.gui.add_markdown("Click to send an event to the running task (true for one step).")
        self._events: tuple[str, ...] = ()
        self.buttons: list[Any] = []

    def do_event(self, name: str) -> str:
        """Send a one-step pulse, and say when it will take effect (or why it cannot)."""
        stopped = getattr(self.host.app.session, "stopped", None)
        if stopped:
            raise RetaskError(f"not applied: the simulator run-stopped ({stopped}); Reset first", kind="state")
        r = self.host.call("event", name=name)
        mode = self.host.app.loop.mode
        at = f"sent at t = {_num(r.get('t'), T_FMT)} s"
        if mode == "run-stopped":
            return f"{at}; held: true at the first step after the RUN-STOP is released"
        if mode == "paused":
            return f"{at}; paused: true at the next step (Resume or Step 1)"
        return f"{at}; true for the next control step"

    def update(self, snap: dict) -> None:
        events = event_names(snap)
        if events == self._events:
            return
        for b in self.buttons:
            b.remove()
        self.buttons = []
        with self.folder:
            for name in events:
                b = self.host.gui.add_button(name, color="violet", hint=f"send event '{name}' now")
                b.on_click(self.host.queued(f"event {name}", lambda ev, name=name: self.do_event(name)))
                self.buttons.append(b)
        self.help.content = (
            "Click to send an event to the running task (true for one step)."
            if events
            else "The running spec has no events."
        )
        self._events = events

