"""The control panel: what the operator reads and clicks.

Top to bottom, most urgent first: a coloured banner with the single most important thing (run-stop,
violation, a deadline that will be missed — with a one-click fix — or "on track"), the robot controls,
one button per event, the spec editor (Validate = dry run, Apply), warnings with their fixes,
obligations with deadlines and slack (table and live plot), automata and loop times, and the history.

Status, banner, buttons and the running spec are server-wide: every browser sees the same. What a person
types is not shared state: each browser gets its own draft editor (Validate, Apply, Load running spec and
their result), built for it in ``on_client_connect`` with ``client.gui``. Callbacks go through
``ConsoleApp.op_*`` (validation, the Session lock, one modification at a time). With a token, each browser
must unlock itself before any input of it changes anything; console.guard keeps every other viser input
(share tunnel, uploads, props other than a value) from arriving at all.
"""

from __future__ import annotations

import html
import logging
import math
import re
import threading
from typing import Any

import numpy as np

from console.app import MAX_TOKEN_CHARS, error_dict
from console.loop import time_slack
from core.errors import RetaskError
from core.parse import MAX_BYTES as MAX_SPEC_BYTES

log = logging.getLogger("retask.console.gui")

MAX_PLOT_SERIES = 4
TIGHT_SLACK_S = 5.0
"""Time slack (s) below which an obligation is reported as tight (yellow)."""
SPEC_LABEL = "Spec"


def _md_code(text: str) -> str:
    """Fenced code block that cannot be broken out of by the text itself."""
    return "```\n" + str(text).replace("`", "\u02cb") + "\n```"


def _md_inline(text: str) -> str:
    t = str(text).replace("`", "\u02cb").replace("|", "\u2223").replace("\n", " ")
    return f"`{t}`"


def _num(v: Any, fmt: str = "{:.1f}", none: str = "–") -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return none
    return fmt.format(v)


def _banner(colour: str, title: str, body: str = "") -> str:
    colours = {
        "red": ("#fde2e2", "#b71c1c"),
        "orange": ("#fff0d9", "#a65b00"),
        "yellow": ("#fff9d6", "#7a6400"),
        "green": ("#e3f6e6", "#1b6e2d"),
        "blue": ("#e2eefc", "#0d47a1"),
        "grey": ("#eeeeee", "#333333"),
    }
    bg, fg = colours.get(colour, colours["grey"])
    b = f"<div style='margin-top:4px;font-size:0.85em'>{html.escape(body)}</div>" if body else ""
    return (
        f"<div data-testid='retask-banner' data-level='{colour}' style='background:{bg};color:{fg};"
        f"border-left:6px solid {fg};padding:8px 10px;border-radius:4px;font-family:sans-serif'>"
        f"<b>{html.escape(title)}</b>{b}</div>"
    )


def _spec_html(spec: str) -> str:
    """The running spec, wrapped (long conjuncts stay readable in the narrow panel), HTML-escaped."""
    return (
        "<pre data-testid='retask-running-spec' style='white-space:pre-wrap;word-break:break-word;"
        "font-size:12px;line-height:1.35;background:#f6f8fa;border-radius:4px;padding:6px 8px;margin:0'>"
        f"{html.escape(spec)}</pre>"
    )


