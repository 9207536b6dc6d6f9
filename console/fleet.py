"""The fleet console: every robot of a fleet on Zenoh in one viser scene, one list, one RUN-STOP.

``FleetClient`` is the console's side of the wire (``console.zlink``), usable without a browser (tests,
benchmarks, scripts): it discovers robots by their liveliness tokens, keeps each one's latest state and
status, sends requests to one robot or to all, and run-stops every robot with one query on
``retask/<fleet>/*/stop``.

What the console shows about a robot is what it heard, never a guess: ``live`` (state within ``stale_s``),
``stale`` (silent longer: its last state is shown greyed, with its age — a partition or a dead process look
the same from here and neither is reported as stopped), and the robot's own mode (running / paused /
run-stopped) from its last status. A robot that comes back (restarted: a new incarnation id; or a partition
healed) is live again at once; a console started later gets the liveliness tokens of the robots already
running.

``FleetConsole`` draws that on a viser page; ``launch`` (``retask fleet``) starts one ``retask robot``
process per ``[[robot]]`` of a scenario (``retask fleet certs`` makes the fleet's certificates).

Security (docs/fleet.md): with ``security`` (the default: ``--certs DIR``) the client's Zenoh session talks
only TLS with mutual authentication and applies the fleet's access control (``zlink.acl``) to what it
receives, so a state, a liveliness token or a reply reaches it only from the robot whose certificate owns
that key; RUN-STOP ALL counts a robot as stopped only on its own reply. ``--insecure`` says so on the page.
"""

from __future__ import annotations

import argparse
import html
import logging
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from console import fleetcerts, zlink
from console.guard import OriginPolicy, guarded_viser, own_origins
from console.gui import OperatorAccess, notify, oversize, oversize_message
from console.wire import TOKEN_ENV, fleet_token, is_loopback, token_matches
from core.errors import RetaskError
from retask_static import resolve
from sim2d.robot.interface import BACKENDS
from sim2d.robot.scenario import load_scenario
from sim2d.robot.stretch import HEADING_NAME, POSITION_NAMES

log = logging.getLogger("retask.fleet")

STALE_S = 1.0
BEAT_S = 0.5
"""The console's heartbeat period (the robots' deadman, ``console.robot.DEADMAN_S``, is 10 beats)."""
QUERY_TIMEOUT_S = 5.0
MODIFY_TIMEOUT_S = 120.0


@dataclass
class RobotView:
    """What this console knows of one robot (mutated only under ``FleetClient._lock``)."""

    name: str
    alive: bool = False
    state: dict | None = None
    status: dict | None = None
    heard_at: float | None = None  # monotonic, last state or status
    inc: str | None = None
    restarts: int = 0
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=5000))


