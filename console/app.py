"""The operator console: one Session, one control loop, the viser page and the JSON websocket API.

``ConsoleApp`` is the only object that mutates the Session on behalf of people and scripts. The GUI
callbacks (viser's thread pool) and the API handlers (their own asyncio thread) both call the ``op_*``
methods below, so both get the same validation, the same serialisation of edits and the same results; the
Session's own lock makes each call atomic with respect to the control step.

Threads: the control loop (``console.loop``), a render thread (scene at ``scene_hz``, GUI text at
``gui_hz``), the API thread (``console.api``) and viser's own threads.
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import os
import signal
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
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
from console.replay import ReplayLoop, ReplayProcess, ReplaySource, ReplayTask, watch_parent_pipe
from console.runlog import RUNS_DIR, add_log_arguments, open_run_log
from console.scene import SceneView
from console.timeline import Timeline
from console.wire import (
    TOKEN_ENV,
    console_error,
    is_loopback,
    resolve_token,
    token_matches,
)
from core.errors import RetaskError
from retask_static import builtin, resolve
from sim2d.robot.interface import BACKENDS
from sim2d.robot.scenario import load_scenario
from sim2d.task.jsonable import jsonable
from sim2d.task.session import Session

log = logging.getLogger("retask.console")

LIGHT_SCENE_HZ = 10.0
"""Scene updates per second while a browser asks for the light render mode (30 otherwise)."""
MAX_LOGS_LISTED = 30
"""Open-log offers at most this many of the newest logs of the runs folder."""


class ConsoleApp(EditOps):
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
        self._allow_origins = tuple(allow_origins)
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
        self._modify_lock = threading.Lock()  # edits are serialised: one modification at a time
        self.busy: str | None = None  # what the console is doing right now ("validating…"), for the GUI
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
        self.replay_app: ReplayProcess | None = None
        """A live console's replay of a log (op_open_replay): a console process of its own (its page, API
        and Session), so that opening a log never touches this console's robot (issue 19 §3)."""
        self._replay_lock = threading.Lock()
        self.edits = EditTiming()  # Validate's recent times and the hold for an edit (console.edits)
        if replay is not None:
            for t, kind, text, who in replay.marks:
                self.timeline.add(t, kind, text, who)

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
        with self._replay_lock:
            if self.replay_app is not None:
                self.replay_app.stop()
                self.replay_app = None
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

    # ------------------------------------------------------------------ operations (GUI + API)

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

    def _replay_loop(self) -> ReplayLoop:
        if self.replay is None:
            raise RetaskError("not replaying a log: start the console with --replay run.mcap", kind="state")
        return self.loop

    def op_seek(self, t: float, run: int | None = None) -> dict:
        """Replay only: show the logged run at sim time ``t`` (clamped to the run); with ``run`` (1-based),
        that run of the log first (a console's log holds one run per Reset, each with its own task time)."""
        loop = self._replay_loop()
        if run is not None:
            if run != self.replay.shown:
                self._play(loop, ReplaySource(self.replay.path, run=run))  # RetaskError if the log has no such run
        shown = loop.seek(t)
        return {**self.loop.replay_status(), "t": shown}

    def _play(self, loop: ReplayLoop, src: ReplaySource) -> None:
        """Play ``src`` from its start (paused), its marks on the timeline."""
        self.replay = src
        self.timeline.clear()
        for t, kind, text, who in src.marks:
            self.timeline.add(t, kind, text, who)
        loop.load(src)

    def op_open_log(self, path: str) -> dict:
        """Replay only: play another log of the same scenario (the scene shows this scenario's lab)."""
        loop = self._replay_loop()
        src = ReplaySource(path)  # RetaskError naming the file when it is not a run log
        have, got = (self.replay.run or {}).get("scenario"), (src.run or {}).get("scenario")
        if got != have:
            raise RetaskError(
                f"{path}: a run of scenario {got!r}, this console shows {have!r}; start "
                f"`retask console --replay {path}` for it",
                kind="bad_request",
            )
        self._play(loop, src)
        return loop.replay_status()

    def log_files(self) -> list[str]:
        """The newest MCAP logs in this console's runs folder (its own log's folder, else ``runs/``), newest
        first, for Open log."""
        own = getattr(getattr(self.session, "log", None), "current", None)
        folder = Path(own).parent if own else RUNS_DIR
        try:
            files = [p for p in folder.glob("*.mcap") if p.is_file()]
            files.sort(key=lambda p: p.stat().st_mtime, reverse=True)
        except OSError:  # the folder went away: nothing to offer, a typed path still works
            return []
        return [str(p) for p in files[:MAX_LOGS_LISTED]]

    def op_open_replay(self, path: str) -> dict:
        """Open a log in a replay console of its own beside this one: a process of its own (``retask console
        --replay``, console.replay.ReplayProcess) with its page and API on free ports near this console's,
        its own Session (the log's lab) that nothing steps, the same token. This console's process never
        reads the log, so its robot, memory and descriptors are untouched (issue 19 §3); the replay refuses
        every op that would command a robot (``_refuse_in_replay``). One replay at a time: opening another
        closes the previous one. Returns when the replay's page and API are up (or with its error)."""
        if self.replay is not None:
            raise RetaskError("this console is a replay already: its Open log control opens another log here",
                              kind="state")
        full = os.path.abspath(path)
        if not Path(full).is_file():  # the quick refusals here; the child reads the log
            raise RetaskError(f"{path}: no such log file", kind="bad_request")
        own = getattr(self.session, "log", None)
        if own is not None:
            own.sync()  # this console's own log: its records so far on disk (not only its completed chunks)
        with self._replay_lock:
            if self._stop.is_set():
                raise RetaskError("the console is stopping", kind="state")
            if self.replay_app is not None:
                self.replay_app.stop()
                self.replay_app = None
            avoid = {self.port, self.api_port}
            page = _free_port(self.host, self.port + 2, avoid)
            child = ReplayProcess(
                path, host=self.host, port=page, api_port=_free_port(self.host, page + 1, avoid | {page}),
                token=self._token, allow_origins=self._allow_origins, urdf=self.use_urdf,
            )
            self.replay_app = child
        try:
            child.start()  # waits on a pipe: this console's loop, memory and descriptors are not the replay's
        except RetaskError:
            with self._replay_lock:
                if self.replay_app is child:
                    self.replay_app = None
            raise
        log.info("replay of %s opened at %s (process %s)", path, child.url, child.proc.pid)
        return {"path": path, "url": child.url, "api_url": child.api_url, "port": child.port,
                "api_port": child.api_port, "t_start": child.t_start, "t_end": child.t_end, "runs": child.runs}

    def close_replay(self) -> bool:
        """Close the replay console op_open_replay opened (its page and API go away); False if none was open."""
        with self._replay_lock:
            app, self.replay_app = self.replay_app, None
        if app is None:
            return False
        app.stop()
        return True

    def op_replay_speed(self, speed: float) -> dict:
        """Replay only: playback speed, x real time (one of console.replay.SPEEDS)."""
        loop = self._replay_loop()
        loop.set_speed(speed)
        return loop.replay_status()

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

    def op_event(self, name: str, value: bool | None = None) -> dict:
        """An event (``value`` None: a one-step pulse). Handlers take the command layer's typed, checked fields."""
        self._refuse_in_replay("event")
        self.session.event(name, value)
        log.info("event %s%s", name, "" if value is None else f"={value}")
        self._mark("event", name if value is None else f"{name} = {str(value).lower()}")
        snap = self.loop.refresh()
        return {"t": jsonable(snap.get("t")), "event": name, "value": value}

    def op_modify(self, spec: str, dry_run: bool = False, give_way: tuple[str, ...] = ()) -> dict:
        self._refuse_in_replay("modification")
        what = "validating" if dry_run else "applying"
        with self._modify_lock:
            self.busy = f"{what} a modification…"
            t0 = time.perf_counter()
            try:
                r = self.session.modify(spec, dry_run=dry_run, author=self.who, give_way=tuple(give_way))
            except RetaskError as e:
                e = console_error(e)
                log.info("modify%s refused: %s", " (dry run)" if dry_run else "", e.message)
                raise e from None
            finally:
                self.busy = None
            wall_ms = (time.perf_counter() - t0) * 1e3
            res = jsonable(r)
            if isinstance(res, dict):
                res.setdefault("wall_ms", wall_ms)
            self._after_modify(res, dry_run, wall_ms)  # console.edits: Validate's time; Apply ends a hold
            if not dry_run:
                log.info("modification applied: kinds=%s in %.1f ms", res.get("kinds"), wall_ms)
                self._mark("modification", ", ".join(res.get("kinds") or []) or "applied")
        self.loop.refresh()
        return res

    def op_move(self, entity: str, x: float, y: float) -> dict:
        self._refuse_in_replay("move")
        fx, fy = float(x), float(y)
        self.session.move(entity, fx, fy)
        self._mark("move", f"{entity} to ({fx:.2f}, {fy:.2f}) m")
        self.loop.refresh()
        return {"entity": entity, "x": fx, "y": fy}

    def op_speed(self, percent: float) -> dict:
        """Speed limit: the QP's velocity bounds (base and joints) scaled to ``percent`` % (10–100)."""
        self._refuse_in_replay("speed limit")
        p = float(percent)
        scale = self.session.set_speed(p / 100.0)
        log.info("speed limit %.0f %%", p)
        self._mark("speed", f"{p:.0f} %")
        self.loop.refresh()
        return {"speed_percent": round(scale * 100.0, 6), "speed_scale": scale}

    def op_pause(self) -> dict:
        self.loop.pause()
        return self._mode()

    def op_resume(self) -> dict:
        stopped = getattr(self.session, "stopped", None)
        if stopped and self.replay is None:
            raise RetaskError(f"the simulator run-stopped ({stopped}); press Reset to restart", kind="state")
        self.loop.resume()
        return self._mode()

    def op_run_stop(self, reason: str | None = None) -> dict:
        """RUN-STOP: engages the Session's latch and returns at once (no lock, no pool, no Session call)."""
        if not reason or not reason.strip():  # Why: a blank reason is no reason to refuse a stop
            reason = "operator pressed run-stop"
        # Why who is in the reason: every viewer may stop (the safe direction), so the log says who did
        given, reason = reason, f"{reason} — by {self.who}"
        self.loop.run_stop(reason)
        if self.replay is not None:  # no robot: the playback pauses, the log's timeline is left as recorded
            return {"mode": self.loop.mode, "run_stop_reason": None, "t": jsonable(self.loop.t), "replay": True}
        self._mark("run-stop", given)  # a deque append: nothing RUN-STOP could wait on
        # t read without the session lock (a float attribute): the simulated time at the engagement
        return {"mode": self.loop.mode, "run_stop_reason": self.loop.run_stop_reason, "t": jsonable(self.session.t)}

    def op_step(self, n: int = 1) -> dict:
        self._refuse_in_replay("step")
        r, done = self.loop.step(n)
        snap = self.loop.snapshot()
        out = {"t": jsonable(snap.get("t")), "steps": done, "mode": self.loop.mode}
        if r is not None:
            out["last"] = step_summary(r)
        if done < n:
            out["run_stop_reason"] = self.loop.run_stop_reason
        return out

    def op_reset(self) -> dict:
        self._refuse_in_replay("reset")
        with self._modify_lock:
            self.loop.reset()
        self.timeline.clear()  # a new run: its own time axis from t = 0
        self._mark("reset", "back to the start")
        return self._mode()

    def _mode(self) -> dict:
        snap = self.loop.snapshot()
        return {
            "mode": self.loop.mode,
            "run_stop_reason": self.loop.run_stop_reason,
            "t": jsonable(snap.get("t")),
        }


