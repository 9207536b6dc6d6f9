"""The top of the panel: the banner, RUN-STOP, the click acknowledgements and the suggested fix."""

from __future__ import annotations

import logging
import threading
from typing import Any

from console.actions import DONE
from console.gui.page import page_html
from console.gui.text import (
    OPEN_ACCESS_HTML,
    RELEASE_LABEL,
    SHOWN_ACKS,
    T_FMT,
    _acks_html,
    _banner,
    _num,
    banner_html,
    facts,
    notify,
)

log = logging.getLogger("retask.console.gui")


STOP_LABEL = "RUN-STOP  (Esc)"
STOPPED_LABEL = "STOPPED — release…"
NO_ROBOT_LABEL = "No robot here (replay)"
STOP_HINT = "stop the robot now (keys: Esc, or Space outside text boxes); any viewer may stop it"


class BannerPanel:
    """The single most important thing (``banner_html``) with the RUN-STOP state, the RUN-STOP button (pinned
    on screen by the page script), the last clicks and what became of them, and "Apply suggested fix"."""

    def __init__(self, host: Any):
        self.host = host
        g = host.gui
        self.banner = g.add_html(_banner("grey", "Starting…"))
        # pinned: fixed on screen over the scene's bottom-left corner, never scrolled away (see page.js)
        self.b_stop = g.add_button(STOP_LABEL, color="red", hint=STOP_HINT)
        self.b_stop.on_click(self._on_run_stop)
        self.page = g.add_html("")  # the page script, once the link box exists (install_page)
        self.beat = g.add_html("")  # the heartbeat: a page that sees no new one has lost its console
        self._beats = 0
        self.acks_html = g.add_html(_acks_html([]))
        self._acks_lock = threading.Lock()
        self.fix: str | None = None
        self.fix_button: Any = None

    def add_fix_button(self) -> None:
        """Below the link box (the order the page has always had)."""
        self.fix_button = self.host.gui.add_button(
            "Apply suggested fix", color="orange", visible=False, hint="apply the fix proposed for the warning above",
        )
        self.fix_button.on_click(
            self.host.queued("Suggested fix", lambda ev: self.host.apply_text(ev, self.fix, "Fix"))
        )

    def install_page(self, pick_uuid: str) -> None:
        self.page.content = page_html(self.b_stop._impl.uuid, pick_uuid)

    async def _on_run_stop(self, ev: Any) -> None:
        """Never queued: a coroutine, so viser runs it on its event loop, not its thread pool (clicks waiting
        there must not delay RUN-STOP); ``op_run_stop`` never blocks. Not gated by the token: stopping is the
        safe direction, every viewer may take it (only the operator's right releases it); the timeline and
        the log name the browser. The banner follows at the next GUI update; the acknowledgement now."""
        app, cid = self.host.app, getattr(ev, "client_id", None)
        who = f"browser {cid}" + ("" if self.host.can_edit_client(getattr(ev, "client", None)) else " (locked)")
        try:
            r = app.acting(who, lambda: self.host.call("run_stop", reason="RUN-STOP pressed in the browser"))
        except Exception as e:  # never an exception in viser; the operator is told
            log.exception("gui: run-stop failed")
            notify(ev, "Run-stop failed", f"{type(e).__name__}: {e}", "red")
            return
        self.host.actions.record("RUN-STOP", DONE, f"engaged at t = {_num(r.get('t'), T_FMT)} s", cid)

    def show_acks(self) -> None:
        """Called from viser's event loop (a click queued) and from the action worker (a click done).
        Why the lock around reading and setting: without it a click's older view ("queued") could be set
        after the worker's newer one ("done") and stay on the page until the next click."""
        with self._acks_lock:
            self.acks_html.content = _acks_html(self.host.actions.recent(SHOWN_ACKS))

    def update(self, snap: dict) -> None:
        con, mode, warnings, active = facts(snap)
        replay = self.host.app.replay is not None
        hold = getattr(self.host.app, "hold_status", lambda: None)()
        html_, fix = banner_html(snap, con, mode, warnings, active, self.host.app.busy, replay=replay, hold=hold)
        if getattr(self.host.app, "open_access", False):  # started with --no-token: every viewer is told
            html_ = html_[: -len("</div>")] + OPEN_ACCESS_HTML + "</div>"
        self.banner.content = html_
        self._show_stop(mode, replay)
        self._beats += 1
        self.beat.content = f"<i data-retask-beat='{self._beats}' hidden></i>"
        self.fix = fix
        if self.fix_button is not None:
            self.fix_button.visible = fix is not None

    def _show_stop(self, mode: str, replay: bool) -> None:
        """The pinned button shows the state: red "RUN-STOP (Esc)" while off, dark "STOPPED — release…" while
        engaged (another press keeps it engaged), and where this page cannot stop a robot it says so there."""
        if replay:
            label, colour, hint = NO_ROBOT_LABEL, "gray", "this page replays a log: there is no robot to stop"
        elif mode == "run-stopped":
            label, colour, hint = STOPPED_LABEL, "dark", f"the robot is run-stopped; '{RELEASE_LABEL}' releases it"
        else:
            label, colour, hint = STOP_LABEL, "red", STOP_HINT
        b = self.b_stop
        if b.label != label:
            b.label, b.color, b.hint = label, colour, hint
        b.disabled = replay