class FleetClient:
    """The console side of a fleet on Zenoh. Thread-safe; Zenoh callbacks only store what arrives."""

    def __init__(
        self,
        fleet: str,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        stale_s: float = STALE_S,
        token: str | None = None,
        security: zlink.Security | None = None,
    ):
        self.fleet = zlink.check_name(fleet, "fleet")
        if token and security is None:
            # Why: over plain links the token would cross the network in clear to whoever listens
            raise RetaskError("an operator token needs the fleet's certificates (--certs): over --insecure it "
                              "would cross the network in clear", kind="bad_request")
        self.token = token
        self.security = security
        self.name = security.name if security else "console"
        self.roster: tuple[str, ...] = security.robots if security else ()
        self.stale_s = float(stale_s)
        self._lock = threading.Lock()
        self.robots: dict[str, RobotView] = {}
        self._changed = threading.Condition(self._lock)
        self.z = zenoh.open(zlink.config(listen, connect, security))
        self._beat = self.z.declare_publisher(zlink.console_key(self.fleet, self.name))
        self._closed = threading.Event()
        threading.Thread(target=self._heartbeat, name="retask-fleet-beat", daemon=True).start()
        base = f"{zlink.PREFIX}/{self.fleet}/*/"
        self._subs = [
            self.z.declare_subscriber(base + zlink.STATE, self._on_state),
            self.z.declare_subscriber(base + zlink.STATUS, self._on_status),
            self.z.liveliness().declare_subscriber(base + zlink.ALIVE, self._on_alive, history=True),
        ]

    def _heartbeat(self) -> None:
        """Every ``BEAT_S``: this console is here (the robots' deadman counts the silence)."""
        while not self._closed.wait(BEAT_S):
            try:
                self._beat.put(b"{}")
            except zenoh.ZError:
                return

    def close(self) -> None:
        self._closed.set()
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.z.close()

    # ------------------------------------------------------------------ incoming

    def _view(self, name: str) -> RobotView:
        v = self.robots.get(name)
        if v is None:
            v = self.robots[name] = RobotView(name)
        return v

    def _decode(self, sample: Any) -> tuple[str, dict] | None:
        name = zlink.robot_of(sample.key_expr, self.fleet)
        if name is None:
            return None
        try:
            return name, zlink.decode_request(sample.payload)
        except RetaskError:
            return None

    def _on_state(self, sample: Any) -> None:
        got = self._decode(sample)
        if got is None:
            return
        now_wall = time.time()
        name, msg = got
        with self._changed:
            v = self._view(name)
            self._heard(v, msg)
            v.state = msg
            wall = msg.get("wall")
            if isinstance(wall, (int, float)):
                v.latency_ms.append((now_wall - wall) * 1e3)
            self._changed.notify_all()

    def _on_status(self, sample: Any) -> None:
        got = self._decode(sample)
        if got is None:
            return
        name, msg = got
        with self._changed:
            v = self._view(name)
            self._heard(v, msg)
            v.status = msg
            self._changed.notify_all()

    def _heard(self, v: RobotView, msg: dict) -> None:
        v.heard_at = time.monotonic()
        v.alive = True
        inc = msg.get("inc")
        if isinstance(inc, str) and inc != v.inc:
            if v.inc is not None:
                v.restarts += 1
                log.warning("robot %s restarted (incarnation %s -> %s)", v.name, v.inc, inc)
            v.inc = inc

    def _on_alive(self, sample: Any) -> None:
        name = zlink.robot_of(sample.key_expr, self.fleet)
        if name is None:
            return
        with self._changed:
            v = self._view(name)
            v.alive = sample.kind == zenoh.SampleKind.PUT
            if not v.alive:
                log.warning("robot %s: liveliness lost (partition or process gone)", name)
            self._changed.notify_all()

    # ------------------------------------------------------------------ what the console shows

    def condition(self, name: str) -> str:
        """``live``, ``stale`` (no word for ``stale_s``, or its liveliness lost) or ``unknown``."""
        with self._lock:
            v = self.robots.get(name)
            if v is None or v.heard_at is None:
                return "unknown"
            if not v.alive or time.monotonic() - v.heard_at > self.stale_s:
                return "stale"
            return "live"

    def overview(self) -> list[dict]:
        """One row per robot: condition, age, mode, phase, banner, warnings, pose (a console's list)."""
        rows = []
        with self._lock:
            views = sorted(self.robots.values(), key=lambda v: v.name)
        for v in views:
            st, su = v.state or {}, v.status or {}
            age = None if v.heard_at is None else time.monotonic() - v.heard_at
            rows.append(
                {
                    "robot": v.name,
                    "condition": self.condition(v.name),
                    "age_s": age,
                    "alive": v.alive,
                    "restarts": v.restarts,
                    "inc": v.inc,
                    "t": st.get("t"),
                    "mode": st.get("mode") or su.get("mode"),
                    "phase": su.get("phase"),
                    "banner": su.get("banner"),
                    "warnings": su.get("warnings") or [],
                    "pose": [st.get(k) for k in (*POSITION_NAMES, HEADING_NAME)],
                }
            )
        return rows

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self.robots)

    def view(self, name: str) -> RobotView | None:
        with self._lock:
            return self.robots.get(name)

    def wait_for(self, pred, timeout: float) -> bool:
        """Wait until ``pred(client)`` holds (re-checked on every message and every 0.1 s)."""
        deadline = time.monotonic() + timeout
        while True:
            if pred(self):
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            with self._changed:
                self._changed.wait(min(0.1, left))

    # ------------------------------------------------------------------ outgoing

    def request(self, robot: str, op: str, timeout: float | None = None, **args: Any) -> zlink.Reply:
        """One robot's reply to ``op`` (raises RetaskError if it does not answer within ``timeout``)."""
        zlink.check_name(robot, "robot")
        timeout = timeout or (MODIFY_TIMEOUT_S if op == "modify" else QUERY_TIMEOUT_S)
        replies = zlink.query(self.z, zlink.key(self.fleet, robot, zlink.CMD), self._msg(op, args), timeout, self.fleet)
        if not replies:
            raise RetaskError(f"robot {robot} did not answer {op} within {timeout:g} s", kind="unreachable")
        return replies[0]

    def send_raw(self, robot: str, payload: bytes, timeout: float = QUERY_TIMEOUT_S) -> list[zlink.Reply]:
        return zlink.query(self.z, zlink.key(self.fleet, robot, zlink.CMD), payload, timeout, self.fleet)

    def request_all(self, op: str, timeout: float | None = None, **args: Any) -> dict[str, zlink.Reply]:
        """``op`` to every robot at once (one query on ``retask/<fleet>/*/cmd``): replies by robot."""
        timeout = timeout or (MODIFY_TIMEOUT_S if op == "modify" else QUERY_TIMEOUT_S)
        key_expr = zlink.key(self.fleet, "*", zlink.CMD)
        return {r.robot: r for r in zlink.query(self.z, key_expr, self._msg(op, args), timeout, self.fleet)}

    def _msg(self, op: str, args: dict) -> dict:
        return self._signed({"op": op, **args})

    def _signed(self, body: dict) -> dict:
        """``body`` with this console's token (every ``cmd`` request; only over authenticated links)."""
        return {**body, **({"token": self.token} if self.token else {})}

    def run_stop_all(self, reason: str = "operator pressed RUN-STOP (fleet console)", timeout: float = 2.0) -> dict:
        """Run-stop every robot with one query; ``{"stopped": [...], "missing": [...], "authenticated"}``.

        A robot counts as stopped only on its own ``ok`` reply: the name is read from the key the reply came
        on (``zlink.parse_reply``), and with certificates the access control lets only robot rN's session
        reply on rN's key, so another party's answer never confirms rN. ``missing`` ("not confirmed"): every
        robot of the roster (the certificates' ``fleet.json``) or heard from that did not confirm. No token:
        stopping is the safe direction, every console may (releasing it needs the token)."""
        key_expr = zlink.key(self.fleet, "*", zlink.STOP)
        replies = zlink.query(self.z, key_expr, {"reason": reason}, timeout, self.fleet)
        stopped = sorted({r.robot for r in replies if r.ok})
        expected = set(self.roster) | set(self.names())
        return {"stopped": stopped, "missing": sorted(expected - set(stopped)), "replies": replies,
                "authenticated": self.security is not None}

    def latency_ms(self) -> list[float]:
        with self._lock:
            return [x for v in self.robots.values() for x in v.latency_ms]