def step_summary(r: Any) -> dict:
    """The small JSON view of a StepResult (the full one is in telemetry)."""
    get = (lambda k, d=None: r.get(k, d)) if isinstance(r, dict) else (lambda k, d=None: getattr(r, k, d))
    return jsonable(
        {
            "t": get("t"),
            "u": get("u"),
            "followed": get("followed"),
            "qp_status": get("qp_status"),
            "step_ms": get("step_ms"),
            "satisfied_so_far": get("satisfied_so_far"),
            "active": [
                getattr(p, "name", None) if not isinstance(p, dict) else p.get("name") for p in (get("active") or ())
            ],
            "warnings": get("warnings") or (),
        }
    )


def _free_port(host: str, start: int, avoid: set[int]) -> int:
    """The first port from ``start`` on that is not in ``avoid`` and binds on ``host`` now."""
    bind = "0.0.0.0" if host in ("", "0.0.0.0") else ("::" if host == "::" else host)
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    for port in range(max(1, start), min(start + 64, 65536)):
        if port in avoid:
            continue
        with socket.socket(family, socket.SOCK_STREAM) as s:
            try:
                s.bind((bind, port))
            except OSError:
                continue
        return port
    raise RetaskError(f"no free port for the replay console from {start} on", kind="state")


def _url_host(host: str) -> str:
    if host in ("0.0.0.0", "::", ""):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