def _nan(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else float("nan")


def _p(text: str) -> str:
    return f"<div style='font-size:0.85em'>{html.escape(text)}</div>"


def _tag(text: str, colour: str) -> str:
    """A small coloured label (works without emoji fonts, which headless browsers often lack)."""
    bg = {"red": "#c62828", "orange": "#ef6c00", "yellow": "#f9a825", "green": "#2e7d32"}.get(colour, "#616161")
    return (
        f"<span style='background:{bg};color:white;border-radius:3px;padding:0 4px;font-size:0.85em;"
        f"white-space:nowrap'>{html.escape(text)}</span>"
    )


def format_error(err: dict, text: str | None = None) -> str:
    """A located spec error as markdown: where, what, the line and a caret, what was expected."""
    line, col = err.get("line"), err.get("column")
    where = ""
    if line is not None:
        where = f"line {line}" + (f", column {col}" if col is not None else "")
    out = [f"**Error{' at ' + where if where else ''}:** {_md_inline(err.get('message', 'error'))}"]
    src = err.get("source_line")
    if src is None and text is not None and isinstance(line, int) and line >= 1:
        lines = str(text).splitlines()
        if line <= len(lines):
            src = lines[line - 1]
    if src is not None:
        caret = (" " * (col - 1) + "^") if isinstance(col, int) and col >= 1 else ""
        out.append(_md_code(f"{src}\n{caret}" if caret else src))
    if err.get("expected"):
        out.append(f"Expected: {_md_inline(err['expected'])}")
    out.append("The running task is unchanged.")
    return "\n\n".join(out)


def format_modify(res: dict, dry_run: bool) -> str:
    """What findMods found (dry run) or what was applied, with feedback and cost."""
    kinds = ", ".join(res.get("kinds") or []) or "none"
    infeasible = any(f.get("kind") == "infeasible" for f in res.get("feedback") or [])
    head = "**Applied**"
    if dry_run:
        head = ("**Valid but predicted infeasible — nothing changed yet** (Apply asks to confirm). Apply would make"
                if infeasible else "**Valid — nothing changed yet.** Apply would make")
    t = _num(res.get("t"))
    out = [f"{head}: {kinds} modification (at t = {t} s)."]
    mods = res.get("mods") or {}
    for a in mods.get("additions") or []:
        op = {"&": "conjunction (&)", "|": "disjunction (|)"}.get(a.get("op"), a.get("op"))
        out.append(f"- adds by {op}: {_md_inline(a.get('spec'))}")
    for c in mods.get("changes") or []:
        out.append(
            f"- changes {'/'.join(c.get('kinds') or [])}: {_md_inline(c.get('old'))} → {_md_inline(c.get('new'))}"
        )
    for f in res.get("feedback") or []:
        out.append(f"- **{html.escape(str(f.get('kind')))}:** {html.escape(str(f.get('text')))}")
    ms = res.get("ms") or {}
    if ms:
        parts = " · ".join(f"{k} {_num(v, '{:.1f}')} ms" for k, v in ms.items() if k != "total")
        total = _num(ms.get("total"), "{:.1f}")
        out.append(f"{'Estimated cost' if dry_run else 'Cost'}: **{total} ms** ({parts})")
    return "\n".join(out)


def event_names(snap: dict) -> tuple[str, ...]:
    """Events of the running spec (and the scenario): telemetry gives ``{"declared": [...], ...}``."""
    ev = snap.get("events")
    if isinstance(ev, dict):
        ev = ev.get("declared")
    return tuple(str(e) for e in ev or [])



def _verdict(snap: dict) -> str:
    """The task's word and the world's next to each other: "so far satisfied · world: holding obj1"."""
    sat = snap.get("satisfied_so_far")
    out = snap.get("outcome") if isinstance(snap.get("outcome"), dict) else {}
    word = "" if sat is None else (" · task: so far satisfied" if sat else " · task: **NOT satisfied**")
    world = f" · world: {html.escape(str(out['text']))}" if out.get("text") else ""
    return word + world

class ConsoleGui:
    def __init__(self, server: Any, app: Any):
        self.server = server
        self.app = app
        self.gui = server.gui
        self._unlocked: set[int] = set()
        self._events: tuple[str, ...] = ()
        self._event_buttons: list[Any] = []
        self._warn_key: Any = None
        self._warn_buttons: list[Any] = []
        self._plot_names: tuple[str, ...] = ()
        self._plot_range: tuple[float, float] | None = None
        self._last_spec: str | None = None
        self._lock = threading.Lock()
        self._connect_lock = threading.Lock()
        self._top_fix: str | None = None
        server.gui.configure_theme(
            control_layout="fixed",
            control_width="large",
            dark_mode=False,
            show_logo=False,
            show_share_button=False,
        )
        server.gui.set_panel_label("retask operator console")
        self._drafts: dict[int, Draft] = {}
        self._access: dict[int, tuple[Any, Any]] = {}  # client id -> (token box, Unlock button)
        self._build()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ------------------------------------------------------------------ access

    def _on_connect(self, client: Any) -> None:
        """viser runs these concurrently for clients that connect together; a shared folder is entered
        by one thread at a time."""
        with self._connect_lock:
            if self.app.token_required:
                self._add_token_box(client)
            with self.task_folder:
                spec = str(self.app.loop.snapshot().get("spec") or "")
                self._drafts[client.client_id] = Draft(self, client, spec)

    def _on_disconnect(self, client: Any) -> None:
        self._unlocked.discard(client.client_id)
        self._drafts.pop(client.client_id, None)
        self._access.pop(client.client_id, None)

    def draft_of(self, client_id: Any) -> Draft | None:
        return self._drafts.get(client_id)

    def _add_token_box(self, client: Any) -> None:
        with client.gui.add_folder("Operator access", order=-100):
            client.gui.add_markdown("This console needs the operator token before it accepts changes.")
            box = client.gui.add_text("Token", "", hint="the operator token you were given")
            btn = client.gui.add_button("Unlock")
            status = client.gui.add_markdown("Locked: you can watch, not change.")
        self._access[client.client_id] = (box, btn)

        @box.on_update
        async def _(ev: Any) -> None:  # inline on viser's loop: in order with the next update
            if len(box.value) > MAX_TOKEN_CHARS:
                box.value = ""
                status.content = f"**Too long** for a token (at most {MAX_TOKEN_CHARS} characters). Still locked."

        @btn.on_click
        async def _(ev: Any) -> None:  # inline too: checks the text typed before the click, not after
            if self.app.check_token(box.value):
                self._unlocked.add(client.client_id)
                status.content = "**Unlocked** for this browser."
                box.value = ""
            else:
                status.content = "**Wrong token.** Still locked."
                log.warning("gui: wrong token from client %s", client.client_id)

    def _allowed(self, ev: Any) -> bool:
        if not self.app.token_required:
            return True
        cid = getattr(ev, "client_id", None)
        if cid in self._unlocked:
            return True
        self._notify(ev, "Locked", "Enter the operator token under 'Operator access' first.", "red")
        return False

    def can_edit_client(self, client: Any) -> bool:
        return not self.app.token_required or getattr(client, "client_id", None) in self._unlocked

    def _notify(self, ev: Any, title: str, body: str, colour: str = "blue") -> None:
        client = getattr(ev, "client", None)
        if client is None:
            return
        try:
            client.add_notification(title, body, auto_close_seconds=6.0, color=colour)
        except Exception:
            pass

    def _run(self, ev: Any, what: str, fn: Any, *args: Any) -> Any:
        """Run an op for a GUI callback: errors become a notification, never an exception in viser."""
        if not self._allowed(ev):
            return None
        try:
            return fn(*args)
        except RetaskError as e:
            self._notify(ev, f"{what} refused", e.message, "red")
        except Exception as e:
            log.exception("gui: %s failed", what)
            self._notify(ev, f"{what} failed", f"{type(e).__name__}: {e}", "red")
        return None

    # ------------------------------------------------------------------ layout

    def _build(self) -> None:
        g = self.gui
        self.banner = g.add_html(_banner("grey", "Starting…"))
        self.fix_button = g.add_button(
            "Apply suggested fix",
            color="orange",
            visible=False,
            hint="apply the fix proposed for the warning above",
        )
        self.fix_button.on_click(lambda ev: self._apply_text(ev, self._top_fix, "Suggested fix"))

        with g.add_folder("Robot"):
            self.status = g.add_markdown("")
            self.b_pause = g.add_button("Pause", icon=None)
            self.b_resume = g.add_button("Resume", color="green")
            self.b_step = g.add_button("Step 1", hint="advance one control step (only while paused)")
            self.b_reset = g.add_button("Reset", hint="back to the scenario start and spec; leaves it paused")
            self.b_stop = g.add_button("RUN-STOP", color="red", hint="stop the robot now; Resume releases it")
        self.b_pause.on_click(lambda ev: self._run(ev, "Pause", self.app.op_pause))
        self.b_resume.on_click(lambda ev: self._run(ev, "Resume", self.app.op_resume))
        self.b_step.on_click(lambda ev: self._run(ev, "Step", self.app.op_step, 1))
        self.b_reset.on_click(self._on_reset)
        self.b_stop.on_click(self._on_run_stop)

        self.events_folder = g.add_folder("Events")
        with self.events_folder:
            self.events_help = g.add_markdown("Click to send an event to the running task (true for one step).")

        self.task_folder = g.add_folder("Change the task")
        with self.task_folder:  # each browser's own draft editor is added below these (Draft)
            g.add_markdown("**Running spec**")
            self.spec_md = g.add_html(_spec_html(""))

        self.warn_folder = g.add_folder("Warnings")
        with self.warn_folder:
            self.warn_md = g.add_html(_p("No warnings."))

        self.props_folder = g.add_folder("Obligations")
        with self.props_folder:
            self.props_md = g.add_html("")
            self.plot = self._make_plot(())

        with g.add_folder("Automata and timing", expand_by_default=False):
            self.automata_md = g.add_markdown("")

        with g.add_folder("History", expand_by_default=False):
            self.history_md = g.add_markdown("No modifications yet.")

    def _make_plot(self, names: tuple[str, ...]) -> Any:
        from viser import uplot

        n = max(1, len(names))
        data = tuple(np.zeros(2) for _ in range(n + 1))
        palette = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
        series = [uplot.Series(label="t [s]")]
        for i in range(n):
            label = names[i] if i < len(names) else "no active obligation"
            series.append(uplot.Series(label=label[:40], stroke=palette[i % len(palette)], width=2))
        return self.gui.add_uplot(
            data,
            tuple(series),
            scales={"x": uplot.Scale(time=False), "y": uplot.Scale(auto=False, range=(-5.0, 30.0))},
            title="Time slack of active obligations [s] (below 0: deadline at risk)",
            aspect=2.0,
            legend=uplot.Legend(show=True),
        )

    # ------------------------------------------------------------------ callbacks

    async def _on_run_stop(self, ev: Any) -> None:
        """A coroutine, so viser runs it on its event loop, not its thread pool: clicks waiting in that pool
        (slow Applies) must not delay RUN-STOP. ``op_run_stop`` never blocks."""
        self._run(ev, "Run-stop", self.app.op_run_stop, "operator pressed RUN-STOP in the console")

    def _on_reset(self, ev: Any) -> None:
        if self._run(ev, "Reset", self.app.op_reset) is not None:
            draft = self.draft_of(getattr(ev, "client_id", None))
            if draft is not None:
                draft.show("", None)
            self._notify(ev, "Reset", "Back to the start; paused. Press Resume to run.", "blue")

    def _apply_text(self, ev: Any, text: str | None, what: str, dry_run: bool = False) -> None:
        """Validate or apply ``text`` for the browser that clicked; the result shows in its own draft."""
        if not self._allowed(ev):
            return
        draft = self.draft_of(getattr(ev, "client_id", None))
        show = draft.show if draft is not None else (lambda md, sugg: None)
        if not text or not text.strip():
            show("**Nothing to do:** type a new spec, or `& …` / `| …`, in the box above.", None)
            return
        if not dry_run and draft is not None and text == draft.infeasible_text:
            draft.infeasible_text = None  # asked once: the next Apply of the same text goes through
            show("**Validate predicted this edit infeasible.** Press Apply again to apply it anyway, or change "
                 "it first.", None)
            return
        show("_Validating…_" if dry_run else "_Applying…_", None)
        busy = draft.buttons if draft is not None else []
        for b in busy:
            b.disabled = True
        try:
            res = self.app.op_modify(text, dry_run)
        except RetaskError as e:
            show(format_error(error_dict(e), text), None)
            return
        except Exception as e:
            log.exception("gui: modify failed")
            show(f"**Internal error:** {_md_inline(f'{type(e).__name__}: {e}')}", None)
            return
        finally:
            for b in busy:
                b.disabled = False
        if draft is not None:
            infeasible = any(f.get("kind") == "infeasible" for f in res.get("feedback") or [])
            draft.infeasible_text = text if dry_run and infeasible else None
        sugg = next((f.get("suggestion") for f in res.get("feedback") or [] if f.get("suggestion")), None)
        show(format_modify(res, dry_run), sugg)
        if not dry_run:
            self._notify(ev, what, f"applied ({', '.join(res.get('kinds') or [])})", "green")
        self.update(self.app.loop.snapshot())

    def _on_event(self, ev: Any, name: str) -> None:
        if self._run(ev, f"Event {name}", self.app.op_event, name) is not None:
            self._notify(ev, "Event sent", f"{name} at t = {_num(self.app.loop.snapshot().get('t'))} s", "blue")

    # ------------------------------------------------------------------ periodic update

    def update(self, snap: dict) -> None:
        if not snap:
            return
        with self._lock:
            self._update(snap)

    def _update(self, snap: dict) -> None:
        con = snap.get("console") or {}
        mode = con.get("mode", "?")
        warnings = [w for w in snap.get("warnings") or [] if isinstance(w, dict)]
        active = [p for p in snap.get("active") or [] if isinstance(p, dict)]
        self._update_banner(snap, con, mode, warnings, active)
        self.b_pause.disabled = mode != "running"
        self.b_resume.disabled = mode == "running"
        self.b_step.disabled = mode != "paused"
        self.b_resume.label = "Release run-stop and resume" if mode == "run-stopped" else "Resume"
        rate = con.get("step_rate_hz")
        sms = snap.get("step_ms") if isinstance(snap.get("step_ms"), dict) else {}
        last_ms = sms.get("last", con.get("step_ms_last"))
        med_ms = sms.get("median", con.get("step_ms_median"))
        p99_ms = sms.get("p99", con.get("step_ms_max"))
        hz = 1 / con["dt"] if con.get("dt") else None
        self.status.content = (
            f"**t = {_num(snap.get('t'))} s** · **{mode}** · control step {_num(last_ms)} ms "
            f"(median {_num(med_ms)}, p99 {_num(p99_ms)} ms) · "
            f"{_num(rate, '{:.0f}')} of {_num(hz, '{:.0f}')} steps/s"
            + (f" · {con.get('overruns')} overruns" if con.get("overruns") else "")
            + _verdict(snap)
        )
        spec = str(snap.get("spec") or "")
        if spec != self._last_spec:
            self.spec_md.content = _spec_html(spec)
            self._last_spec = spec
        self._update_events(snap)
        self._update_warnings(warnings)
        self._update_props(snap, active)
        self._update_automata(snap, con)
        self._update_history(snap)

    def _update_banner(self, snap: dict, con: dict, mode: str, warnings: list, active: list) -> None:
        fix = None
        order = {"violation": 0, "solver": 1, "impossible": 2, "conflict": 2, "deadline": 2, "predicted-miss": 3,
                 "grasp-empty": 3, "qp-slack": 3, "what-if": 4}
        top = min(warnings, key=lambda w: order.get(w.get("kind"), 9), default=None)
        if snap.get("stopped"):
            html_ = _banner(
                "red",
                "SIMULATOR RUN-STOP — the robot is stopped",
                f"{snap.get('stopped')}. Press Reset to start again.",
            )
        elif mode == "run-stopped":
            html_ = _banner(
                "red",
                "RUN-STOP ENGAGED — the robot is stopped",
                f"{con.get('run_stop_reason') or ''}. Press 'Release run-stop and resume' to continue.",
            )
        elif snap.get("telemetry_error"):
            html_ = _banner("red", "Telemetry error", str(snap["telemetry_error"]))
        elif top is not None and top.get("kind") in ("violation", "solver"):
            html_ = _banner("red", f"{top.get('kind').upper()}: {top.get('text')}", f"since t = {_num(top.get('t'))} s")
            fix = top.get("suggestion")
        elif top is not None and top.get("kind") in ("deadline", "qp-slack", "grasp-empty", "impossible", "conflict",
                                                        "predicted-miss"):
            risk = top.get("kind") in ("deadline", "impossible", "conflict", "predicted-miss")
            html_ = _banner(
                "orange",
                f"{'AT RISK' if risk else 'WARNING'}: {top.get('text')}",
                f"raised at t = {_num(top.get('t'))} s"
                + (" — 'Apply suggested fix' below applies the proposed bound." if top.get("suggestion") else ""),
            )
            fix = top.get("suggestion")
        elif self.app.busy:
            html_ = _banner("blue", self.app.busy.capitalize())
        elif top is not None:
            html_ = _banner("yellow", f"Note: {top.get('text')}", "nothing is failing now")
            fix = top.get("suggestion")
        elif mode == "paused":
            html_ = _banner("grey", f"Paused at t = {_num(snap.get('t'))} s", "Press Resume to run.")
        elif active:
            timed = [(time_slack(p), p) for p in active if time_slack(p) is not None]
            n = f"{len(active)} active obligation{'s' * (len(active) != 1)}"
            worst = min(timed, key=lambda sp: sp[0], default=None)
            if worst is not None and worst[0] < TIGHT_SLACK_S:
                sl, p = worst
                html_ = _banner(
                    "yellow",
                    f"Tight: {p.get('text')} has {sl:.1f} s to spare",
                    f"{n}; its deadline is t = {_num(p.get('deadline'))} s",
                )
            else:
                tight = f", tightest time slack {worst[0]:.1f} s" if worst is not None else ""
                html_ = _banner("green", f"On track — {n}{tight}")
        else:
            evs = ", ".join(event_names(snap))
            html_ = _banner(
                "green",
                "Running — no active obligation",
                f"waiting for an event{(': ' + evs) if evs else ''}",
            )
        self.banner.content = html_
        self._top_fix = fix
        self.fix_button.visible = fix is not None

    def _update_events(self, snap: dict) -> None:
        events = event_names(snap)
        if events == self._events:
            return
        for b in self._event_buttons:
            b.remove()
        self._event_buttons = []
        with self.events_folder:
            for name in events:
                b = self.gui.add_button(name, color="violet", hint=f"send event '{name}' now")
                b.on_click(lambda ev, name=name: self._on_event(ev, name))
                self._event_buttons.append(b)
        self.events_help.content = (
            "Click to send an event to the running task (true for one step)."
            if events
            else "The running spec has no events."
        )
        self._events = events

    def _update_warnings(self, warnings: list) -> None:
        if not warnings:
            self.warn_md.content = _p("No warnings.")
        else:
            level = {"violation": "red", "solver": "red", "deadline": "orange", "qp-slack": "orange",
                     "grasp-empty": "orange"}
            items = [
                f"<div style='margin:3px 0'>{_tag(str(w.get('kind')), level.get(w.get('kind'), 'yellow'))} "
                f"{html.escape(str(w.get('text')))} <span style='color:#777'>(since t = {_num(w.get('t'))} s)"
                "</span></div>"
                for w in warnings
            ]
            self.warn_md.content = "<div style='font-size:0.85em'>" + "".join(items) + "</div>"
        key = tuple((w.get("kind"), w.get("prop"), w.get("suggestion")) for w in warnings if w.get("suggestion"))
        if key == self._warn_key:
            return
        for b in self._warn_buttons:
            b.remove()
        self._warn_buttons = []
        with self.warn_folder:
            for i, (kind, _prop, sugg) in enumerate(key):
                w = next(w for w in warnings if w.get("suggestion") == sugg)
                m = re.search(r"suggest (\[[^\]]*\])", str(w.get("text")))
                what = f"window {m.group(1)}" if m else f"#{i + 1}"
                b = self.gui.add_button(
                    f"Fix {kind}: {what}", color="orange", hint="applies the suggested modification"
                )
                b.on_click(lambda ev, s=sugg: self._apply_text(ev, s, "Fix"))
                self._warn_buttons.append(b)
        self._warn_key = key

    def _update_props(self, snap: dict, active: list) -> None:
        t = snap.get("t") or 0.0
        if not active:
            self.props_md.content = _p("No active obligations.")
        else:
            rows = []
            for p in active:
                sl = time_slack(p)
                rob = p.get("robustness")
                kind = p.get("kind")
                met = p.get("met_at")
                if p.get("violated"):
                    tag, spare = _tag("LATE" if kind in ("F", "U-reach") else "VIOLATED", "red"), "–"
                elif met is not None:
                    tag, spare = _tag("met", "green"), f"met at t = {_num(met)} s"
                elif sl is not None:
                    tag = (
                        _tag("LATE", "red")
                        if sl < 0
                        else (_tag("tight", "yellow") if sl < TIGHT_SLACK_S else _tag("ok", "green"))
                    )
                    spare = f"{sl:.1f} s to spare"
                elif isinstance(rob, (int, float)) and rob < 0:
                    tag, spare = _tag("not holding", "red"), "–"
                else:
                    tag, spare = _tag("holds", "green"), "–"
                dl = p.get("deadline")
                if met is None and isinstance(dl, (int, float)):
                    dl_s = f"t = {_num(dl)} s<br><span style='color:#777'>in {_num(dl - t)} s</span>"
                else:
                    dl_s = "–" if met is not None or not isinstance(dl, (int, float)) else f"t = {_num(dl)} s"
                rows.append(
                    f"<tr><td>{tag}</td><td><code>{html.escape(str(p.get('text')))}</code> "
                    f"<span style='color:#777'>({html.escape(str(kind))})</span></td><td>{dl_s}</td>"
                    f"<td>{spare}</td><td>{_num(rob, '{:.2f}')}</td></tr>"
                )
            self.props_md.content = (
                "<table data-testid='retask-obligations' style='font-size:0.8em;border-collapse:collapse;"
                "width:100%'><tr style='text-align:left'><th></th><th>obligation</th><th>deadline</th>"
                "<th>time</th><th>h(x)</th></tr>" + "".join(rows) + "</table>"
            )
        self._update_plot()

    def _update_plot(self) -> None:
        """Time slack of the (up to 4) most recent obligations that had one; gaps where it is not a time."""
        from viser import uplot

        loop = self.app.loop
        props = {n: list(dq) for n, dq in list(loop.plot_props.items())}
        ts = list(loop.plot_t)
        if len(ts) < 2:
            return
        timed = [n for n, rows in props.items() if rows and any(sl is not None for _, sl, _ in rows)]
        names = tuple(sorted(timed, key=lambda n: props[n][-1][0], reverse=True)[:MAX_PLOT_SERIES])
        labels = tuple(loop.prop_text.get(n, n) for n in names)
        if labels != self._plot_names:
            self.plot.remove()
            with self.props_folder:
                self.plot = self._make_plot(labels)
            self._plot_names = labels
            self._plot_range = None
        step = max(1, len(ts) // 300)  # at most ~300 points per series
        t_arr = np.array(ts[::step], float)
        cols = [t_arr]
        for n in names:
            m = {round(tt, 6): sl for tt, sl, _ in props[n]}
            cols.append(np.array([_nan(m.get(round(tt, 6))) for tt in t_arr], float))
        if not names:
            cols.append(np.full(len(t_arr), np.nan))
        finite = np.concatenate([c[np.isfinite(c)] for c in cols[1:]])
        lo, hi = -5.0, 30.0
        if finite.size:  # uPlot cannot auto-range series with gaps (NaN): set the range ourselves
            lo = min(-1.0, 5.0 * math.floor(float(finite.min()) / 5.0))
            hi = max(5.0, 5.0 * math.ceil(float(finite.max()) / 5.0))
        if (lo, hi) != self._plot_range:
            self.plot.scales = {"x": uplot.Scale(time=False), "y": uplot.Scale(auto=False, range=(lo, hi))}
            self._plot_range = (lo, hi)
        self.plot.data = tuple(cols)

    def _update_automata(self, snap: dict, con: dict) -> None:
        lines = []
        for i, a in enumerate(snap.get("automata") or []):
            if not isinstance(a, dict):
                continue
            comps = a.get("components") or []
            cur = " ".join(str(c.get("current")) for c in comps)
            size = " × ".join(str(c.get("states")) for c in comps)
            mark = " ← followed" if i == snap.get("followed") else ""
            lines.append(f"- Büchi {i} {_md_inline(a.get('label', ''))}: states {size}; current {cur}{mark}")
        hist = [h for h in snap.get("history") or [] if isinstance(h, dict)]
        if hist:
            ms = hist[-1].get("ms") or {}
            lines.append(f"- last modification: {_num(ms.get('total'))} ms")
        lines.append(
            f"- control loop: {con.get('steps', 0)} steps, {con.get('overruns', 0)} overruns, "
            f"{con.get('errors', 0)} errors"
        )
        self.automata_md.content = "\n".join(lines) or "–"

    def _update_history(self, snap: dict) -> None:
        hist = [h for h in snap.get("history") or [] if isinstance(h, dict)]
        if not hist:
            self.history_md.content = "No modifications yet."
            return
        rows = ["| t [s] | kinds | ms | spec |", "|---|---|---|---|"]
        for h in hist[-15:][::-1]:
            ms = h.get("ms") or {}
            text = str(h.get("text") or h.get("spec") or "")
            rows.append(
                f"| {_num(h.get('t'))} | {', '.join(h.get('kinds') or [])} | {_num(ms.get('total'))} | "
                f"{_md_inline(text[:80] + ('…' if len(text) > 80 else ''))} |"
            )
        self.history_md.content = "\n".join(rows)


class Draft:
    """One browser's own spec editor (a draft is not shared state): its text box, Validate / Apply /
    Load running spec, the result of its last action and a one-click suggestion. Built with
    ``client.gui`` inside the shared "Change the task" folder, so only that browser has it."""

    def __init__(self, gui: ConsoleGui, client: Any, spec: str):
        self.gui = gui
        self.client = client
        self.suggestion: str | None = None
        self.infeasible_text: str | None = None
        """The text Validate last predicted infeasible here: its Apply asks for confirmation once."""
        self._accepted = spec
        g = client.gui
        self.editor = g.add_text(
            SPEC_LABEL,
            spec,
            multiline=True,
            hint="a full new spec, or '& …' to add by conjunction, '| …' to add by disjunction",
        )
        self.b_validate = g.add_button("Validate", hint="dry run: shows what would change; changes nothing")
        self.b_apply = g.add_button("Apply", color="blue", hint="apply the edit to the running task")
        self.b_load = g.add_button("Load running spec", hint="copy the running spec into the editor")
        self.result = g.add_markdown("")
        self.b_suggest = g.add_button("Apply suggestion", color="orange", visible=False)
        self.buttons = [self.b_validate, self.b_apply, self.b_suggest]
        self.editor.on_update(self._on_edit)
        self.b_validate.on_click(lambda ev: gui._apply_text(ev, self.editor.value, "Validate", dry_run=True))
        self.b_apply.on_click(lambda ev: gui._apply_text(ev, self.editor.value, "Apply"))
        self.b_load.on_click(self._on_load)
        self.b_suggest.on_click(lambda ev: gui._apply_text(ev, self.suggestion, "Suggestion"))

    async def _on_edit(self, ev: Any) -> None:
        """Inline on viser's loop (in order with the next edit): a text over the spec limit is refused."""
        text = self.editor.value
        size = len(text) if len(text) > MAX_SPEC_BYTES else len(text.encode("utf-8", "surrogatepass"))
        if size <= MAX_SPEC_BYTES:
            self._accepted = text
            return
        self.editor.value = self._accepted
        limit = f"{MAX_SPEC_BYTES:,} bytes ({MAX_SPEC_BYTES // 1024} KiB, as for the API)"
        self.result.content = (
            f"**Refused:** the text is at least {size:,} bytes of UTF-8; a spec has at most {limit}. "
            "The editor keeps its previous text."
        )
        self.gui._notify(ev, "Text too large", f"{size:,} bytes; a spec has at most {limit}", "red")

    async def _on_load(self, ev: Any) -> None:
        """Instant: this browser's editor only, straight from the latest snapshot."""
        spec = str(self.gui.app.loop.snapshot().get("spec") or "")
        self._accepted = spec
        self.editor.value = spec

    def show(self, markdown: str, suggestion: str | None) -> None:
        self.result.content = markdown
        self.suggestion = suggestion
        self.b_suggest.visible = suggestion is not None
        if suggestion is not None:
            conj = suggestion.lstrip().startswith("&")
            self.b_suggest.label = "Apply suggestion (add via conjunction)" if conj else "Apply suggestion"