# ---------------------------------------------------------------------------------------------- the page

_COLOURS = [(230, 90, 60), (60, 130, 230), (60, 180, 90), (200, 160, 40), (160, 80, 200), (40, 180, 190)]
_BANNER = {"red": "#c0392b", "orange": "#d35400", "yellow": "#b7950b", "green": "#1e8449", "blue": "#2471a3",
           "grey": "#616a6b"}
ALL = "all robots"


class FleetConsole:
    """The viser page: the lab, one marker per robot (greyed while stale), the list, edits, RUN-STOP ALL."""

    def __init__(
        self,
        client: FleetClient,
        *,
        host: str = "127.0.0.1",
        port: int = 8090,
        hz: float = 10.0,
        allow_origins: Sequence[str] = (),
    ):
        self.client = client
        # rights as on the single-robot page (console.gui.OperatorAccess): with a token (the one this
        # console sends to the robots), a browser acts only once it has unlocked itself with it
        self.access = OperatorAccess(bool(client.token), lambda given: token_matches(client.token or None, given))
        self.drafts: dict[int, FleetDraft] = {}
        self._options: tuple[str, ...] = (ALL,)
        self._drafts_lock = threading.Lock()
        self.period = 1.0 / hz
        # as the single-robot console's page: only its own origin (or --allow-origin) may open the socket,
        # only camera/value/drag messages arrive, stalled clients are let go, no share tunnel (console.guard)
        self.origins = OriginPolicy(allow_origins)
        self.origins.set_own(own_origins(host, port))
        self.server = guarded_viser(host, port, self.origins, verbose=False)
        self.origins.set_own(own_origins(host, self.server.get_port()))
        self.server.gui.configure_theme(show_share_button=False)
        self._drawn: dict[str, dict] = {}
        self._layout_for: str | None = None
        self._closed = threading.Event()
        self._build_gui()
        self._thread = threading.Thread(target=self._render, name="retask-fleet-render", daemon=True)

    def start(self) -> FleetConsole:
        self._thread.start()
        return self

    def close(self) -> None:
        self._closed.set()
        self._thread.join(2.0)
        self.server.stop()

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        """Shared: the security banner, RUN-STOP ALL with its last outcome, and the list. Each browser's own
        (``FleetDraft``, built when it connects): the target, the event and modification texts, their buttons
        and their results."""
        g = self.server.gui
        self.security_html = g.add_html(_security_html(self.client))
        self.b_stop = g.add_button("RUN-STOP ALL ROBOTS", color="red")
        self.b_stop.on_click(self._on_run_stop)
        self.stop_html = g.add_html("")
        self.list_md = g.add_html("<p>looking for robots…</p>")
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def _on_connect(self, client: Any) -> None:
        with self._drafts_lock:
            self.access.on_connect(client)
            self.drafts[client.client_id] = FleetDraft(self, client, self._options)

    def _on_disconnect(self, client: Any) -> None:
        self.access.on_disconnect(client)
        with self._drafts_lock:
            self.drafts.pop(client.client_id, None)

    async def _on_run_stop(self, ev: Any) -> None:
        """Every viewer may stop (the safe-direction act; a locked browser too): releasing is ``Resume``,
        gated by the operator's right. A coroutine on viser's loop that only starts a thread, so it never
        waits behind clicks queued in viser's pool."""
        threading.Thread(target=self._run_stop, args=(ev,), name="retask-fleet-runstop", daemon=True).start()

    stop_timeout_s = QUERY_TIMEOUT_S
    """How long RUN-STOP ALL waits for the robots' confirmations before it names the others "not confirmed"
    (the query returns at once when every robot that can hear it has answered)."""

    def _run_stop(self, ev: Any) -> None:
        out = self.client.run_stop_all(timeout=self.stop_timeout_s)
        self.stop_html.content = _stop_html(out)
        miss = out["missing"]
        text = f"RUN-STOP confirmed by {', '.join(out['stopped']) or 'no robot'}" + (
            f"; not confirmed: {', '.join(miss)}" if miss else "")
        log.warning("RUN-STOP ALL from the page: %s", text)
        notify(ev, "RUN-STOP", text, "red" if miss else "blue")

    def send(self, ev: Any, draft: FleetDraft, op: str, **args: Any) -> threading.Thread | None:
        """``op`` to the draft's target, for the browser behind ``ev`` (refused while it is locked); the
        replies show in that browser's result. Runs on its own thread: a modification may take seconds."""
        if not self.access.allowed(ev):
            return None
        target = draft.target.value

        def go() -> None:
            try:
                if target == ALL:
                    replies = self.client.request_all(op, **args)
                else:
                    replies = {target: self.client.request(target, op, **args)}
            except RetaskError as e:
                draft.result.content = f"**{op}:** {html.escape(e.message)}"
                return
            draft.result.content = f"**{op}**\n" + (_replies_md(op, replies) or "no robot answered")

        th = threading.Thread(target=go, daemon=True)  # never on viser's pool
        th.start()
        return th

    # ------------------------------------------------------------------ scene

    def _render(self) -> None:
        while not self._closed.wait(self.period):
            try:
                self._frame()
            except Exception:
                log.exception("fleet render failed")

    def _frame(self) -> None:
        rows = self.client.overview()
        names = [r["robot"] for r in rows]
        opts = (ALL, *names)
        if opts != self._options:
            with self._drafts_lock:
                self._options = opts
                for d in list(self.drafts.values()):
                    d.target.options = opts
        if rows and self._layout_for is None:
            self._draw_layout(rows[0]["robot"])
        for i, r in enumerate(rows):
            self._draw_robot(i, r)
        self.list_md.content = _list_html(rows)

    def _draw_layout(self, robot: str) -> None:
        try:
            info = self.client.request(robot, "info", timeout=2.0)
        except RetaskError:
            return
        if not info.ok:
            return
        d = info.result
        s = self.server.scene
        w, h = d["arena"]
        s.add_grid("/lab/floor", width=w, height=h, position=(w / 2, h / 2, 0.0), cell_size=1.0)
        for i, wall in enumerate(d.get("walls") or []):
            (ax, ay), (bx, by) = wall["a"], wall["b"]
            s.add_box(f"/lab/wall{i}", color=(120, 120, 120), dimensions=(math.hypot(bx - ax, by - ay) or 0.01,
                      wall["thickness"], 0.4), position=((ax + bx) / 2, (ay + by) / 2, 0.2),
                      wxyz=_yaw(math.atan2(by - ay, bx - ax)))
        for name, e in (d.get("entities") or {}).items():
            if e.get("kind") == "peer":
                continue
            colour = {"object": (220, 50, 50), "depot": (90, 90, 200), "cone": (250, 140, 0)}.get(e["kind"], (150,) * 3)
            s.add_cylinder(f"/lab/{name}", radius=max(0.05, e["radius"]), height=0.05, color=colour,
                           position=(e["x"], e["y"], 0.025))
            s.add_label(f"/lab/{name}/label", name, position=(0, 0, 0.3))
        cam = self.server.initial_camera
        cam.look_at = (w / 2, h / 2, 0.0)
        cam.position = (w / 2, -0.3 * h, 0.6 * max(w, h))
        self._layout_for = robot

    def _draw_robot(self, i: int, r: dict) -> None:
        x, y, th = r["pose"]
        if x is None or y is None:
            return
        s = self.server.scene
        name = r["robot"]
        live = r["condition"] == "live"
        colour = _COLOURS[i % len(_COLOURS)] if live else (150, 150, 150)
        d = self._drawn.get(name)
        if d is None or d["colour"] != colour:
            frame = s.add_frame(f"/fleet/{name}", show_axes=False)
            s.add_cylinder(f"/fleet/{name}/base", radius=0.17, height=0.25, color=colour, position=(0, 0, 0.125))
            s.add_box(f"/fleet/{name}/front", color=(240, 200, 40), dimensions=(0.08, 0.12, 0.03),
                      position=(0.14, 0, 0.26))
            label = s.add_label(f"/fleet/{name}/label", name, position=(0, 0, 0.6))
            d = self._drawn[name] = {"frame": frame, "label": label, "colour": colour}
        d["frame"].position = (x, y, 0.0)
        d["frame"].wxyz = _yaw(th or 0.0)
        tag = name if live else f"{name} (stale {r['age_s'] or 0:.0f} s)"
        if d.get("tag") != tag:
            d["label"].text = tag
            d["tag"] = tag