# ---------------------------------------------------------------------------------------------- CLI

DEFAULT_SCENARIO = "lab"
"""The built-in lab (package data, see retask_static): the console needs no checkout."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="retask console",
        description="Operator console: change a robot's temporal-logic task while it runs.",
    )
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario TOML or built-in name (default: %(default)s)")
    p.add_argument("--spec", default=None, help="spec file or built-in name (e.g. collect) overriding the scenario's")
    p.add_argument("--host", default="127.0.0.1", help="bind address for the page and the API (default %(default)s)")
    p.add_argument("--port", type=int, default=8080, help="viser page port (default %(default)s)")
    p.add_argument("--api-port", type=int, default=None, help="websocket API port (default: page port + 1)")
    tok = p.add_mutually_exclusive_group()
    tok.add_argument(
        "--token",
        default=None,
        help=f"require this token for every API op and GUI action that acts, RUN-STOP excepted (visible to local "
        f"users in "
        f"/proc/PID/cmdline: prefer ${TOKEN_ENV} or --token-file)",
    )
    tok.add_argument("--token-file", default=None, metavar="PATH", help="read the token from this file (chmod 600)")
    tok.add_argument(
        "--no-token",
        action="store_true",
        help="open access: no token, anyone who can reach the ports may change the task (the page says so). "
        "Without a token and without this flag the console refuses to start",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="URL",
        help="also accept browser pages from this origin (e.g. http://192.168.1.5:8080) on both websockets; "
        "repeatable. Default: only the console's own page",
    )
    p.add_argument("--dt", type=float, default=0.05, help="control step in seconds (default %(default)s)")
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="what moves: pymunk (the 2-D lab) or mujoco (the 3-D Stretch with real dynamics; pip install "
                        "'retask[mujoco]'); default: the scenario's (pymunk)")
    p.add_argument("--no-urdf", action="store_true", help="draw the Stretch from primitives (faster start)")
    p.add_argument("--paused", action="store_true", help="start paused")
    p.add_argument("-v", "--verbose", action="store_true", help="log more")
    p.add_argument(
        "--replay",
        metavar="RUN.mcap",
        default=None,
        help="play a recorded run (retask sim --log or a console's log) instead of driving a robot; "
        "nothing is sent to a robot and no log is written",
    )
    add_log_arguments(p)
    return p


def make_session(scenario: str, spec: str | None = None, dt: float = 0.05, log: Any = None,
                 backend: str | None = None) -> Any:
    """Load a scenario file and build the Session (sim2d) on ``backend`` (None: the scenario's), logging to
    ``log`` (an McapLog) if given."""
    sc = load_scenario(scenario).with_backend(backend)
    if spec:
        sc = sc.with_spec(Path(spec).read_text(), path=str(spec))  # errors then name the spec file
    return Session(sc, dt=dt, log=log, predict="thread")


def replay_scenario_file(log_path: str, run: dict) -> str | None:
    """The scenario file a logged run is replayed on, found only where the log's owner put it: the file of
    the run's ``path`` *name* in the log's own folder (the runs folder), else a built-in scenario of the
    run's name. Why: a crafted ``/run`` record named any file (``"path": "/etc/…"``), which the console
    parsed as a scenario and echoed the keys of in its error."""
    path = run.get("path")
    if isinstance(path, str) and path:
        beside = Path(log_path).resolve().parent / Path(path).name
        if beside.suffix == ".toml" and beside.is_file():
            return str(beside)
    name = run.get("scenario")
    if isinstance(name, str) and (b := builtin("scenario", name)) is not None:
        return str(b)
    return None


def replay_session(source: ReplaySource) -> Any:
    """A Session that only draws the logged run's lab: the scenario ``replay_scenario_file`` finds (beside
    the log, or built in; never a path the log names), with the log's initial spec. It is never stepped."""
    run = source.run or {}
    name = str(run.get("scenario"))[:80]
    found = replay_scenario_file(source.path, run)
    if found is None:
        raise RetaskError(
            f"{source.path}: the run's scenario {name!r} is neither built in nor a file beside the log "
            "(copy its scenario file next to the log to replay it)", kind="bad_log")
    try:
        sc = load_scenario(found)
    except (RetaskError, OSError) as e:
        msg = e.message if isinstance(e, RetaskError) else str(e)
        raise RetaskError(f"{source.path}: cannot load the run's scenario {name!r}: {msg}", kind="bad_log") from None
    if run.get("spec"):
        sc = sc.with_spec(str(run["spec"]), path=f"{source.path} /run")
    return Session(sc, dt=source.dt)


