"""Replay: the Replay folder of a replay console (issue 14 §3: where the log is, a time slider, the
playback speed, Open log) and the "Replay a log" folder of a live console (the log plays in a replay console
of its own: its own page, API and Session; nothing reaches this robot)."""

from __future__ import annotations

import html
from typing import Any

from console.gui.text import _p, _replay_link_html
from console.replay import SPEEDS
from core.errors import RetaskError

NO_LOGS = "(no logs in the runs folder)"
REPLAY_NONE = "A replay opens beside this console, on a page of its own."


def _run_options(runs: int) -> tuple[str, ...]:
    return tuple(f"run {k}" for k in range(1, max(1, runs) + 1))


class ReplayPanel:
    """Play / Pause are the Robot folder's Resume / Pause; a replay changes nothing, so ``update`` turns
    off every control that would (``controls()``: the ops refuse them too)."""

    def __init__(self, host: Any, controls: Any):
        self.host = host
        self.app = host.app
        self.controls = controls
        g, src = host.gui, host.app.replay
        with g.add_folder("Replay"):
            self.replay_md = g.add_html("")
            self.replay_t = g.add_slider(
                "Replay t [s]", min=src.t_start, max=max(src.t_end, src.t_start + src.dt), step=src.dt,
                initial_value=src.t_start, hint="drag (or arrow keys) to show the logged run at this time",
            )
            self.replay_run = g.add_dropdown(
                "Run", _run_options(src.runs), initial_value=f"run {src.shown}",
                hint="a console's log holds one run per Reset, each from its own t = 0: play this one",
            )
            self.replay_speed = g.add_dropdown(
                "Replay speed", tuple(f"{x:g}x" for x in SPEEDS), initial_value="1x", hint="x real time"
            )
            self.replay_path = g.add_text("Log file", src.path, hint="an MCAP run log of the same scenario")
            self.b_open_log = g.add_button("Open log", hint="replay this log instead")
        self._shown: float | None = None
        self.replay_t.on_update(self._on_replay_t)
        self.replay_speed.on_update(self._on_replay_speed)
        self.replay_run.on_update(self._on_replay_run)
        self.b_open_log.on_click(host.queued("Open log", lambda ev: self._open_log(self.replay_path.value)))

    async def _on_replay_t(self, ev: Any) -> None:
        if ev.client is None:  # our own update from the playback, not a browser's drag
            return
        self.host.submit(ev, f"Seek t = {float(self.replay_t.value):.2f} s",
                         lambda: f"showing t = {self.app.op_seek(float(self.replay_t.value))['t']:.2f} s")

    async def _on_replay_speed(self, ev: Any) -> None:
        if ev.client is None:
            return
        x = float(str(self.replay_speed.value).rstrip("x"))
        self.host.submit(ev, f"Replay speed {x:g}x", lambda: f"{self.app.op_replay_speed(x)['speed']:g}x real time")

    async def _on_replay_run(self, ev: Any) -> None:
        if ev.client is None:
            return
        k = int(str(self.replay_run.value).split()[-1])
        if not self.host.allowed(ev):  # the run shown is every viewer's: a locked choice is put back
            self.replay_run.value = f"run {self.app.replay.shown}"
            return
        self.host.submit(ev, f"Replay run {k}", lambda: self._play_run(k))

    def _play_run(self, k: int) -> str:
        r = self.app.op_seek(0.0, run=k)
        self._fit_slider(r)
        return f"playing run {r['run']} of {r['runs']} (t = {r['t_start']:.2f}–{r['t_end']:.2f} s)"

    def _span(self, r: dict) -> tuple[float, float]:
        t0 = float(r["t_start"])
        return t0, max(float(r["t_end"]), t0 + float(self.app.replay.dt))

    def _fit_slider(self, r: dict) -> None:
        self.replay_t.min, self.replay_t.max = self._span(r)

    def _open_log(self, path: str) -> str:
        r = self.app.op_open_log(path)
        self._fit_slider(r)
        return f"replaying {r['path']}"

    def update(self, snap: dict) -> None:
        r = snap.get("replay") or {}
        if not r:
            return
        t = float(r.get("t") or 0.0)
        self.replay_md.content = (
            f"<div data-testid='retask-replay' style='font-size:0.85em'><b>Replay</b> of "
            f"{html.escape(str(r.get('path')))}: nothing is sent to a robot.<br>"
            f"<span data-testid='retask-replay-t'>t = {float(snap.get('t') or 0.0):.2f} s</span> of "
            f"{float(r.get('t_start') or 0):.2f}–{float(r.get('t_end') or 0):.2f} s · "
            f"{'playing' if r.get('playing') else 'paused'} at {float(r.get('speed') or 1):g}x"
            + (f" · <span data-testid='retask-replay-run'>run {r.get('run', 1)} of {r['runs']}</span> (one per "
               "Reset; pick another in Run)" if r.get("runs", 1) > 1 else "") + "</div>"
        )
        runs, shown = int(r.get("runs") or 1), f"run {r.get('run', 1)}"
        if self.replay_run.options != _run_options(runs):  # another log opened
            self.replay_run.options = _run_options(runs)
        if self.replay_run.value != shown:
            self.replay_run.value = shown
        if (self.replay_t.min, self.replay_t.max) != self._span(r):
            self._fit_slider(r)  # another run (the API's seek with run) has its own time span
        if self._shown is None or abs(t - self._shown) > 1e-9:
            self._shown = t
            self.replay_t.value = min(max(t, self.replay_t.min), self.replay_t.max)
        for b in self.controls():
            b.disabled = True