class FleetDraft:
    """One browser's own controls on the fleet page (not shared state, as ``console.gui.Draft``): where to
    send, the event name, the modification text (capped as the single console's editor), the buttons and
    the result of its last action."""

    def __init__(self, console: FleetConsole, client: Any, options: tuple[str, ...]):
        g = client.gui
        self.client = client
        self.target = g.add_dropdown("Send to", options=options, initial_value=ALL)
        self.ev_name = g.add_text("Event", initial_value="")
        self.b_pulse = g.add_button("Pulse event")
        self.editor = g.add_text("Modification", initial_value="", multiline=True)
        self.b_dry = g.add_button("Validate (dry run)")
        self.b_apply = g.add_button("Apply")
        self.b_pause = g.add_button("Pause")
        self.b_resume = g.add_button("Resume (releases run-stop)")
        self.result = g.add_markdown("")
        for box in (self.ev_name, self.editor):
            self._cap(box)
        send = console.send
        self.b_pulse.on_click(lambda ev: send(ev, self, "event", name=self.ev_name.value))
        self.b_dry.on_click(lambda ev: send(ev, self, "modify", spec=self.editor.value, dry_run=True))
        self.b_apply.on_click(lambda ev: send(ev, self, "modify", spec=self.editor.value, dry_run=False))
        self.b_pause.on_click(lambda ev: send(ev, self, "pause"))
        self.b_resume.on_click(lambda ev: send(ev, self, "resume"))

    def _cap(self, box: Any) -> None:
        """A text over the spec limit is put back to its previous value, with a message (inline on viser's
        loop, in order with the next edit, as ``console.gui.Draft._on_edit``)."""
        accepted = [box.value]

        async def on_edit(ev: Any) -> None:
            size = oversize(box.value)
            if size is None:
                accepted[0] = box.value
                return
            box.value = accepted[0]
            self.result.content = f"**Refused:** {oversize_message(size)}. The box keeps its previous text."
            notify(ev, "Text too large", oversize_message(size), "red")

        box.on_update(on_edit)