class _Refused(Exception):
    """A start-up failure: what to print after ``retask console:`` and the exit status."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.message = message
        self.status = status


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        token = _check_arguments(args)
        replay, session, run_log = _open_session(args)
        app = _start(args, session, token, replay, run_log)
    except _Refused as e:
        print(f"retask console: {e.message}", file=sys.stderr)
        return e.status
    # everything loaded so far (Spot, the URDF meshes, viser) lives for the whole run: move it out of the
    # collector's reach, so the generation-2 collections the control loop pays for stay short
    gc.collect()
    gc.freeze()
    _announce(app, replay, token, run_log)
    signal.signal(signal.SIGTERM, _interrupt)  # a service manager's stop closes the log like Ctrl-C
    why = "the process ended"
    if replay is not None:  # a live console's replay process ends with that console (console.replay)
        watch_parent_pipe(lambda: os.kill(os.getpid(), signal.SIGINT))
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        why = _signal_name[0]
        print(f"\nretask console: stopping ({why}): run-stop first", flush=True)
    finally:
        _shutdown(app, run_log, why)
    return 0  # not reached: _shutdown ends the process


SHUTDOWN_S = 2.0
"""Ctrl-C or SIGTERM ends the process within this many seconds, whatever is still running."""
_signal_name = ["Ctrl-C"]


def _shutdown(app: ConsoleApp, run_log: Any, why: str) -> None:
    """Run-stop the robot first (never waits), record it in the log, stop the console with a deadline, close
    the log, and end the process (``os._exit``): a predictor, a replay, the Spot helper, a Validate in the
    API's pool or a thread viser left behind keeps it alive no longer (it once took 13 minutes)."""
    for sig in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl-C must not break the shutdown half-way
        signal.signal(sig, signal.SIG_IGN)
    deadline = time.monotonic() + SHUTDOWN_S
    reason = f"console shutting down ({why})"
    try:
        app.loop.run_stop(reason)
        if run_log is not None:
            run_log.write("/warning", float(app.session.t),
                          {"kind": "runstop", "prop": None, "text": reason, "suggestion": None})
    except Exception:
        log.exception("shutdown: run-stop")
    stopper = threading.Thread(target=app.stop, name="retask-shutdown", daemon=True)
    stopper.start()
    stopper.join(max(0.1, deadline - time.monotonic() - 0.5))  # the log's close gets the rest
    if stopper.is_alive():
        print("retask console: the console did not stop in time; ending anyway (the robot is run-stopped)",
              flush=True)
    if run_log is not None:
        run_log.close()
        st = run_log.status()
        print(f"retask console: log {', '.join(st['paths'])}: {st['records']} records"
              + (f"; {st['error']}" if st["error"] else ""), flush=True)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _check_arguments(args: argparse.Namespace) -> str | None:
    """Ports, step, token and origins checked before anything starts; the token (warnings printed)."""
    if not (0 < args.port < 65536) or (args.api_port is not None and not 0 < args.api_port < 65536):
        raise _Refused("ports must be between 1 and 65535")
    if not (math.isfinite(args.dt) and 0.001 <= args.dt <= 1.0):
        raise _Refused("--dt must be between 0.001 and 1 second")
    try:
        token, notes = resolve_token(args, os.environ)
        OriginPolicy(args.allow_origin)
    except ValueError as e:
        raise _Refused(str(e)) from None
    for note in notes:
        print(note, file=sys.stderr)
    if token is None and not args.no_token:
        raise _Refused(
            f"no operator token: set ${TOKEN_ENV}, pass --token-file PATH, or pass --no-token for open access "
            "(anyone who can reach the page or the API may then change the robot's task)"
        )
    if not is_loopback(args.host) and not token:
        print(
            f"WARNING: binding to {args.host} (not loopback) without a token: anyone who can reach this "
            f"machine can change the robot's task. Set ${TOKEN_ENV} or pass --token-file PATH (and share the "
            "token only with operators).",
            file=sys.stderr,
        )
    return token