class OpenLogPanel:
    """Open log in a live console: the page links to the replay's own page. The picked log is shared (the
    buttons' right changes it); each browser types its own path (``add_client``: a box only it has)."""

    def __init__(self, host: Any):
        self.host = host
        self.app = host.app
        g = host.gui
        self.folder = g.add_folder("Replay a log", expand_by_default=False)
        with self.folder:
            self._log_opts = self._log_options()
            self.log_pick = g.add_dropdown("Log", self._log_opts, initial_value=self._log_opts[0],
                                           hint="a run log of the runs folder, newest first")
            self._picked = self._log_opts[0]
            self._path_order = self.log_pick.order + 0.5  # each browser's own "or a path" box goes here
            self.b_open_replay = g.add_button(
                "Open replay", hint="plays the log in a replay console of its own: nothing is sent to a robot"
            )
            self.open_log_md = g.add_html(_p(REPLAY_NONE))
            self.b_close_replay = g.add_button("Close replay", visible=False, hint="close the replay's page and API")
        self.paths: dict[int, Any] = {}  # client id -> its own "or a path" box
        self._log_refresh = 0
        self._open_log_shown: str | None = None
        self.log_pick.on_update(self._on_pick)
        self.b_open_replay.on_click(host.queued("Open replay", lambda ev: self._open_replay(ev)))
        self.b_close_replay.on_click(host.queued(
            "Close replay", lambda ev: "closed" if self.app.close_replay() else "no replay was open"))

    def add_client(self, client: Any) -> None:
        """This browser's own "or a path" box (like its draft editor). Why: it was one shared widget, so a
        locked browser's text reached every viewer and won over the log another one picked."""
        with self.folder:
            self.paths[client.client_id] = client.gui.add_text(
                "or a path", "", hint="any MCAP run log (retask sim --log, a console); this browser's only",
                order=self._path_order)

    def drop_client(self, client: Any) -> None:
        self.paths.pop(client.client_id, None)

    async def _on_pick(self, ev: Any) -> None:
        """The picked log is every viewer's: choosing it takes the buttons' right (a locked choice is put back)."""
        if ev.client is not None and not self.host.allowed(ev):
            self.log_pick.value = self._picked
            return
        self._picked = self.log_pick.value

    def _log_options(self) -> tuple[str, ...]:
        return tuple(self.app.log_files()) or (NO_LOGS,)

    def _open_replay(self, ev: Any) -> str:
        box = self.paths.get(getattr(ev, "client_id", None))
        typed = str(box.value).strip() if box is not None else ""
        path = typed or str(self._picked)
        if path == NO_LOGS:
            raise RetaskError("no log chosen: pick one of the runs folder or type a path", kind="bad_request")
        r = self.app.op_open_replay(path)
        self.update()
        return f"replay of {r['path']} at {r['url']}"

    def update(self, snap: dict | None = None) -> None:
        self._log_refresh += 1
        if self._log_refresh % 20 == 1:  # a glob every few seconds, not every GUI update
            opts = self._log_options()
            if opts != self._log_opts:
                self._log_opts = opts
                self.log_pick.options = opts
                self._picked = self.log_pick.value
        rep = self.app.replay_app  # a replay process (console.replay.ReplayProcess)
        shown = _replay_link_html(rep.path, rep.port) if rep is not None and rep.alive else _p(REPLAY_NONE)
        if shown != self._open_log_shown:
            self.open_log_md.content = shown
            self._open_log_shown = shown
            self.b_close_replay.visible = rep is not None