def _replies_md(op: str, replies: dict[str, zlink.Reply]) -> str:
    lines = []
    for name, r in sorted(replies.items()):
        if r.ok:
            res = r.result if isinstance(r.result, dict) else {}
            extra = f" kinds {', '.join(res.get('kinds') or [])}" if op == "modify" else ""
            lines.append(f"- **{name}**: ok{extra}")
        else:
            where = f" ({r.error.get('field')})" if r.error.get("field") else ""
            lines.append(f"- **{name}**: refused{where}: {html.escape(str(r.error.get('message')))}")
    return "\n".join(lines)


def _security_html(client: FleetClient) -> str:
    sec = getattr(client, "security", None)
    if sec is not None:
        return (f"<p style='margin:0;color:#1e8449'>TLS, mutual authentication, access control: console "
                f"{html.escape(sec.name)}, robots {html.escape(', '.join(sec.robots))}</p>")
    return ("<div style='background:#c0392b;color:white;padding:4px 6px;font-weight:bold'>INSECURE (--insecure): "
            "plain Zenoh links; nothing a robot or peer says is authenticated, and anyone on the network can "
            "publish, answer or listen</div>")


def _stop_html(out: dict) -> str:
    """The last RUN-STOP ALL: who confirmed, and each robot that did not, named in red."""
    ok = ", ".join(html.escape(n) for n in out["stopped"]) or "no robot"
    how = "" if out.get("authenticated") else " (unauthenticated: --insecure)"
    parts = [f"<p style='margin:2px 0'>RUN-STOP confirmed by {ok}{how}</p>"]
    parts += [f"<p style='margin:2px 0;color:#c0392b;font-weight:bold'>{html.escape(n)}: not confirmed</p>"
              for n in out["missing"]]
    return "".join(parts)


