"""The operator console: one Session, one control loop, the viser page and the JSON websocket API.

``ConsoleApp`` is the composition root and the only object that mutates the Session on behalf of people and
scripts. The GUI callbacks (viser's thread pool) and the API handlers (their own asyncio thread) both reach
its ``op_*`` handlers through the command layer (``console.commands``), so both get the same validation,
the same serialisation of edits and the same results; the Session's own lock makes each call atomic with
respect to the control step. The handlers are grouped by concern in mixins, each owning its own state:
``console.runops`` (the loop's mode: RUN-STOP, pause, resume, step), ``console.taskops`` (what changes the
task or world: events, modifications, moves, speed, Reset) and ``console.replayops`` (replaying a log, and a
live console's replay console beside it). ``retask console`` itself (arguments, start-up, shutdown) is
``console.startup``.

Threads: the control loop (``console.loop``), a render thread (scene at ``scene_hz``, GUI text at
``gui_hz``), the API thread (``console.api``) and viser's own threads.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

from console import commands
from console.api import ApiServer
from console.edits import EditOps, EditTiming
from console.guard import (
    HEADER_S,
    HELLO_S,
    MAX_CONNECTIONS_PER_ADDRESS,
    MAX_PENDING_PER_ADDRESS,
    STALL_S,
    OriginPolicy,
    guarded_viser,
    own_origins,
)
from console.gui import ConsoleGui
from console.loop import ControlLoop
from console.replay import ReplayLoop, ReplaySource, ReplayTask
from console.replayops import ReplayOps
from console.runops import RunOps
from console.scene import SceneView
from console.taskops import TaskOps
from console.timeline import Timeline
from console.wire import token_matches
from core.errors import RetaskError
from sim2d.task.jsonable import jsonable

log = logging.getLogger("retask.console")

LIGHT_SCENE_HZ = 10.0
"""Scene updates per second while a browser asks for the light render mode (30 otherwise)."""


class ConsoleApp(EditOps, RunOps, TaskOps, ReplayOps):
    """The console around one Session: ``start()`` brings up viser, the API and the loop; ``stop()``."""

    def __init__(
        self,
        session: Any,
        host: str = "127.0.0.1",
        port: int = 8080,
        api_port: int | None = None,
        token: str | None = None,
        *,
        urdf: bool = True,
        paused: bool = False,
        realtime: bool = True,
        scene_hz: float = 30.0,
        gui_hz: float = 5.0,
        viser: bool = True,
        verbose: bool = False,
        allow_origins: Sequence[str] = (),
        client_stall_s: float = STALL_S,
        client_hello_s: float = HELLO_S,
        replay: ReplaySource | None = None,
        max_per_address: int = MAX_CONNECTIONS_PER_ADDRESS,
        max_pending_per_address: int = MAX_PENDING_PER_ADDRESS,
        header_s: float = HEADER_S,
    ):
        self.session = session
        self.replay = replay
        """A recorded run played instead of the live loop: the Session only draws the lab, nothing steps it."""
        self.host = host
        self.port = int(port)
        self.api_port = int(api_port) if api_port is not None else self.port + 1
        if token is not None and not isinstance(token, str):
            raise TypeError("token must be a string")
        self._token = token or None
        self.open_access = False
        """Started with ``--no-token`` (main): the page's banner says so (issue 19 §4)."""
        self.origin_policy = OriginPolicy(allow_origins)  # raises ValueError on a malformed origin
        self.client_stall_s = float(client_stall_s)  # console.guard: bounds per viser client
        self.client_hello_s = float(client_hello_s)
        self.max_per_address = int(max_per_address)  # console.guard: both ports, per remote address
        self.max_pending_per_address = int(max_pending_per_address)
        self.header_s = float(header_s)
        self.use_urdf = urdf
        self.scene_hz = scene_hz
        self.gui_hz = gui_hz
        self.use_viser = viser
        self.verbose = verbose
        self.loop: Any = ReplayLoop(replay, paused=paused) if replay is not None else ControlLoop(
            session, paused=paused, realtime=realtime
        )
        self.server = None
        self.scene = None
        self.gui = None
        self.api = None
        self._render_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.scene_frames = 0
        self._frame_times: deque[float] = deque(maxlen=91)
        self.scene_frame_ms: list[float] = []
        self._started = False
        self._notified: dict = {}
        self.timeline = Timeline()  # events, modifications, run-stops, … with who made them (issue 14 §2)
        self._actor = threading.local()
        self._setup_task_ops()
        self._setup_replay_ops(self._token, tuple(allow_origins), urdf)
        self.edits = EditTiming()  # Validate's recent times and the hold for an edit (console.edits)

    # ------------------------------------------------------------------ token

    @property
    def token_required(self) -> bool:
        return self._token is not None

    def check_token(self, given: Any) -> bool:
        return token_matches(self._token, given)

    # ------------------------------------------------------------------ lifecycle

    @property
    def url(self) -> str:
        return f"http://{_url_host(self.host)}:{self.port}"

    @property
    def api_url(self) -> str:
        return f"ws://{_url_host(self.host)}:{self.api_port}"

    def start(self) -> ConsoleApp:
        if self._started:
            return self
        self._started = True
        self.origin_policy.set_own(own_origins(self.host, self.port))
        self.api = ApiServer(self, host=self.host, port=self.api_port, origins=self.origin_policy,
                             max_per_address=self.max_per_address, header_s=self.header_s,
                             max_pending_per_address=self.max_pending_per_address)
        self.api.start()
        if self.use_viser:
            self.server = guarded_viser(
                self.host,
                self.port,
                self.origin_policy,
                stall_s=self.client_stall_s,
                hello_s=self.client_hello_s,
                header_s=self.header_s,
                max_per_address=self.max_per_address,
                max_pending_per_address=self.max_pending_per_address,
                label="retask",
                verbose=self.verbose,
            )
            actual = self.server.get_port()
            if actual != self.port:  # viser moves to the next free port when the asked one is taken
                log.warning("page port %d was taken; viser is serving on %d instead", self.port, actual)
                self.port = actual
                self.origin_policy.set_own(own_origins(self.host, self.port))
            self.scene = SceneView(
                self.server,
                self.session,
                urdf=self.use_urdf,
                on_move=self._drag_move,
                may_move=lambda client: self.gui is not None and self.gui.can_edit_client(client),
            )
            if self.replay is not None:  # the rings of the spec running at the replayed time
                self.scene.session = ReplayTask(self.session, self.loop)
            self.gui = ConsoleGui(self.server, self)
            self._render_thread = threading.Thread(target=self._render, name="retask-render", daemon=True)
            self._render_thread.start()
        self.loop.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.replays.stop()
        self.loop.close()
        close = getattr(self.session, "close", None)
        if close is not None:
            close()  # the background predictor ends before the process does
        if self.api is not None:  # before viser: no API request reaches a GUI or scene whose server is gone
            self.api.stop()
        if self._render_thread is not None:
            self._render_thread.join(5)
        if self.gui is not None:
            self.gui.close()
        if self.server is not None:
            self.server.stop()
        self._started = False

    def __enter__(self) -> ConsoleApp:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def light(self) -> bool:
        return bool(getattr(self.scene, "light", False))

    def render_period(self) -> float:
        """Seconds between scene updates: 1/scene_hz, or 1/LIGHT_SCENE_HZ while a browser is in light mode."""
        return 1.0 / (min(self.scene_hz, LIGHT_SCENE_HZ) if self.light else self.scene_hz)

    def _render(self) -> None:
        """Scene at scene_hz (robot joints at <= 15 Hz inside SceneView), GUI text at gui_hz."""
        gui_every = max(1, int(round(self.scene_hz / self.gui_hz)))
        next_due = time.monotonic()
        k = 0
        while not self._stop.is_set():
            period = self.render_period()
            every = max(1, int(round(1.0 / (period * self.gui_hz)))) if self.light else gui_every
            snap = self.loop.snapshot()
            t0 = time.perf_counter()
            try:
                self.scene.update(snap)
                if k % every == 0:
                    self.gui.update(snap)
            except Exception:  # a rendering bug must not stop the console
                log.exception("render failed")
                self._stop.wait(0.5)
            self.scene_frame_ms.append((time.perf_counter() - t0) * 1e3)
            if len(self.scene_frame_ms) > 600:
                del self.scene_frame_ms[:300]
            self.scene_frames += 1
            self._frame_times.append(time.monotonic())
            k += 1
            next_due += period
            delay = next_due - time.monotonic()
            if delay < -5 * period:
                next_due = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)

    def _drag_move(self, entity: str, x: float, y: float, client: Any) -> None:
        """An entity dragged in the scene (viser thread pool): same checks as the API's move."""
        if self.replay is not None:
            self._notify_once(client, "Replay", "This is a replay of a log: entities cannot be moved.")
            return
        if self.gui is not None and not self.gui.can_edit_client(client):
            self._notify_once(client, "Locked", "Enter the operator token under 'Operator access' first.")
            return
        try:
            commands.execute(self, commands.decode("move", {"entity": entity, "x": x, "y": y}, commands.GUI))
        except RetaskError as e:  # e.g. into a wall: the entity snaps back at the next scene update
            self._notify_once(client, f"Cannot move {entity}", e.message)

    def _notify_once(self, client: Any, title: str, body: str, every_s: float = 2.0) -> None:
        key = (getattr(client, "client_id", None), title)
        now = time.monotonic()
        if now - self._notified.get(key, -1e9) < every_s or client is None:
            return
        self._notified[key] = now
        try:
            client.add_notification(title, body, auto_close_seconds=5.0, color="red")
        except Exception:
            pass

    # ------------------------------------------------------------------ who acts; what a replay refuses

    def acting(self, who: str, fn: Any) -> Any:
        """Run ``fn()`` with ``who`` named as its author on the timeline (the GUI names the browser)."""
        prev = getattr(self._actor, "who", None)
        self._actor.who = who
        try:
            return fn()
        finally:
            self._actor.who = prev

    @property
    def who(self) -> str:
        return getattr(self._actor, "who", None) or "API"

    def _mark(self, kind: str, text: str) -> None:
        self.timeline.add(float(self.session.t), kind, text, self.who)

    def _refuse_in_replay(self, what: str) -> None:
        """Every op that would change a robot's task or world is refused while a log is replayed."""
        if self.replay is not None:
            raise RetaskError(
                f"{what} refused: this console replays the log {self.replay.path}; nothing is sent to a robot",
                kind="replay",
            )

    # ------------------------------------------------------------------ reading (op_state) and render stats

    def op_state(self) -> dict:
        out = jsonable(self.loop.snapshot())
        out["render"] = self.render_stats()
        out["hold"] = self.hold_status()
        return out

    def render_stats(self) -> dict:
        """Scene frames pushed so far and the recent frame rate (for the benchmark and the status)."""
        times = list(self._frame_times)
        hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) >= 2 and times[-1] > times[0] else None
        ms = self.scene_frame_ms[-200:]
        return {
            "scene_frames": self.scene_frames,
            "scene_hz": hz,
            "robot_updates": getattr(self.scene, "robot_updates", 0),
            "robot_model": getattr(self.scene, "robot_kind", None),
            "frame_ms_median": sorted(ms)[len(ms) // 2] if ms else None,
            "clients": len(self.server.get_clients()) if self.server is not None else 0,
        }


def _url_host(host: str) -> str:
    if host in ("0.0.0.0", "::", ""):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host

