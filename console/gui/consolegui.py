"""The control panel: what the operator reads and clicks, composed of panels (console/gui/*.py).

Top to bottom, most urgent first: a coloured banner with the single most important thing (run-stop,
violation, a deadline that will be missed — with a one-click fix — or "on track"), the robot controls,
one button per event, the spec editor (Validate = dry run, Apply), warnings with their fixes,
obligations with deadlines and slack (table and live plot), automata and loop times, and the history.

Each panel owns its widgets and renders a telemetry snapshot in ``update(snap)``. Status, banner, buttons
and the running spec are server-wide: every browser sees the same. What a person types is not shared state:
each browser gets its own draft editor and modification picker, built for it in ``_on_connect`` with
``client.gui``. Callbacks go through the command layer (``console.commands``: decoded and checked as from
any other door, then ``ConsoleApp.op_*``: the Session lock, one modification at a time); the safety ops
(RUN-STOP, pause) run at once (``run``), every other one through one ``ActionQueue`` (``submit``) in click
order, each acknowledged. With a token, each browser must unlock itself before any input of it changes
anything but RUN-STOP (every viewer may stop); console.guard keeps every other viser
input (share tunnel, uploads, props other than a value) from arriving at all.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from console import commands
from console.actions import REFUSED, ActionQueue
from console.commands import Right
from console.gui.access import OperatorAccess
from console.gui.banner import BannerPanel
from console.gui.editor import Draft, EditorPanel
from console.gui.light import LightMode
from console.gui.links import SceneLinks
from console.gui.obligations import ObligationsPanel, WarningsPanel
from console.gui.phases_panel import PhasesPanel
from console.gui.replay_panel import OpenLogPanel, ReplayPanel
from console.gui.robot import EntitiesPanel, EventsPanel, RobotPanel
from console.gui.text import T_FMT, notify, t_format
from console.gui.timeline_panel import HistoryPanel, TimelinePanel
from console.gui.view import ViewScale
from console.viser_adapter import gui_uuid
from core.errors import RetaskError

log = logging.getLogger("retask.console.gui")


class ConsoleGui:
    """The page of one console. Panels call back through ``queued`` / ``submit`` (the action queue), ``run``
    (never queued: RUN-STOP, Pause) and ``apply_text`` (Validate / Apply for the browser that clicked)."""

    def __init__(self, server: Any, app: Any):
        self.server = server
        self.app = app
        self.gui = server.gui
        self.access = OperatorAccess(app.token_required, app.check_token)
        self._lock = threading.Lock()
        self._connect_lock = threading.Lock()
        self.t_fmt = T_FMT
        self.actions = ActionQueue(on_change=self._show_acks)
        server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        server.gui.main_panel.dock_right()  # Why: viser 1.1's replacement for control_layout="fixed"
        server.gui.set_panel_label("retask operator console")
        # the page, top to bottom (viser lays widgets out in the order they are made)
        self.top = BannerPanel(self)
        self.links = SceneLinks(self)
        self.top.install_page(gui_uuid(self.links.pick_box))
        self.top.add_fix_button()
        self.replay = ReplayPanel(self, self._replay_controls) if app.replay is not None else None
        self.robot = RobotPanel(self)
        self.entities = EntitiesPanel(self)
        self.events = EventsPanel(self)
        self.phases = PhasesPanel(self, self.links)
        self.editor = EditorPanel(self)
        self.warnings = WarningsPanel(self)
        self.obligations = ObligationsPanel(self, self.links)
        self.timeline = TimelinePanel(self)
        self.open_log = OpenLogPanel(self) if app.replay is None else None
        self.history = HistoryPanel(self)
        self.light = LightMode(self)
        self.panels = [p for p in (self.top, self.robot, self.editor, self.events, self.entities, self.warnings,
                                   self.phases, self.obligations, self.history, self.timeline, self.open_log,
                                   self.replay) if p is not None]
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        server.on_client_connect(self.light.add_client)
        server.on_client_disconnect(self.light.drop_client)
        self.view = ViewScale()
        server.on_client_connect(self.view.add_client)
        server.on_client_disconnect(self.view.drop_client)

    # ------------------------------------------------------------------ clients and rights

    def _on_connect(self, client: Any) -> None:
        """viser runs these concurrently for clients that connect together; a shared folder is entered
        by one thread at a time."""
        with self._connect_lock:
            self.access.on_connect(client)
            self.editor.add_client(client)
            self.timeline.add_client(client)
            self.entities.add_client(client)
            if self.open_log is not None:
                self.open_log.add_client(client)

    def _on_disconnect(self, client: Any) -> None:
        self.access.on_disconnect(client)
        self.editor.drop_client(client)
        self.timeline.drop_client(client)
        self.entities.drop_client(client)
        if self.open_log is not None:
            self.open_log.drop_client(client)

    def draft_of(self, client_id: Any) -> Draft | None:
        return self.editor.drafts.get(client_id)

    def allowed(self, ev: Any) -> bool:
        return self.access.allowed(ev)

    def can_edit_client(self, client: Any) -> bool:
        return self.access.can_edit_client(client)

    # ------------------------------------------------------------------ the panels' way to the console

    def call(self, op: str, **fields: Any) -> Any:
        """Carry out ``op`` through the command layer (decoded and checked as from any other door)."""
        return commands.execute(self.app, commands.decode(op, fields, commands.GUI))

    def run(self, ev: Any, what: str, op: str, **fields: Any) -> Any:
        """A safety op (RUN-STOP, pause: they never queue) for a GUI callback, now: with the right the command
        layer names (every browser may stop; pausing needs an unlocked one); errors become a notification,
        never an exception in viser."""
        cmd = commands.command(op, commands.GUI)
        if not cmd.safety:  # Why: anything else run here would overtake the clicks queued before it
            raise RetaskError(f"{op} is not a safety op: queue it (submit)", kind="internal")
        if cmd.right is Right.OPERATOR and not self.allowed(ev):
            return None
        try:
            return self.call(op, **fields)
        except RetaskError as e:
            notify(ev, f"{what} refused", e.message, "red")
        except Exception as e:
            log.exception("gui: %s failed", what)
            notify(ev, f"{what} failed", f"{type(e).__name__}: {e}", "red")
        return None

    def queued(self, label: str, fn: Any) -> Any:
        """A viser callback that queues ``fn(ev)`` (its return value is the acknowledgement's text).

        A coroutine, so viser runs it on its event loop in message order: the queue order is the click
        order. A locked browser's click is refused at the door (and acknowledged as such)."""

        async def cb(ev: Any) -> None:
            self.submit(ev, label, lambda: fn(ev))

        return cb

    def submit(self, ev: Any, label: str, fn: Any) -> None:
        cid = getattr(ev, "client_id", None)
        if not self.allowed(ev):
            self.actions.record(label, REFUSED, "locked: enter the operator token first", cid)
            return
        self.actions.submit(label, lambda: self.app.acting(f"browser {cid}", fn), cid)

    def apply_text(self, ev: Any, text: str | None, what: str, dry_run: bool = False, view: Any = None) -> str:
        return self.editor.apply_text(ev, text, what, dry_run, view)

    def _replay_controls(self) -> list[Any]:
        """Every control that would change the robot (a replay turns them off)."""
        out = [self.robot.b_reset, self.robot.speed, *self.events.buttons]
        if self.top.fix_button is not None:
            out.append(self.top.fix_button)
        for d in (*self.editor.drafts.values(), *self.timeline.pickers.values(), *self.entities.editors.values()):
            out.extend(d.buttons)
            out.extend(getattr(d, "hold_buttons", ()))
        return out

    def _show_acks(self) -> None:
        top = getattr(self, "top", None)  # the queue exists before the panels
        if top is not None:
            top.show_acks()

    def close(self) -> None:
        self.actions.close()

    # ------------------------------------------------------------------ periodic update

    def update(self, snap: dict) -> None:
        if not snap:
            return
        with self._lock:
            con = snap.get("console") if isinstance(snap.get("console"), dict) else {}
            self.t_fmt = t_format(con.get("dt"))  # every t an operator reads, to the control step's resolution
            for p in self.panels:
                p.update(snap)

    # ------------------------------------------------------------------ names the tests and the app read

    @property
    def b_stop(self) -> Any:
        return self.top.b_stop

    @property
    def pick_box(self) -> Any:
        return self.links.pick_box

    @property
    def log_pick(self) -> Any:
        return self.open_log.log_pick if self.open_log is not None else None

    @property
    def _log_paths(self) -> dict:
        return self.open_log.paths if self.open_log is not None else {}

    @property
    def b_open_replay(self) -> Any:
        return self.open_log.b_open_replay if self.open_log is not None else None

    @property
    def _log_opts(self) -> tuple[str, ...]:
        return self.open_log._log_opts if self.open_log is not None else ()

    @property
    def selected(self) -> str | None:
        return self.links.selected

    @property
    def hovered(self) -> str | None:
        return self.links.hovered

    def select(self, name: str | None) -> None:
        self.links.select(name)

    @property
    def _drafts(self) -> dict:
        return self.editor.drafts

    @property
    def _unlocked(self) -> set:
        return self.access.unlocked

    @property
    def _access(self) -> dict:
        return self.access.boxes

    @property
    def _mod_opts(self) -> tuple[str, ...]:
        return self.timeline.mod_opts

    def _on_scene_pick(self, entity: str | None, prop: str | None, client: Any) -> None:
        self.links.on_scene_pick(entity, prop, client)

    def _do_event(self, name: str) -> str:
        return self.events.do_event(name)