def _yaw(a: float) -> tuple[float, float, float, float]:
    return (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))


def _list_html(rows: list[dict]) -> str:
    if not rows:
        return "<p>no robot found yet (liveliness on retask/&lt;fleet&gt;/*/alive)</p>"
    out = []
    for r in rows:
        b = r.get("banner") or {}
        if r["condition"] != "live":
            colour, title = "#7f8c8d", f"STALE: nothing heard for {r['age_s'] or 0:.1f} s (last: {b.get('title', '')})"
        else:
            colour, title = _BANNER.get(b.get("colour"), "#616a6b"), b.get("title", "")
        t = r.get("t")
        mode, phase = html.escape(str(r.get("mode"))), html.escape(str(r.get("phase")))
        head = f"<b>{html.escape(r['robot'])}</b> · {mode} · {phase}"
        head += f" · t = {t:.1f} s" if isinstance(t, (int, float)) else ""
        head += f" · restarted {r['restarts']}×" if r["restarts"] else ""
        warns = "".join(f"<li>{html.escape(str(w.get('kind')))}: {html.escape(str(w.get('text')))}</li>"
                        for w in r["warnings"][:4])
        out.append(
            f'<div style="border-left:6px solid {colour};padding:2px 6px;margin:4px 0">{head}<br>'
            f'<span style="color:{colour}">{html.escape(title)}</span>'
            + (f"<ul style='margin:0'>{warns}</ul>" if warns else "")
            + "</div>"
        )
    return "".join(out)