def _open_session(args: argparse.Namespace) -> tuple[ReplaySource | None, Any, Any]:
    """(the replayed log or None, the Session, the run log or None); a bad file is refused, no log left."""
    replay = None
    if args.replay is not None:
        args.no_log = True  # a replay writes no log of its own
        try:
            replay = ReplaySource(args.replay)
            session = replay_session(replay)
        except RetaskError as e:
            raise _Refused(f"--replay {e.message}") from None
    try:
        run_log = open_run_log(args)
    except RetaskError as e:
        raise _Refused(e.message) from None
    try:
        spec = args.spec and resolve("spec", args.spec)
        if replay is None:
            session = make_session(resolve("scenario", args.scenario), spec, args.dt, log=run_log,
                                   backend=args.backend)
    except (RetaskError, OSError) as e:
        if run_log is not None:
            run_log.discard()  # nothing ran: no log file
        raise _Refused(str(e) if isinstance(e, RetaskError) else f"cannot read {e.filename}: {e.strerror}") from None
    return replay, session, run_log


def _start(args: argparse.Namespace, session: Any, token: str | None, replay: ReplaySource | None,
           run_log: Any) -> ConsoleApp:
    app = ConsoleApp(
        session,
        host=args.host,
        port=args.port,
        api_port=args.api_port,
        token=token,
        urdf=not args.no_urdf,
        allow_origins=args.allow_origin,
        paused=args.paused or replay is not None,
        verbose=args.verbose,
        replay=replay,
    )
    app.open_access = token is None
    try:
        return app.start()
    except OSError as e:
        app.stop()
        if run_log is not None:
            run_log.discard()  # the console never ran
        raise _Refused(f"cannot bind {args.host}: {e.strerror or e}", status=1) from None


