"""The fleet console's page (``retask console --fleet``): every robot of a fleet on Zenoh in one viser scene,
one list, one RUN-STOP.

``FleetConsole`` draws what its ``console.fleetlink.FleetClient`` heard: the lab, one marker per robot
(greyed while stale, with its age), the list with each robot's banner and warnings, RUN-STOP ALL with who
confirmed it, and each browser's own controls (``FleetDraft``: where to send, an event, a modification,
pause and resume). Rights as on the single-robot page (``console.gui.OperatorAccess``); the origin, message
and stall rules of ``console.guard``. ``--insecure`` says so on the page in red.
"""

from __future__ import annotations

import html
import logging
import math
import threading
from collections.abc import Sequence
from typing import Any

from console import zlink
from console.fleetlink import QUERY_TIMEOUT_S, FleetClient
from console.guard import OriginPolicy, guarded_viser, own_origins
from console.gui import OperatorAccess, notify, oversize, oversize_message
from console.wire import token_matches
from core.errors import RetaskError

log = logging.getLogger("retask.fleet")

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
            extra = f" kinds {', '.join(res.get('kinds') or [])}" if "kinds" in res else ""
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