# ---------------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="retask console --fleet", description="one console for a fleet on Zenoh")
    p.add_argument("--fleet", required=True, help="fleet name (robots publish under retask/<fleet>/)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="a robot's Zenoh endpoint (default tcp/127.0.0.1:7450; one is enough, gossip finds the rest)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8090)
    p.add_argument("--stale", type=float, default=STALE_S, help="seconds of silence after which a robot is stale")
    sec = p.add_mutually_exclusive_group()
    sec.add_argument("--certs", default=None, metavar="DIR",
                     help="the fleet's certificates (retask fleet certs; default $RETASK_FLEET_CERTS, else "
                     "~/.config/retask/fleets/<fleet>)")
    sec.add_argument("--insecure", action="store_true",
                     help="plain TCP, no authentication (the page says so in red)")
    p.add_argument("--name", default=None, help="this console's name in the certificates (default: the only one)")
    tok = p.add_mutually_exclusive_group()
    tok.add_argument("--token", default=None,
                     help="the robots' operator token; the page then asks each browser for it before it acts "
                     f"(default $RETASK_FLEET_TOKEN, else ${TOKEN_ENV}; prefer those or --token-file)")
    tok.add_argument("--token-file", default=None, metavar="PATH", help="read the token from this file (chmod 600)")
    p.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="also accept browser pages from this origin (default: only this console's page)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    connect = args.connect if args.connect is not None else [zlink.default_endpoint(0, not args.insecure)]
    token = fleet_token(args, os.environ, "retask console")
    if not is_loopback(args.host) and not token:
        print(f"WARNING: the fleet console on {args.host} (not loopback) without a token: anyone who opens the "
              "page acts on every robot", file=sys.stderr)
    try:
        security = None if args.insecure else _console_security(args)
        if security is None:
            log.warning("INSECURE (--insecure): plain Zenoh links, nothing any robot or peer says is authenticated")
        client = FleetClient(args.fleet, connect=connect, listen=args.listen, stale_s=args.stale, token=token,
                             security=security)
        con = FleetConsole(client, host=args.host, port=args.port, allow_origins=args.allow_origin).start()
    except (RetaskError, zenoh.ZError, OSError, ValueError) as e:
        print(f"retask console: {e}", file=sys.stderr)
        return 2
    how = "TLS + access control" if security else "INSECURE: plain links, nothing authenticated"
    print(f"retask console: fleet {args.fleet} at http://{args.host}:{args.port} (Zenoh: connect {connect}; {how})",
          flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    con.close()
    client.close()
    os._exit(0)


def _console_security(args: argparse.Namespace) -> zlink.Security:
    d = fleetcerts.certs_dir(args.certs, args.fleet, os.environ)
    name = args.name
    if name is None:
        consoles = fleetcerts.roster(d)[1]
        if len(consoles) != 1:
            raise RetaskError(f"{d}: consoles {', '.join(consoles)}: say which with --name", kind="bad_request")
        name = consoles[0]
    return fleetcerts.load(d, name, args.fleet, role="console")


def launch(argv: list[str] | None = None) -> int:
    """``retask fleet --scenario F``: one ``retask robot`` process per [[robot]], default endpoints, with
    the fleet's certificates (made in the default place if there are none). ``retask fleet certs ...``
    makes certificates (``console.fleetcerts``)."""
    if argv and argv[0] == "certs":
        return fleetcerts.main(argv[1:])
    p = argparse.ArgumentParser(prog="retask fleet", description="start every [[robot]] of a scenario "
                                "(retask fleet certs DIR --robots ... --consoles ...: make its certificates)")
    p.add_argument("--scenario", required=True)
    p.add_argument("--fleet")
    p.add_argument("--logs", help="directory for one MCAP log per robot")
    p.add_argument("--port", type=int, default=zlink.DEFAULT_PORT, metavar="BASE",
                   help="robot i listens on 127.0.0.1:BASE+i (default %(default)s)")
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="what moves in every robot (default: the scenario's)")
    sec = p.add_mutually_exclusive_group()
    sec.add_argument("--certs", default=None, metavar="DIR",
                     help="the fleet's certificates (default $RETASK_FLEET_CERTS, else ~/.config/retask/fleets/"
                     "<fleet>; made there, with one console c1, if missing)")
    sec.add_argument("--insecure", action="store_true", help="plain TCP, no authentication")
    args = p.parse_args(argv)
    if not 0 < args.port < 65536 - 256:
        print(f"retask fleet: --port must be between 1 and {65535 - 256}", file=sys.stderr)
        return 2
    args.scenario = resolve("scenario", args.scenario)
    try:
        sc = load_scenario(args.scenario)
    except RetaskError as e:
        print(f"retask fleet: {e}", file=sys.stderr)
        return 2
    if not sc.fleet:
        print(f"retask fleet: {args.scenario} has no [[robot]] tables", file=sys.stderr)
        return 2
    fleet = args.fleet or sc.name
    sec_args = ["--insecure"]
    if not args.insecure:
        d = fleetcerts.certs_dir(args.certs, fleet, os.environ)
        if not (d / fleetcerts.ROSTER).exists():
            fleetcerts.make_fleet(d, [f.name for f in sc.fleet], ["c1"], fleet=fleet)
            print(f"retask fleet: made the fleet's certificates in {d} (robots {', '.join(f.name for f in sc.fleet)}"
                  "; console c1)", flush=True)
        sec_args = ["--certs", str(d)]
    procs = []
    scheme = "tcp" if args.insecure else "tls"
    eps = [f"{scheme}/127.0.0.1:{args.port + i}" for i in range(len(sc.fleet))]
    for i, fr in enumerate(sc.fleet):
        cmd = [sys.executable, "-m", "console.cli", "robot", "--scenario", args.scenario, "--robot", fr.name,
               "--fleet", fleet, *sec_args, "--listen", eps[i],
               *(a for j, ep in enumerate(eps) if j != i for a in ("--connect", ep))]
        if args.backend:
            cmd += ["--backend", args.backend]
        if args.logs:
            os.makedirs(args.logs, exist_ok=True)
            cmd += ["--log", os.path.join(args.logs, f"{fr.name}.mcap")]
        procs.append(subprocess.Popen(cmd))
    print(f"retask fleet: {fleet}: {', '.join(f.name for f in sc.fleet)} started on {', '.join(eps)}"
          f"{' INSECURE (plain TCP, nothing authenticated)' if args.insecure else ' (TLS, mutual authentication)'}"
          f"; console: retask console --fleet {fleet} --connect {eps[0]} {' '.join(sec_args)}", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5) and all(pr.poll() is None for pr in procs):
            pass
    except KeyboardInterrupt:
        pass
    for pr in procs:
        if pr.poll() is None:
            pr.send_signal(signal.SIGTERM)
    for pr in procs:
        try:
            pr.wait(10)
        except subprocess.TimeoutExpired:
            pr.kill()
    return 0