def _announce(app: ConsoleApp, replay: ReplaySource | None, token: str | None, run_log: Any) -> None:
    """Where the page and the API are, and what this console does (stdout: scripts wait for the first line)."""
    print(f"retask console: open {app.url}", flush=True)
    if replay is not None:
        print(f"retask console: replaying {replay.path} (t = {replay.t_start:.3f} to {replay.t_end:.3f} s, "
              f"{replay.runs} run{'s' if replay.runs != 1 else ''} in the log, run {replay.shown} played); "
              "nothing is sent to a robot", flush=True)
    print(f"retask console: websocket API at {app.api_url} (see docs/api.md)", flush=True)
    if token:
        print("retask console: mutating ops need the operator token (not shown)", flush=True)
    else:
        print("retask console: OPEN ACCESS (--no-token): anyone who can reach these ports may change the task",
              flush=True)
    others = [o for o in app.origin_policy.browser_origins if o not in own_origins(app.host, app.port)]
    if others:
        print(f"retask console: also accepting pages from {', '.join(others)}", flush=True)
    if run_log is not None:
        print(f"retask console: run log {run_log.current} (--no-log to keep none)", flush=True)
    print("retask console: Ctrl-C to quit", flush=True)


def _interrupt(signum: int, frame: Any) -> None:
    _signal_name[0] = signal.Signals(signum).name
    raise KeyboardInterrupt
