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
from collections.abc import Callable
from typing import Any

import numpy as np
from viser import uplot

from console.actions import DONE, FAILED, QUEUED, REFUSED, Ack, ActionQueue
from console.loop import time_slack
from console.phases import build_lanes, lanes_html
from console.replay import SPEEDS
from console.scene import AMBER as SCENE_AMBER
from console.scene import BLUE as SCENE_BLUE
from console.scene import GREEN as SCENE_GREEN
from console.scene import GREY as SCENE_GREY
from console.scene import HIGHLIGHT as SCENE_HIGHLIGHT
from console.scene import RED as SCENE_RED
from console.timeline import (
    MARK_KINDS,
    MARK_SCALE,
    mark_scale,
    mark_series,
    spec_before,
    spec_diff,
    timeline_html,
    with_marks,
)
from console.wire import MAX_TOKEN_CHARS, SPEED_PERCENT_MAX, SPEED_PERCENT_MIN, error_dict
from core.errors import RetaskError
from core.parse import MAX_BYTES as MAX_SPEC_BYTES
from core.parse import parse
from core.printer import format_spec

log = logging.getLogger("retask.console.gui")

MAX_PLOT_SERIES = 4
TIGHT_SLACK_S = 5.0
"""Time slack (s) below which an obligation is reported as tight (yellow)."""
SPEC_LABEL = "Spec"
T_FMT = "{:.2f}"
"""Simulated time to the control step's resolution (dt = 0.05 s; see t_format for other steps)."""
SHOWN_ACKS = 4
NO_LOGS = "(no logs in the runs folder)"
REPLAY_NONE = "A replay opens beside this console, on a page of its own."
LIGHT_LABEL = "Light render mode"
LIGHT_FRAME_MS = 60
"""In light mode the page draws a frame at most every this many ms (requestAnimationFrame deferred)."""
PLOT_X_STEP_S = 5.0
"""The timeline plot's x axis ends on whole multiples of this many seconds (see plot_x_range)."""


def t_format(dt: float | None) -> str:
    """A format for t with as many decimals as the control step has (0.05 s -> 2, 0.001 s -> 3)."""
    if not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        return T_FMT
    return "{:." + str(max(1, min(4, math.ceil(-math.log10(dt) - 1e-9)))) + "f}"


def _swatch(rgb: tuple[int, int, int], text: str, thin: bool = False) -> str:
    h = "2px" if thin else "5px"
    return (
        f"<span style='display:inline-block;width:18px;height:{h};background:rgb{rgb};vertical-align:middle;"
        f"margin:0 3px 0 8px'></span>{html.escape(text)}"
    )


LEGEND_HTML = (
    "<div data-testid='retask-legend' style='font-size:0.78em;line-height:1.6'><b>Scene:</b>"
    + _swatch(SCENE_GREY, "goal ring: where h = 0 (the predicate's edge)", thin=True)
    + _swatch(SCENE_GREEN, "barrier ring (safe set h ≥ γ(t)): on time")
    + _swatch(SCENE_AMBER, "tight (< 5 s to spare)")
    + _swatch(SCENE_RED, "at risk, late or not holding")
    + _swatch(SCENE_HIGHLIGHT, "selected (click or hover a row; click a ring or an entity in the scene)")
    + _swatch(SCENE_BLUE, "robot's trail", thin=True)
    + "</div>"
)
"""What the scene's rings and colours mean (the same constants the scene draws with)."""


def _plot_series(names: tuple[str, ...]) -> tuple:
    """The timeline plot's series: t, then always MAX_PLOT_SERIES slack lines (unused ones labelled '–'),
    then one point series per timeline mark kind (console.timeline.mark_series)."""
    palette = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
    series = [uplot.Series(label="t [s]")]
    for i in range(MAX_PLOT_SERIES):
        label = names[i][:40] if i < len(names) else ("no active obligation" if i == 0 else "–")
        series.append(uplot.Series(label=label, stroke=palette[i % len(palette)], width=2))
    return (*series, *mark_series())


def _plot_scales(lo: float, hi: float, x0: float = 0.0, x1: float = PLOT_X_STEP_S) -> dict:
    """The plot's scales: x over [x0, x1] s set here (why: viser's zoom-keeping rescale of an auto x axis
    fell behind the data, leaving t = 0..6 s drawn on a 0..100 axis), y over [lo, hi] s, the marks' lanes."""
    return {"x": uplot.Scale(time=False, auto=False, range=(x0, x1)), "y": uplot.Scale(auto=False, range=(lo, hi)),
            MARK_SCALE: mark_scale()}


def plot_x_range(t0: float, t1: float) -> tuple[float, float]:
    """The x axis for data over [t0, t1]: whole PLOT_X_STEP_S steps around it (the plot is rebuilt when
    this changes, so it changes every few seconds, not at every update)."""
    q = PLOT_X_STEP_S
    x0 = q * math.floor(t0 / q)
    return x0, max(x0 + q, q * math.ceil(t1 / q))


def _at_times(rows: list, t: np.ndarray) -> np.ndarray:
    """A series' (t, slack, …) rows at the plot's times t: its slack where it has a row at that time (to
    1e-6 s), NaN elsewhere. Vectorised (why: a dict of Python rounds of numpy floats took ~10 ms a GUI
    update)."""
    rt = np.round(np.fromiter((r[0] for r in rows), float, len(rows)), 6)
    rv = np.fromiter((_nan(r[1]) for r in rows), float, len(rows))
    order = np.argsort(rt, kind="stable")
    rt, rv = rt[order], rv[order]
    want = np.round(t, 6)
    i = np.clip(np.searchsorted(rt, want, side="right") - 1, 0, len(rt) - 1)  # the last row at that time
    return np.where(rt[i] == want, rv[i], np.nan)


def _mode_text(r: dict) -> str:
    return f"{r.get('mode')} at t = {_num(r.get('t'), T_FMT)} s"


def _step_text(r: dict) -> str:
    return f"now t = {_num(r.get('t'), T_FMT)} s"


_ACK_COLOURS = {QUEUED: "#616161", DONE: "#2e7d32", REFUSED: "#c62828", FAILED: "#c62828"}


def _acks_html(acks: list[Ack]) -> str:
    """The last few clicks with what became of each (newest first): nothing an operator does goes unanswered."""
    rows = [
        f"<div data-testid='retask-ack' data-status='{a.status}' data-seq='{a.seq}' style='margin:1px 0'>"
        f"<span style='color:{_ACK_COLOURS.get(a.status, '#616161')};font-weight:bold'>#{a.seq} "
        f"{html.escape(a.label)}: {html.escape(a.status)}</span>"
        + (f" — {html.escape(a.detail)}" if a.detail else "")
        + "</div>"
        for a in acks
    ]
    body = "".join(rows) or "<div style='color:#777'>Your clicks and what became of them show here.</div>"
    return f"<div data-testid='retask-acks' style='font-size:0.8em;font-family:sans-serif;padding:0 4px'>{body}</div>"


def _replay_link_html(path: str, port: int) -> str:
    """A link to the replay console (same host name as this page, the replay's port; a new tab)."""
    js = f"this.href=location.protocol+'//'+location.hostname+':{int(port)}/'"
    return (
        "<div data-testid='retask-replay-link' style='font-size:0.85em'>Replaying "
        f"<code>{html.escape(path)}</code> on its own page: "
        f"<a href='http://127.0.0.1:{int(port)}/' target='_blank' rel='noopener' onclick=\"{js}\">open the replay "
        f"(port {int(port)})</a>. Nothing there reaches this robot.</div>"
    )


def _pin_html(stop_uuid: str) -> str:
    """CSS that pins the RUN-STOP button on screen (over the scene's bottom-left corner, outside the
    scrolling panel; viser's notifications take the top-left) and a key binding: Esc anywhere, Space outside
    text boxes. viser renders this HTML with innerHTML, so the binding is installed by an image's onerror
    handler (a ``<script>`` would not run)."""
    sel = f"button[id='{stop_uuid}']"
    css = (
        f"<style>div:has(> {sel}){{position:fixed;bottom:16px;left:16px;z-index:1000;width:230px;"
        "padding:0!important;margin:0!important}"
        f"{sel}{{--button-height:52px;height:52px;font-size:18px;box-shadow:0 2px 8px rgba(0,0,0,.35)}}</style>"
    )
    js = (
        "if(!window.__retaskStopKey){window.__retaskStopKey=1;"
        "var typing=function(t){var n=(t&&t.tagName)||'';return n=='INPUT'||n=='TEXTAREA'||(t&&t.isContentEditable);};"
        "document.addEventListener('keydown',function(e){"
        "if(e.key=='Escape'||(e.key==' '&&!typing(e.target))){e.preventDefault();"
        f"var b=document.getElementById('{stop_uuid}');if(b&&!e.repeat){{b.click();}}}}}},true);"
        "document.addEventListener('keyup',function(e){if(e.key==' '&&!typing(e.target)){e.preventDefault();}},true);"
        # light render mode: tick this browser's box when WebGL is software (unless ?render=full), and
        # while it is ticked draw at most one frame every LIGHT_FRAME_MS
        "var raf0=window.requestAnimationFrame.bind(window);"
        "window.requestAnimationFrame=function(cb){if(window.__retaskLight){"
        f"return setTimeout(function(){{raf0(cb);}},{LIGHT_FRAME_MS});}}return raf0(cb);}};"
        "var soft=false;try{var gl=document.createElement('canvas').getContext('webgl');"
        "var ext=gl&&gl.getExtension('WEBGL_debug_renderer_info');"
        "var r=ext?gl.getParameter(ext.UNMASKED_RENDERER_WEBGL):'';window.__retaskRenderer=r;"
        "soft=/SwiftShader|llvmpipe|softpipe|software/i.test(r);}catch(e){}"
        "var auto=soft&&!/render=full/.test(location.search);var done=false;"
        "setInterval(function(){var f=Array.from(document.querySelectorAll('div.mantine-Flex-root')).find("
        f"function(d){{var l=d.querySelector('label');return l&&l.textContent.trim()=='{LIGHT_LABEL}';}});"
        "var b=f&&f.querySelector('input[type=checkbox]');if(!b){return;}"
        "if(auto&&!done){done=true;if(!b.checked){b.click();}}window.__retaskLight=b.checked;},300);}"
    )
    return css + f"<img alt='' src='data:,' style='display:none' onerror=\"{js}\">"


PICK_LABEL = "retask-link"
"""The hidden text box through which the page tells the console which obligation row is hovered or clicked."""
MAX_PICK_CHARS = 200


def _link_html(pick_uuid: str) -> str:
    """Rows and phase nodes linked to the scene (issue 14 §1). viser's GUI runs on the server: HTML in the
    panel sends nothing back and its elements have no hover callback. So this page script (installed like
    the RUN-STOP key, by an image's onerror handler) writes "hover:NAME" / "click:NAME" into one hidden viser
    text box when the pointer enters or clicks an element carrying ``data-retask-ob``; the box's on_update
    on the server highlights that obligation's ring and entity. It also scrolls the selected row into view
    when a click in the scene selected it (the table's ``data-select-seq`` changes)."""
    box = f"label[for='{pick_uuid}']"
    css = (
        f"<style>div:has(> .mantine-Flex-root {box}){{display:none!important}}"
        "[data-retask-ob]{cursor:pointer}[data-retask-ob]:hover{background:#f6e3f6}</style>"
    )
    js = (
        "if(!window.__retaskLinks){window.__retaskLinks=1;var n=0,hov='';"
        f"var send=function(v){{var l=document.querySelector('label[for=\\'{pick_uuid}\\']');"
        "var i=l&&l.closest('.mantine-Flex-root').querySelector('input');if(!i){return;}"
        "Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,'value').set.call(i,v+'#'+(++n));"
        "i.dispatchEvent(new Event('input',{bubbles:true}));};"
        "var ob=function(t){var e=t&&t.closest&&t.closest('[data-retask-ob]');return e?e.dataset.retaskOb:'';};"
        "document.addEventListener('click',function(e){var o=ob(e.target);if(o){send('click:'+o);}},true);"
        "document.addEventListener('mouseover',function(e){var o=ob(e.target);"
        "if(o!=hov){hov=o;send('hover:'+o);}},true);"
        "var seen=function(sel,key,f){var t=document.querySelector(sel);var s=t?t.dataset[key]:'';"
        "if(s&&s!=(window['__rs'+sel]||'')){window['__rs'+sel]=s;f(t);}};"
        "setInterval(function(){seen('[data-testid=retask-obligations]','selectSeq',function(t){"
        "var r=t.querySelector('tr[data-selected=true]');if(r){r.scrollIntoView({block:'nearest'});}});"
        "seen('[data-testid=retask-result-end]','seq',function(t){t.scrollIntoView({block:'nearest'});});},300);}"
    )
    return css + f"<img alt='' src='data:,' style='display:none' onerror=\"{js}\">"


def _md_code(text: str) -> str:
    """Fenced code block that cannot be broken out of by the text itself."""
    return "```\n" + str(text).replace("`", "\u02cb") + "\n```"


def _md_inline(text: str, table: bool = False) -> str:
    """Inline code. In a table cell ``|`` is escaped the GFM way (``\\|``, shown as ``|``), never swapped
    for a look-alike character an operator might copy back into a spec."""
    t = str(text).replace("`", "\u02cb").replace("\n", " ")
    if table:
        t = t.replace("|", "\\|")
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


def mods_lines(mods: dict | None) -> list[str]:
    """findMods' additions (with their operator) and π changes (predicate / bound), one list item each."""
    mods = mods if isinstance(mods, dict) else {}
    out = []
    for a in mods.get("additions") or []:
        op = {"&": "conjunction (&)", "|": "disjunction (|)"}.get(a.get("op"), a.get("op"))
        out.append(f"- adds by {op}: {_md_inline(a.get('spec'))}")
    for c in mods.get("changes") or []:
        out.append(
            f"- changes {'/'.join(c.get('kinds') or [])}: {_md_inline(c.get('old'))} → {_md_inline(c.get('new'))}"
        )
    return out


def format_modify(res: dict, dry_run: bool, t_fmt: str = T_FMT) -> str:
    """What findMods found (dry run) or what was applied, with feedback and cost."""
    kinds = ", ".join(res.get("kinds") or []) or "none"
    infeasible = any(f.get("kind") == "infeasible" for f in res.get("feedback") or [])
    head = "**Applied**"
    if dry_run:
        head = ("**Valid but predicted infeasible — nothing changed yet** (Apply asks to confirm). Apply would make"
                if infeasible else "**Valid — nothing changed yet.** Apply would make")
    t = _num(res.get("t"), t_fmt)
    out = [f"{head}: {kinds} modification (at t = {t} s).", *mods_lines(res.get("mods"))]
    for f in res.get("feedback") or []:
        out.append(f"- **{html.escape(str(f.get('kind')))}:** {html.escape(str(f.get('text')))}")
    ms = res.get("ms") or {}
    if ms:
        parts = " · ".join(f"{k} {_num(v, '{:.1f}')} ms" for k, v in ms.items() if k != "total")
        total = _num(ms.get("total"), "{:.1f}")
        # a paragraph of its own: on the next line it would run on as part of the last list item
        out.append(f"\n{'Estimated cost' if dry_run else 'Cost'}: **{total} ms** ({parts})")
    return "\n".join(out)


NOTE_CHARS = 300
"""A result notification's body is cut here (the full result is under the editor)."""


def error_note(err: dict) -> str:
    """A located error in one line, for a notification: "line 2, column 7: expected ')'"."""
    where = f"line {err['line']}" if err.get("line") is not None else ""
    if where and err.get("column") is not None:
        where += f", column {err['column']}"
    text = (f"{where}: " if where else "") + str(err.get("message", "error"))
    return text[:NOTE_CHARS] + " — the running task is unchanged."


def result_note(res: dict, what: str, dry_run: bool) -> tuple[str, str, str]:
    """(title, body, colour) of the notification that repeats Validate's or Apply's result where the operator
    is looking (the full result stays under the editor)."""
    kinds = ", ".join(res.get("kinds") or []) or "no change"
    fb = {f.get("kind"): str(f.get("text")) for f in res.get("feedback") or []}
    infeasible = "infeasible" in fb
    title = f"{what}: {'valid — nothing changed yet' if dry_run else 'applied'} ({kinds})"
    body = fb.get("infeasible") or fb.get("language") or fb.get("feasible") or f"{kinds} modification"
    body = body if len(body) <= NOTE_CHARS else body[: NOTE_CHARS - 1] + "…"
    return title, body, "orange" if infeasible else ("blue" if dry_run else "green")


def _pending(active: list) -> list:
    """Reach obligations (F, the reach side of U) not met yet: while there are none the task is complete."""
    return [p for p in active if p.get("kind") in ("F", "U-reach") and p.get("met_at") is None]


def obligation_tag(p: dict, t: float) -> tuple[str, str]:
    """(label, colour) of one obligation: LATE only once its deadline has passed; a predicted miss (negative
    time slack before the deadline) is AT RISK."""
    kind, dl, sl = p.get("kind"), p.get("deadline"), time_slack(p)
    reach = kind in ("F", "U-reach")
    passed = isinstance(dl, (int, float)) and t > dl
    if p.get("violated"):
        return ("LATE", "red") if reach and (passed or dl is None) else ("VIOLATED", "red")
    if p.get("met_at") is not None:
        return "met", "green"
    if sl is not None:
        if passed:
            return "LATE", "red"
        if sl < 0:
            return "AT RISK", "orange"
        return ("tight", "yellow") if sl < TIGHT_SLACK_S else ("ok", "green")
    rob = p.get("robustness")
    if isinstance(rob, (int, float)) and rob < 0:
        return "not holding", "red"
    return "holds", "green"


def event_names(snap: dict) -> tuple[str, ...]:
    """Events of the running spec (and the scenario): telemetry gives ``{"declared": [...], ...}``."""
    ev = snap.get("events")
    if isinstance(ev, dict):
        ev = ev.get("declared")
    return tuple(str(e) for e in ev or [])



WARNING_RANK = {"violation": 0, "solver": 1, "impossible": 2, "conflict": 2, "deadline": 2, "predicted-miss": 3,
                "grasp-empty": 3, "qp-slack": 3, "what-if": 4}
"""Which warning the banner shows when there are several (lowest first; unknown kinds last)."""
_FAILING = ("violation", "solver")
_AT_RISK = ("deadline", "impossible", "conflict", "predicted-miss")
_WARNING = (*_AT_RISK, "qp-slack", "grasp-empty")


OPEN_ACCESS_HTML = (
    "<div data-testid='retask-open-access' style='font-size:0.8em;margin-top:2px'><b>OPEN ACCESS</b> "
    "(--no-token): anyone who can reach this page or the API may change the task</div>"
)
"""The banner's last line when the console was started with ``--no-token`` (issue 19 §4)."""


def banner_html(snap: dict, con: dict, mode: str, warnings: list, active: list,
                busy: str | None = None) -> tuple[str, str | None]:
    """The banner (the single most important thing, most urgent first: a stop, a failure, a risk, what the
    console is doing, a note, paused, progress) with the RUN-STOP state under it, and the spec that
    'Apply suggested fix' applies (None: no such button)."""
    top = min(warnings, key=lambda w: WARNING_RANK.get(w.get("kind"), 9), default=None)
    t_fmt = t_format(con.get("dt"))  # every t to the control step's resolution
    fix = None
    if snap.get("stopped"):
        html_ = _banner("red", "SIMULATOR RUN-STOP — the robot is stopped",
                        f"{snap.get('stopped')}. Press Reset to start again.")
    elif mode == "run-stopped":
        html_ = _banner("red", "RUN-STOP ENGAGED — the robot is stopped",
                        f"{con.get('run_stop_reason') or ''}. Press 'Release run-stop and resume' to continue.")
    elif snap.get("telemetry_error"):
        html_ = _banner("red", "Telemetry error", str(snap["telemetry_error"]))
    elif top is not None and top.get("kind") in (*_FAILING, *_WARNING):
        html_, fix = _warning_banner(top, t_fmt), top.get("suggestion")
    elif busy:
        html_ = _banner("blue", busy.capitalize())
    elif top is not None:
        html_, fix = _banner("yellow", f"Note: {top.get('text')}", "nothing is failing now"), top.get("suggestion")
    elif mode == "paused":
        done = "Task complete — p" if active and not _pending(active) else "P"  # the news first
        html_ = _banner("grey", f"{done}aused at t = {_num(snap.get('t'), t_fmt)} s", "Press Resume to run.")
    else:
        html_ = _progress_banner(snap, active)
    stop = "ENGAGED — Resume releases it" if mode == "run-stopped" else "off — Esc or Space stops the robot"
    foot = (
        "<div data-testid='retask-runstop-state' style='font-size:0.8em;margin-top:4px'>"
        f"RUN-STOP: <b>{stop}</b></div>"
    )
    return html_[: -len("</div>")] + foot + "</div>", fix  # the footer inside the banner's own box


def _warning_banner(top: dict, t_fmt: str = T_FMT) -> str:
    """Red for a violation or a solver failure; orange for a predicted miss or a warning."""
    if top.get("kind") in _FAILING:
        since = f"since t = {_num(top.get('t'), t_fmt)} s"
        return _banner("red", f"{top.get('kind').upper()}: {top.get('text')}", since)
    return _banner(
        "orange",
        f"{'AT RISK' if top.get('kind') in _AT_RISK else 'WARNING'}: {top.get('text')}",
        f"raised at t = {_num(top.get('t'), t_fmt)} s"
        + (" — 'Apply suggested fix' below applies the proposed bound." if top.get("suggestion") else ""),
    )


def _progress_banner(snap: dict, active: list) -> str:
    """Nothing wrong: the task is complete, on track (with its tightest time slack), or waiting."""
    evs = ", ".join(event_names(snap))
    if active and not _pending(active):
        held = [p for p in active if p.get("kind") not in ("F", "U-reach")]
        return _banner(
            "green",
            "Task complete",
            "every deadline met"
            + (f"; {len(held)} condition{'s' * (len(held) != 1)} still holding" if held else "")
            + (f"; an event ({evs}) starts the next task" if evs else ""),
        )
    if not active:
        return _banner("green", "Running — no active obligation", f"waiting for an event{(': ' + evs) if evs else ''}")
    timed = [(time_slack(p), p) for p in active if time_slack(p) is not None]
    n = f"{len(active)} active obligation{'s' * (len(active) != 1)}"
    worst = min(timed, key=lambda sp: sp[0], default=None)
    if worst is not None and worst[0] < 0:
        sl, p = worst
        return _banner("orange", f"AT RISK: {p.get('text')} is predicted to miss its deadline by {-sl:.1f} s",
                       f"{n}; its deadline is t = {_num(p.get('deadline'))} s")
    if worst is not None and worst[0] < TIGHT_SLACK_S:
        sl, p = worst
        return _banner("yellow", f"Tight: {p.get('text')} has {sl:.1f} s to spare",
                       f"{n}; its deadline is t = {_num(p.get('deadline'))} s")
    tight = f", tightest time slack {worst[0]:.1f} s" if worst is not None else ""
    return _banner("green", f"On track — {n}{tight}")


def _verdict(snap: dict) -> str:
    """The task's word and the world's next to each other: "so far satisfied · world: holding obj1"."""
    sat = snap.get("satisfied_so_far")
    out = snap.get("outcome") if isinstance(snap.get("outcome"), dict) else {}
    word = "" if sat is None else (" · task: so far satisfied" if sat else " · task: **NOT satisfied**")
    world = f" · world: {html.escape(str(out['text']))}" if out.get("text") else ""
    return word + world

def oversize(text: str) -> int | None:
    """The UTF-8 size of a GUI text over the spec limit (the API's ``core.parse.MAX_BYTES``), else None.
    A text with more characters than the limit is over it without encoding it."""
    size = len(text) if len(text) > MAX_SPEC_BYTES else len(text.encode("utf-8", "surrogatepass"))
    return size if size > MAX_SPEC_BYTES else None


def oversize_message(size: int) -> str:
    limit = f"{MAX_SPEC_BYTES:,} bytes ({MAX_SPEC_BYTES // 1024} KiB, as for the API)"
    return f"the text is at least {size:,} bytes of UTF-8; a spec has at most {limit}"


def notify(ev: Any, title: str, body: str, colour: str = "blue") -> None:
    """A notification to the browser behind a GUI event (none for events without a client)."""
    client = getattr(ev, "client", None)
    if client is None:
        return
    try:
        client.add_notification(title, body, auto_close_seconds=6.0, color=colour)
    except Exception:
        pass


class OperatorAccess:
    """Per-browser rights on a viser page (the single-robot console and the fleet page share it): with a
    token, each browser gets an "Operator access" box and must unlock itself before any of its inputs
    change anything; without one every browser may act. Callbacks ask ``allowed(ev)`` first."""

    def __init__(self, required: bool, check_token: Callable[[Any], bool]):
        self.required = bool(required)
        self.check_token = check_token
        self.unlocked: set[int] = set()
        self.boxes: dict[int, tuple[Any, Any]] = {}  # client id -> (token box, Unlock button)

    def on_connect(self, client: Any) -> None:
        if self.required:
            self._add_token_box(client)

    def on_disconnect(self, client: Any) -> None:
        self.unlocked.discard(client.client_id)
        self.boxes.pop(client.client_id, None)

    def _add_token_box(self, client: Any) -> None:
        with client.gui.add_folder("Operator access", order=-100):
            client.gui.add_markdown("This console needs the operator token before it accepts changes.")
            box = client.gui.add_text("Token", "", hint="the operator token you were given")
            btn = client.gui.add_button("Unlock")
            status = client.gui.add_markdown("Locked: you can watch, not change.")
        self.boxes[client.client_id] = (box, btn)

        @box.on_update
        async def _(ev: Any) -> None:  # inline on viser's loop: in order with the next update
            if len(box.value) > MAX_TOKEN_CHARS:
                box.value = ""
                status.content = f"**Too long** for a token (at most {MAX_TOKEN_CHARS} characters). Still locked."

        @btn.on_click
        async def _(ev: Any) -> None:  # inline too: checks the text typed before the click, not after
            if self.check_token(box.value):
                self.unlocked.add(client.client_id)
                status.content = "**Unlocked** for this browser."
                box.value = ""
            else:
                status.content = "**Wrong token.** Still locked."
                log.warning("gui: wrong token from client %s", client.client_id)

    def can_edit_client(self, client: Any) -> bool:
        return not self.required or getattr(client, "client_id", None) in self.unlocked

    def allowed(self, ev: Any) -> bool:
        """May the browser behind ``ev`` act? If not, it is told so (a notification) and nothing runs."""
        if not self.required or getattr(ev, "client_id", None) in self.unlocked:
            return True
        notify(ev, "Locked", "Enter the operator token under 'Operator access' first.", "red")
        return False


class ConsoleGui:
    def __init__(self, server: Any, app: Any):
        self.server = server
        self.app = app
        self.gui = server.gui
        self.access = OperatorAccess(app.token_required, app.check_token)
        self._unlocked = self.access.unlocked  # the same objects, for status and tests
        self._access = self.access.boxes
        self._events: tuple[str, ...] = ()
        self._event_buttons: list[Any] = []
        self._warn_key: Any = None
        self._warn_buttons: list[Any] = []
        self._plot_names: tuple[str, ...] = ()
        self._plot_range: tuple[float, ...] | None = None
        self._last_spec: str | None = None
        self._lock = threading.Lock()
        self._connect_lock = threading.Lock()
        self._top_fix: str | None = None
        self.t_fmt = T_FMT
        self._acks_lock = threading.Lock()
        self.actions = ActionQueue(on_change=self._show_acks)
        server.gui.configure_theme(
            control_width="large",
            dark_mode=False,
            show_logo=False,
            show_share_button=False,
        )
        server.gui.main_panel.dock_right()  # Why: viser 1.1's replacement for control_layout="fixed"
        server.gui.set_panel_label("retask operator console")
        self._drafts: dict[int, Draft] = {}
        self._log_paths: dict[int, Any] = {}  # client id -> its own "or a path" box (replay dialog)
        self._build()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._light_clients: set[int] = set()
        server.on_client_connect(self._add_render_mode)
        server.on_client_disconnect(self._drop_render_mode)

    # ------------------------------------------------------------------ access

    def _on_connect(self, client: Any) -> None:
        """viser runs these concurrently for clients that connect together; a shared folder is entered
        by one thread at a time."""
        with self._connect_lock:
            self.access.on_connect(client)
            with self.task_folder:
                spec = str(self.app.loop.snapshot().get("spec") or "")
                self._drafts[client.client_id] = Draft(self, client, spec)
            with self.timeline_folder:
                self._pickers[client.client_id] = ModPicker(self, client, self._mod_opts)
            if self.open_log_md is not None:
                self._add_log_path(client)

    def _on_disconnect(self, client: Any) -> None:
        self.access.on_disconnect(client)
        self._drafts.pop(client.client_id, None)
        self._pickers.pop(client.client_id, None)
        self._log_paths.pop(client.client_id, None)

    def draft_of(self, client_id: Any) -> Draft | None:
        return self._drafts.get(client_id)

    def _allowed(self, ev: Any) -> bool:
        return self.access.allowed(ev)

    def can_edit_client(self, client: Any) -> bool:
        return self.access.can_edit_client(client)

    def _notify(self, ev: Any, title: str, body: str, colour: str = "blue") -> None:
        notify(ev, title, body, colour)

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
        """The panel, top to bottom (see the module docstring)."""
        self._build_top()
        self.replay_md = None
        if self.app.replay is not None:
            self._build_replay()
        self._build_robot()
        self._build_task()
        self._build_timeline()

    def _build_top(self) -> None:
        """The banner, RUN-STOP, the click acknowledgements and the suggested fix."""
        g = self.gui
        self.banner = g.add_html(_banner("grey", "Starting…"))
        # pinned: fixed on screen over the scene's bottom-left corner, never scrolled away (see _pin_html)
        self.b_stop = g.add_button(
            "RUN-STOP  (Esc)", color="red", hint="stop the robot now (keys: Esc, or Space outside text boxes)"
        )
        self.b_stop.on_click(self._on_run_stop)
        self.pin_html = g.add_html(_pin_html(self.b_stop._impl.uuid))
        self.acks_html = g.add_html(_acks_html([]))
        # top level, so it is mounted whichever folders are collapsed; hidden by _link_html's CSS
        self.pick_box = g.add_text(PICK_LABEL, "", hint="set by the page: the obligation row hovered or clicked")
        self.pick_box.on_update(self._on_pick_box)
        self.link_html = g.add_html(_link_html(self.pick_box._impl.uuid))
        self.fix_button = g.add_button(
            "Apply suggested fix",
            color="orange",
            visible=False,
            hint="apply the fix proposed for the warning above",
        )
        self.fix_button.on_click(self._queued("Suggested fix", lambda ev: self._apply_text(ev, self._top_fix, "Fix")))

    def _build_robot(self) -> None:
        """Pause / Resume / Step / Reset, the speed limit, the entities and the event buttons."""
        g = self.gui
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
        self.b_pause.on_click(self._on_pause)
        self.b_resume.on_click(self._queued("Resume", lambda ev: _mode_text(self.app.op_resume())))
        self.b_step.on_click(self._queued("Step 1", lambda ev: _step_text(self.app.op_step(1))))
        self.b_reset.on_click(self._on_reset_click)
        self.speed.on_update(self._on_speed)

        self.entities_folder = g.add_folder("Entities")
        self._entity_inputs: dict[str, Any] = {}
        self._entity_sent: dict[str, tuple[float, float]] = {}

        self.events_folder = g.add_folder("Events")
        with self.events_folder:
            self.events_help = g.add_markdown("Click to send an event to the running task (true for one step).")

    def _build_task(self) -> None:
        """Phases, the running spec (each browser's draft editor goes below it), warnings and obligations."""
        g = self.gui
        with g.add_folder("Phases"):
            self.phases_html = g.add_html("")
            self.highlight = g.add_dropdown(
                "Highlight", ("none",), initial_value="none",
                hint="show this obligation's ring and entity in the scene (or click its row, or click it there)",
            )
        self.highlight.on_update(self._on_highlight)
        self._phase_spec: tuple[str, Any] | None = None
        self._followed: int | None = None
        self._switched_at: float | None = None
        self._highlight_opts: tuple[str, ...] = ("none",)
        self._highlight_names: dict[str, str] = {}
        self._label_of: dict[str, str] = {}  # proposition name -> its Highlight option
        self.selected: str | None = None
        """The proposition selected (a row clicked, the dropdown, or its ring or entity clicked in the scene)."""
        self.hovered: str | None = None
        self._select_seq = 0  # bumped by a scene click: the page scrolls the selected row into view
        scene = getattr(self.app, "scene", None)
        if scene is not None:
            scene.on_pick = self._on_scene_pick

        self.task_folder = g.add_folder("Change the task")
        with self.task_folder:  # each browser's own draft editor is added below these (Draft)
            g.add_markdown("**Running spec**")
            self.spec_md = g.add_html(_spec_html(""))

        self.warn_folder = g.add_folder("Warnings")
        with self.warn_folder:
            self.warn_md = g.add_html(_p("No warnings."))

        self.props_folder = g.add_folder("Obligations")
        with self.props_folder:
            self.legend = g.add_html(LEGEND_HTML)
            self.props_md = g.add_html("")

    def _build_timeline(self) -> None:
        """The timeline plot with its marks (each browser's modification picker goes below it: ModPicker),
        Open log (a live console), automata and timing, the history."""
        g = self.gui
        self.timeline_folder = g.add_folder("Timeline")
        with self.timeline_folder:
            self.plot = self._make_plot(())
            self.timeline_html = g.add_html("")
        self._timeline_shown = ""
        self._mod_opts: tuple[str, ...] = ("none",)
        self._pickers: dict[int, ModPicker] = {}
        self.open_log_md = None
        if self.app.replay is None:
            self._build_open_log()
        self._warn_seen: set[tuple] = set()
        self._phase_seen: dict[tuple, str] = {}

        with g.add_folder("Automata and timing", expand_by_default=False):
            self.automata_md = g.add_markdown("")

        with g.add_folder("History", expand_by_default=False):
            self.history_md = g.add_markdown("No modifications yet.")

    def _build_replay(self) -> None:
        """Replay (issue 14 §3): where the log is, Play / Pause (the Robot folder's Resume / Pause), a time
        slider, the playback speed and Open log (another log of the same scenario)."""
        g, src = self.gui, self.app.replay
        with g.add_folder("Replay"):
            self.replay_md = g.add_html("")
            self.replay_t = g.add_slider(
                "Replay t [s]", min=src.t_start, max=max(src.t_end, src.t_start + src.dt), step=src.dt,
                initial_value=src.t_start, hint="drag (or arrow keys) to show the logged run at this time",
            )
            self.replay_speed = g.add_dropdown(
                "Replay speed", tuple(f"{x:g}x" for x in SPEEDS), initial_value="1x", hint="x real time"
            )
            self.replay_path = g.add_text("Log file", src.path, hint="an MCAP run log of the same scenario")
            self.b_open_log = g.add_button("Open log", hint="replay this log instead")
        self._replay_shown: float | None = None
        self.replay_t.on_update(self._on_replay_t)
        self.replay_speed.on_update(self._on_replay_speed)
        self.b_open_log.on_click(self._queued("Open log", lambda ev: self._open_log(self.replay_path.value)))

    async def _on_replay_t(self, ev: Any) -> None:
        if ev.client is None:  # our own update from the playback, not a browser's drag
            return
        self._submit(ev, f"Seek t = {float(self.replay_t.value):.2f} s",
                     lambda: f"showing t = {self.app.op_seek(float(self.replay_t.value))['t']:.2f} s")

    async def _on_replay_speed(self, ev: Any) -> None:
        if ev.client is None:
            return
        x = float(str(self.replay_speed.value).rstrip("x"))
        self._submit(ev, f"Replay speed {x:g}x", lambda: f"{self.app.op_replay_speed(x)['speed']:g}x real time")

    def _open_log(self, path: str) -> str:
        r = self.app.op_open_log(path)
        self.replay_t.min, self.replay_t.max = r["t_start"], max(r["t_end"], r["t_start"] + self.app.replay.dt)
        return f"replaying {r['path']}"

    def _update_replay(self, snap: dict) -> None:
        r = snap.get("replay") or {}
        if self.replay_md is None or not r:
            return
        t = float(r.get("t") or 0.0)
        self.replay_md.content = (
            f"<div data-testid='retask-replay' style='font-size:0.85em'><b>Replay</b> of "
            f"{html.escape(str(r.get('path')))}: nothing is sent to a robot.<br>"
            f"<span data-testid='retask-replay-t'>t = {float(snap.get('t') or 0.0):.2f} s</span> of "
            f"{float(r.get('t_start') or 0):.2f}–{float(r.get('t_end') or 0):.2f} s · "
            f"{'playing' if r.get('playing') else 'paused'} at {float(r.get('speed') or 1):g}x"
            + (f" · this log holds {r['runs']} runs (after Resets); run {r.get('run', 1)} is shown (the first "
               "with steps)" if r.get("runs", 1) > 1
               else "") + "</div>"
        )
        if self._replay_shown is None or abs(t - self._replay_shown) > 1e-9:
            self._replay_shown = t
            self.replay_t.value = min(max(t, self.replay_t.min), self.replay_t.max)
        # a replay changes nothing: every control that would is off (the ops refuse them too)
        for b in (self.b_reset, self.speed, self.fix_button, *self._event_buttons):
            b.disabled = True
        for d in (*self._drafts.values(), *self._pickers.values()):
            for b in d.buttons:
                b.disabled = True

    def _make_plot(self, names: tuple[str, ...]) -> Any:
        data = (np.array([0.0, 1.0]), *(np.full(2, np.nan) for _ in range(MAX_PLOT_SERIES + len(MARK_KINDS))))
        return self.gui.add_uplot(
            data,
            _plot_series(names),
            scales=_plot_scales(-5.0, 30.0),
            title="Time slack of active obligations [s] (below 0: at risk); the timeline's marks on top",
            aspect=2.0,
            legend=uplot.Legend(show=True),
        )

    # ------------------------------------------------------------------ callbacks

    def _queued(self, label: str, fn: Any) -> Any:
        """A viser callback that queues ``fn(ev)`` (its return value is the acknowledgement's text).

        A coroutine, so viser runs it on its event loop in message order: the queue order is the click
        order. A locked browser's click is refused at the door (and acknowledged as such)."""

        async def cb(ev: Any) -> None:
            self._submit(ev, label, lambda: fn(ev))

        return cb

    def _submit(self, ev: Any, label: str, fn: Any) -> None:
        cid = getattr(ev, "client_id", None)
        if not self._allowed(ev):
            self.actions.record(label, REFUSED, "locked: enter the operator token first", cid)
            return
        self.actions.submit(label, lambda: self.app.acting(f"browser {cid}", fn), cid)

    async def _on_run_stop(self, ev: Any) -> None:
        """Never queued: a coroutine, so viser runs it on its event loop, not its thread pool (clicks waiting
        there must not delay RUN-STOP); ``op_run_stop`` never blocks. The banner follows at the next GUI
        update; the acknowledgement now."""
        r = self._run(ev, "Run-stop", self.app.op_run_stop, "operator pressed RUN-STOP in the console")
        if r is not None:
            self.actions.record(
                "RUN-STOP", DONE, f"engaged at t = {_num(r.get('t'), T_FMT)} s", getattr(ev, "client_id", None)
            )

    def _on_pause(self, ev: Any) -> None:
        """Not queued either: pausing must not wait behind a Validate (thread pool, as on main: it may wait
        one control period for a step in progress, which viser's event loop must not)."""
        r = self._run(ev, "Pause", self.app.op_pause)
        if r is not None:
            self.actions.record("Pause", DONE, _mode_text(r), getattr(ev, "client_id", None))

    async def _on_reset_click(self, ev: Any) -> None:
        """Reset asks first, in a dialog shown only to the browser that clicked."""
        client = getattr(ev, "client", None)
        if client is None or not self._allowed(ev):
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
            self._submit(e, "Reset", lambda: self._do_reset(e))

        async def cancel(e: Any) -> None:
            modal.close()
            self.actions.record("Reset", REFUSED, "cancelled", getattr(e, "client_id", None))

        yes.on_click(confirm)
        no.on_click(cancel)

    def _do_reset(self, ev: Any) -> str:
        r = self.app.op_reset()
        draft = self.draft_of(getattr(ev, "client_id", None))
        if draft is not None:
            draft.show("", None)
        if r.get("mode") == "run-stopped":
            return "back to the start; RUN-STOP is still engaged (Resume releases it)"
        return "back to the start; paused (Resume to run)"

    async def _on_speed(self, ev: Any) -> None:
        pct = float(self.speed.value)
        self._submit(ev, f"Speed limit {pct:.0f} %", lambda: self._do_speed(pct))

    def _do_speed(self, pct: float) -> str:
        r = self.app.op_speed(pct)
        return f"the controller may use {r['speed_percent']:.0f} % of the velocity bounds"

    def _do_event(self, name: str) -> str:
        """Send a one-step pulse, and say when it will take effect (or why it cannot)."""
        stopped = getattr(self.app.session, "stopped", None)
        if stopped:
            raise RetaskError(f"not applied: the simulator run-stopped ({stopped}); Reset first", kind="state")
        r = self.app.op_event(name)
        mode = self.app.loop.mode
        at = f"sent at t = {_num(r.get('t'), T_FMT)} s"
        if mode == "run-stopped":
            return f"{at}; held: true at the first step after the RUN-STOP is released"
        if mode == "paused":
            return f"{at}; paused: true at the next step (Resume or Step 1)"
        return f"{at}; true for the next control step"

    def _on_entity_xy(self, name: str, handle: Any) -> Any:
        async def cb(ev: Any) -> None:
            x, y = (round(float(v), 3) for v in handle.value)
            shown = self._entity_sent.get(name)
            if shown is not None and abs(shown[0] - x) < 1e-3 and abs(shown[1] - y) < 1e-3:
                return  # the browser echoing the position the server showed it: not an operator's move
            self._entity_sent[name] = (x, y)
            self._submit(ev, f"Move {name}", lambda: self._do_move(name, x, y))

        return cb

    def _do_move(self, name: str, x: float, y: float) -> str:
        try:
            self.app.op_move(name, x, y)
        except RetaskError:  # refused (a wall, the arena): the field shows where the entity really is again
            e = (self.app.loop.snapshot().get("entities") or {}).get(name) or {}
            if isinstance(e.get("x"), (int, float)) and isinstance(e.get("y"), (int, float)):
                xy = (round(float(e["x"]), 3), round(float(e["y"]), 3))
                self._entity_sent[name] = xy  # before the value goes out: its echo is not a new move
                self._entity_inputs[name].value = xy
            raise
        return f"to ({x:.2f}, {y:.2f}) m"

    def _apply_text(self, ev: Any, text: str | None, what: str, dry_run: bool = False, view: Any = None) -> str:
        """Validate or apply ``text`` for the browser that clicked (on the action queue's thread); the result
        shows in its own draft (or ``view``: where it clicked, with ``show(md, suggestion)`` and ``buttons``),
        the short form is the acknowledgement. A refusal is re-raised so the acknowledgement says refused."""
        if not self._allowed(ev):
            raise RetaskError("locked: enter the operator token first", kind="unauthorized")
        draft = self.draft_of(getattr(ev, "client_id", None))
        shown = view if view is not None else draft
        show = shown.show if shown is not None else (lambda md, sugg: None)
        if not text or not text.strip():
            show("**Nothing to do:** type a new spec, or `& …` / `| …`, in the box above.", None)
            raise RetaskError("nothing to do: the editor is empty", kind="bad_request")
        if not dry_run and draft is not None and text == draft.infeasible_text:
            draft.infeasible_text = None  # asked once: the next Apply of the same text goes through
            show("**Validate predicted this edit infeasible.** Press Apply again to apply it anyway, or change "
                 "it first.", None)
            raise RetaskError("Validate predicted this edit infeasible: press Apply again to apply it anyway",
                              kind="state")
        show("_Validating…_" if dry_run else "_Applying…_", None)
        busy = shown.buttons if shown is not None else []
        for b in busy:
            b.disabled = True
        try:
            res = self.app.op_modify(text, dry_run)
        except RetaskError as e:
            show(format_error(error_dict(e), text), None)
            notify(ev, f"{what}: refused", error_note(error_dict(e)), "red")
            raise
        except Exception as e:
            log.exception("gui: modify failed")
            show(f"**Internal error:** {_md_inline(f'{type(e).__name__}: {e}')}", None)
            raise
        finally:
            for b in busy:
                b.disabled = False
        if draft is not None:
            infeasible = any(f.get("kind") == "infeasible" for f in res.get("feedback") or [])
            draft.infeasible_text = text if dry_run and infeasible else None
        sugg = next((f.get("suggestion") for f in res.get("feedback") or [] if f.get("suggestion")), None)
        show(format_modify(res, dry_run, self.t_fmt), sugg)
        notify(ev, *result_note(res, what, dry_run))
        self.update(self.app.loop.snapshot())
        kinds = ", ".join(res.get("kinds") or []) or "no change"
        return f"valid ({kinds}); nothing changed yet" if dry_run else f"applied ({kinds})"

    # ------------------------------------------------------------------ light render mode

    def _add_render_mode(self, client: Any) -> None:
        """Each browser's own "Light render mode" box; the page ticks it itself when WebGL reports a software
        renderer (see _pin_html). Rendering only, no task state: not gated by the token."""
        box = client.gui.add_checkbox(
            LIGHT_LABEL, False, hint="for browsers without a GPU: simple robot, no shadows, fewer frames"
        )

        @box.on_update
        async def _(ev: Any) -> None:
            (self._light_clients.add if box.value else self._light_clients.discard)(client.client_id)
            self._apply_light()

    def _drop_render_mode(self, client: Any) -> None:
        self._light_clients.discard(client.client_id)
        self._apply_light()

    def _apply_light(self) -> None:
        scene = getattr(self.app, "scene", None)
        if scene is not None:
            scene.set_light(bool(self._light_clients))

    def _show_acks(self) -> None:
        """Called from viser's event loop (a click queued) and from the action worker (a click done).
        Why the lock around reading and setting: without it a click's older view ("queued") could be set
        after the worker's newer one ("done") and stay on the page until the next click."""
        acks_html = getattr(self, "acks_html", None)
        if acks_html is not None:
            with self._acks_lock:
                acks_html.content = _acks_html(self.actions.recent(SHOWN_ACKS))

    def close(self) -> None:
        self.actions.close()

    # ------------------------------------------------------------------ periodic update

    def update(self, snap: dict) -> None:
        if not snap:
            return
        with self._lock:
            self._update(snap)

    def _update(self, snap: dict) -> None:
        con = snap.get("console") or {}
        self.t_fmt = t_format(con.get("dt"))  # every t an operator reads, to the control step's resolution
        mode = con.get("mode", "?")
        warnings = [w for w in snap.get("warnings") or [] if isinstance(w, dict)]
        active = [p for p in snap.get("active") or [] if isinstance(p, dict)]
        self._update_banner(snap, con, mode, warnings, active)
        self.b_pause.disabled = mode != "running"
        self.b_resume.disabled = mode == "running"
        self.b_step.disabled = mode != "paused" or self.app.replay is not None
        self.b_resume.label = (
            "Play" if self.app.replay is not None
            else "Release run-stop and resume" if mode == "run-stopped" else "Resume"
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
        spec = str(snap.get("spec") or "")
        if spec != self._last_spec:
            self.spec_md.content = _spec_html(spec)
            self._last_spec = spec
        self._update_events(snap)
        self._update_entities(snap)
        sp = snap.get("speed_scale")
        if isinstance(sp, (int, float)) and abs(float(self.speed.value) - sp * 100.0) > 1e-6:
            self.speed.value = round(sp * 100.0)  # another browser, the API, or a reset changed it
        self._update_warnings(warnings)
        self._update_phases(snap)
        self._update_props(snap, active)
        self._update_automata(snap, con)
        self._update_history(snap)
        self._update_timeline(snap)
        self._update_replay(snap)

    def _update_banner(self, snap: dict, con: dict, mode: str, warnings: list, active: list) -> None:
        html_, fix = banner_html(snap, con, mode, warnings, active, self.app.busy)
        if getattr(self.app, "open_access", False):  # started with --no-token: every viewer is told
            html_ = html_[: -len("</div>")] + OPEN_ACCESS_HTML + "</div>"
        self.banner.content = html_
        self._top_fix = fix
        self.fix_button.visible = fix is not None

    def _parsed(self, spec: str) -> Any:
        """The running spec's AST (parsed once per spec text; None if it does not parse here)."""
        if self._phase_spec is None or self._phase_spec[0] != spec:
            try:
                tree = parse(spec, self.app.session.scenario.vocabulary).formula
            except Exception:  # the phase view is a reading aid: a failure leaves it empty, never the panel
                log.exception("phase view: cannot parse the running spec")
                tree = None
            self._phase_spec = (spec, tree)
        return self._phase_spec[1]

    def _update_phases(self, snap: dict) -> None:
        tree = self._parsed(str(snap.get("spec") or ""))
        if tree is None:
            self.phases_html.content = _p("–")
            return
        props = [p for p in snap.get("props") or [] if isinstance(p, dict)]
        lanes = build_lanes(tree, props, float(snap.get("t") or 0.0), obligation_tag)
        self._phase_marks(lanes, float(snap.get("t") or 0.0), props)
        hl = self.hovered or self.selected
        scores = {i: v for i, v in enumerate(snap.get("run_scores") or []) if isinstance(v, (int, float))}
        followed = snap.get("followed")
        t = float(snap.get("t") or 0.0)
        if len(scores) > 1 and followed != self._followed and self._followed is not None:
            self.app.timeline.add(t, "phase", f"now following alternative {followed + 1}")
            self._switched_at = t
        if len(scores) < 2 or t == 0.0:
            self._switched_at = None
        self._followed = followed
        self.phases_html.content = lanes_html(lanes, followed, scores, hl, self._switched_at)
        opts = {"none": None}
        label_of: dict[str, str] = {}
        for lane in lanes:
            for n in lane.nodes:
                if n.names:
                    opts.setdefault(n.text[:60], n.names[-1])
                    for m in n.names:
                        label_of.setdefault(m, n.text[:60])
        self._label_of = label_of
        if tuple(opts) != self._highlight_opts:
            self._highlight_names = {k: v for k, v in opts.items() if v is not None}
            self._highlight_opts = tuple(opts)
            self.highlight.options = self._highlight_opts

    def _phase_marks(self, lanes: list, t: float, props: list[dict]) -> None:
        """Phase changes on the timeline: an obligation armed, met, at risk, late or violated. Armed and met
        are marked when they happened (the propositions' armed_at / met_at), not when this update saw them."""
        if t == 0.0:
            self._phase_seen.clear()
        by_name = {p.get("name"): p for p in props}
        for i, lane in enumerate(lanes):
            for n in lane.nodes:
                key = (i, n.text)
                coarse = "armed" if n.state in ("ok", "tight") else n.state
                if self._phase_seen.get(key, "waiting") != coarse and coarse != "waiting":
                    p = by_name.get(n.names[-1]) if n.names else None
                    at = (p or {}).get({"armed": "armed_at", "met": "met_at"}.get(coarse, ""))
                    at = at if isinstance(at, (int, float)) and at <= t else t
                    self.app.timeline.add(at, "phase", f"{n.text}: {coarse}")
                self._phase_seen[key] = coarse

    async def _on_highlight(self, ev: Any) -> None:
        """The highlight is shared (every viewer's scene shows it), so choosing it takes the same right as the
        buttons; a locked browser's choice is put back."""
        name = self._highlight_names.get(self.highlight.value)
        if ev.client is not None and not self._allowed(ev):
            self.highlight.value = self._label_of.get(self.selected, "none") if self.selected else "none"
            return
        if ev.client is not None or name != self.selected:  # not the echo of our own select()
            self.select(name)

    def _known(self, name: str) -> bool:
        return name in self.app.loop.prop_text  # a proposition the task has had (no lock taken)

    async def _on_pick_box(self, ev: Any) -> None:
        """The page's "hover:NAME#n" / "click:NAME#n" (see _link_html). Anything else, or a name that is not a
        proposition of the running task, is ignored: the box is hidden and only the page script writes it."""
        raw = str(self.pick_box.value)[:MAX_PICK_CHARS]
        what, _, rest = raw.partition(":")
        name = rest.rsplit("#", 1)[0]
        if what not in ("hover", "click") or (name and not self._known(name)):
            return
        # Why: the highlight is every viewer's; a locked browser must not mark an obligation for the others
        # (a hover is ignored quietly: a pointer passing over the rows is no request to be told off for)
        if what == "hover" and not self.can_edit_client(ev.client):
            return
        if what == "click" and not self._allowed(ev):
            return
        if what == "hover":
            self.hovered = name or None
            self._show_highlight()
        elif name:
            self.select(None if name == self.selected else name)  # a second click on the row deselects

    def _on_scene_pick(self, entity: str | None, prop: str | None, client: Any) -> None:
        """A click on a ring (its obligation) or on an entity (the obligations whose rings are drawn around it,
        the next one on each click) selects the obligation: its row and phase node are marked, the
        dropdown shows it, the page scrolls its row into view and the browser that clicked is told."""
        if not self.can_edit_client(client):  # the highlight is shared: the same right as the buttons
            if client is not None:
                client.add_notification("Locked", "Enter the operator token under 'Operator access' first.",
                                        auto_close_seconds=4.0, color="red")
            return
        scene = self.app.scene
        names = [prop] if prop else scene.props_at(entity) if entity else []
        if not names:
            if client is not None:
                client.add_notification(f"{entity}", "No active obligation has a ring around it.",
                                        auto_close_seconds=4.0, color="gray")
            return
        nxt = names[(names.index(self.selected) + 1) % len(names)] if self.selected in names else names[0]
        self._select_seq += 1
        self.select(nxt)
        if client is not None:
            text = self.app.loop.prop_text.get(nxt, nxt)
            where = f" (around {entity}; click again for the next of {len(names)})" if len(names) > 1 else ""
            client.add_notification("Selected obligation", f"{text}{where}", auto_close_seconds=4.0,
                                    color="grape")

    def select(self, name: str | None) -> None:
        """Select an obligation (None: none) everywhere it is shown: scene, dropdown, rows and phase nodes."""
        self.selected = name
        label = self._label_of.get(name, "none") if name else "none"
        if label in self._highlight_opts and self.highlight.value != label:
            self.highlight.value = label
        self._show_highlight()

    def _show_highlight(self) -> None:
        """The scene draws it at its next frame, the rows and phase nodes at the next panel update. Why not
        redraw them here: this runs on viser's event loop, where RUN-STOP must never wait behind a render."""
        scene = getattr(self.app, "scene", None)
        if scene is not None:
            scene.highlight = self.hovered or self.selected

    def _update_entities(self, snap: dict) -> None:
        """x/y fields per movable entity (beside the scene's drag handles); they follow the world unless a
        move typed in one is still on its way."""
        ents = snap.get("entities")
        if not isinstance(ents, dict):
            return
        for name, e in ents.items():
            if not isinstance(e, dict) or name == "robot" or not e.get("movable", True):
                continue
            try:
                xy = (round(float(e["x"]), 3), round(float(e["y"]), 3))
            except (KeyError, TypeError, ValueError):
                continue
            h = self._entity_inputs.get(name)
            if h is None:
                with self.entities_folder:
                    h = self.gui.add_vector2(
                        f"{name} x, y [m]", initial_value=xy, step=0.05, hint=f"type where {name} should be"
                    )
                h.on_update(self._on_entity_xy(name, h))
                self._entity_inputs[name] = h
                self._entity_sent[name] = xy
            elif self._entity_sent.get(name) != xy:
                h.value = xy
                self._entity_sent[name] = xy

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
                b.on_click(self._queued(f"event {name}", lambda ev, name=name: self._do_event(name)))
                self._event_buttons.append(b)
        self.events_help.content = (
            "Click to send an event to the running task (true for one step)."
            if events
            else "The running spec has no events."
        )
        self._events = events

    def _update_warnings(self, warnings: list) -> None:
        for w in warnings:
            key = (w.get("kind"), w.get("prop"), w.get("t"))
            if key not in self._warn_seen and isinstance(w.get("t"), (int, float)):
                self._warn_seen.add(key)
                self.app.timeline.add(w["t"], "warning", f"{w.get('kind')}: {w.get('text')}")
        if not warnings:
            self.warn_md.content = _p("No warnings.")
        else:
            level = {"violation": "red", "solver": "red", "deadline": "orange", "qp-slack": "orange",
                     "grasp-empty": "orange"}
            items = [
                f"<div style='margin:3px 0'>{_tag(str(w.get('kind')), level.get(w.get('kind'), 'yellow'))} "
                f"{html.escape(str(w.get('text')))} <span style='color:#777'>"
                f"(since t = {_num(w.get('t'), self.t_fmt)} s)</span></div>"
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
                b.on_click(self._queued(f"Fix {kind}", lambda ev, s=sugg: self._apply_text(ev, s, "Fix")))
                self._warn_buttons.append(b)
        self._warn_key = key

    def _update_props(self, snap: dict, active: list) -> None:
        self._obligations_table(snap, active)
        self._update_plot()

    def _obligations_table(self, snap: dict, active: list) -> None:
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
                tag = _tag(*obligation_tag(p, t))
                if p.get("violated"):
                    spare = "–"
                elif met is not None:
                    spare = f"met at t = {_num(met, T_FMT)} s"
                elif sl is not None:
                    spare = f"{sl:.1f} s to spare" if sl >= 0 else f"{-sl:.1f} s short (predicted)"
                else:
                    spare = "–"
                dl = p.get("deadline")
                if met is None and isinstance(dl, (int, float)):
                    dl_s = f"t = {_num(dl)} s<br><span style='color:#777'>in {_num(dl - t)} s</span>"
                else:
                    dl_s = "–" if met is not None or not isinstance(dl, (int, float)) else f"t = {_num(dl)} s"
                name = str(p.get("name"))
                sel = name == (self.hovered or self.selected)
                mark = " style='background:#f6e3f6;outline:2px solid #c828c8'" if sel else ""
                rows.append(
                    f"<tr data-retask-ob='{html.escape(name)}' data-selected='{str(sel).lower()}'{mark}>"
                    f"<td>{tag}</td><td><code>{html.escape(str(p.get('text')))}</code> "
                    f"<span style='color:#777'>({html.escape(str(kind))})</span></td><td>{dl_s}</td>"
                    f"<td>{spare}</td><td>{_num(rob, '{:.2f}')}</td></tr>"
                )
            self.props_md.content = (
                f"<table data-testid='retask-obligations' data-select-seq='{self._select_seq}' "
                "title='hover or click a row: its ring and entity in the scene' "
                "style='font-size:0.8em;border-collapse:collapse;"
                "width:100%'><tr style='text-align:left'><th></th><th>obligation</th><th>deadline</th>"
                "<th>time</th><th>h(x)</th></tr>" + "".join(rows) + "</table>"
            )

    def _update_plot(self) -> None:
        """Time slack of the (up to 4) most recent obligations that had one (gaps where it is not a time),
        and the timeline's marks on the same x axis."""
        loop = self.app.loop
        props = {n: list(dq) for n, dq in list(loop.plot_props.items())}
        ts = list(loop.plot_t)
        if len(ts) < 2:
            return
        timed = [n for n, rows in props.items() if rows and any(sl is not None for _, sl, _ in rows)]
        names = tuple(sorted(timed, key=lambda n: props[n][-1][0], reverse=True)[:MAX_PLOT_SERIES])
        labels = tuple(loop.prop_text.get(n, n) for n in names)
        if labels != self._plot_names:
            # relabel in place: a removed-and-rebuilt plot still received a buffered update ("Tried to
            # update non-existent component" in the browser console); the column count never changes
            self.plot.series = _plot_series(labels)
            self._plot_names = labels
        step = max(1, len(ts) // 300)  # at most ~300 points per series
        t_arr = np.array(ts[::step], float)
        cols = [t_arr]
        for n in names:
            cols.append(_at_times(props[n], t_arr))
        while len(cols) < MAX_PLOT_SERIES + 1:
            cols.append(np.full(len(t_arr), np.nan))
        finite = np.concatenate([c[np.isfinite(c)] for c in cols[1:]])
        lo, hi = -5.0, 30.0
        if finite.size:  # uPlot cannot auto-range series with gaps (NaN): set the range ourselves
            lo = min(-1.0, 5.0 * math.floor(float(finite.min()) / 5.0))
            hi = max(5.0, 5.0 * math.ceil(float(finite.max()) / 5.0))
        data = with_marks(t_arr, cols[1:], self.app.timeline.marks())
        rng = (lo, hi, *plot_x_range(float(data[0][0]), float(data[0][-1])))
        if rng != self._plot_range:
            self.plot.scales = _plot_scales(*rng)
            self._plot_range = rng
        self.plot.data = data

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

    def _history(self, snap: dict) -> list[dict]:
        """The modifications shown, each with its number ``n`` (a log written before records carried it
        holds the whole first run: its position)."""
        hist = [h for h in snap.get("history") or [] if isinstance(h, dict)]
        return [h if isinstance(h.get("n"), int) else {**h, "n": i + 1} for i, h in enumerate(hist)]

    def _update_timeline(self, snap: dict) -> None:
        shown = timeline_html(self.app.timeline.marks())
        if shown != self._timeline_shown:
            self.timeline_html.content = shown
            self._timeline_shown = shown
        opts = ("none", *(self._mod_label(h) for h in self._history(snap)))
        if opts != self._mod_opts:
            self._mod_opts = opts
            for p in list(self._pickers.values()):
                p.pick.options = opts
        self._update_open_log()

    @staticmethod
    def _mod_label(h: dict) -> str:
        who = f" ({h['author']})" if h.get("author") else ""
        return f"#{h['n']} t = {_num(h.get('t'), T_FMT)} s: {', '.join(h.get('kinds') or [])}{who}"

    def start_spec(self) -> str:
        """The spec the shown run started with (a replay: the log's)."""
        if self.app.replay is not None:
            return str((self.app.replay.run or {}).get("spec") or "")
        return str(self.app.session.scenario.spec_text)

    def formatted(self, text: str) -> str:
        """A spec as the running spec is printed (a scenario's spec file has comments and its own line
        breaks: a diff against it would mark every line); the text itself if it does not parse here."""
        try:
            return format_spec(parse(text, self.app.session.scenario.vocabulary))
        except RetaskError:
            return text

    def modification(self, label: str) -> tuple[dict, str | None] | None:
        """(record, spec before it or None when no longer kept) of the modification ``label`` names."""
        hist = self._history(self.app.loop.snapshot())
        for h in hist:
            if self._mod_label(h) == label:
                try:
                    return h, spec_before(hist, h["n"], self.start_spec())
                except RetaskError:
                    return h, None
        return None

    # ------------------------------------------------------------------ open a log (live console)

    def _build_open_log(self) -> None:
        """Open log in a live console (issue 14 §3): the log plays in a replay console of its own (its own
        page, API and Session, nothing reaches this robot); the page links to it."""
        g = self.gui
        self.log_folder = g.add_folder("Replay a log", expand_by_default=False)
        with self.log_folder:
            self._log_opts = self._log_options()
            self.log_pick = g.add_dropdown("Log", self._log_opts, initial_value=self._log_opts[0],
                                           hint="a run log of the runs folder, newest first")
            self._log_picked = self._log_opts[0]
            # each browser's own "or a path" box goes here (_add_log_path): typed text is not shared state
            self._log_path_order = self.log_pick.order + 0.5
            self.b_open_replay = g.add_button(
                "Open replay", hint="plays the log in a replay console of its own: nothing is sent to a robot"
            )
            self.open_log_md = g.add_html(_p(REPLAY_NONE))
            self.b_close_replay = g.add_button("Close replay", visible=False, hint="close the replay's page and API")
        self._log_refresh = 0
        self._open_log_shown: str | None = None
        self.log_pick.on_update(self._on_log_pick)
        self.b_open_replay.on_click(self._queued("Open replay", lambda ev: self._open_replay(ev)))
        self.b_close_replay.on_click(self._queued(
            "Close replay", lambda ev: "closed" if self.app.close_replay() else "no replay was open"))

    def _log_options(self) -> tuple[str, ...]:
        return tuple(self.app.log_files()) or (NO_LOGS,)

    def _add_log_path(self, client: Any) -> None:
        """This browser's own "or a path" box (like its draft editor). Why: it was one shared widget, so a
        locked browser's text reached every viewer and won over the log another one picked."""
        with self.log_folder:
            self._log_paths[client.client_id] = client.gui.add_text(
                "or a path", "", hint="any MCAP run log (retask sim --log, a console); this browser's only",
                order=self._log_path_order)

    async def _on_log_pick(self, ev: Any) -> None:
        """The picked log is every viewer's: choosing it takes the buttons' right (a locked choice is put back)."""
        if ev.client is not None and not self._allowed(ev):
            self.log_pick.value = self._log_picked
            return
        self._log_picked = self.log_pick.value

    def _open_replay(self, ev: Any) -> str:
        box = self._log_paths.get(getattr(ev, "client_id", None))
        typed = str(box.value).strip() if box is not None else ""
        path = typed or str(self._log_picked)
        if path == NO_LOGS:
            raise RetaskError("no log chosen: pick one of the runs folder or type a path", kind="bad_request")
        r = self.app.op_open_replay(path)
        self._update_open_log()
        return f"replay of {r['path']} at {r['url']}"

    def _update_open_log(self) -> None:
        if self.open_log_md is None:
            return
        self._log_refresh += 1
        if self._log_refresh % 20 == 1:  # a glob every few seconds, not every GUI update
            opts = self._log_options()
            if opts != self._log_opts:
                self._log_opts = opts
                self.log_pick.options = opts
        rep = self.app.replay_app
        shown = _replay_link_html(rep.path, rep.port) if rep is not None and rep.alive else _p(REPLAY_NONE)
        if shown != self._open_log_shown:
            self.open_log_md.content = shown
            self._open_log_shown = shown
            self.b_close_replay.visible = rep is not None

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
                f"| {_num(h.get('t'), self.t_fmt)} | {', '.join(h.get('kinds') or [])} | {_num(ms.get('total'))} | "
                f"{_md_inline(text[:80] + ('…' if len(text) > 80 else ''), table=True)} |"
            )
        self.history_md.content = "\n".join(rows)


class ModPicker:
    """One browser's choice among the timeline's modifications (like its draft, not shared state): what the
    chosen one changed (findMods' additions and π changes, the spec before and after), and Validate revert
    / Revert: a new modification back to the spec before it, through the GUI's Apply path and action
    queue, its result shown here. The number is taken at the click (a later pick does not retarget it)."""

    def __init__(self, gui: ConsoleGui, client: Any, options: tuple[str, ...]):
        self.gui = gui
        g = client.gui
        self.n: int | None = None
        self.pick = g.add_dropdown("Modification", options, initial_value="none",
                                   hint="a modification on the timeline: what it changed, and revert it")
        self.diff = g.add_markdown("")
        self.b_check = g.add_button("Validate revert", visible=False, hint="dry run of the revert: changes nothing")
        self.b_revert = g.add_button(
            "Revert this modification", color="orange", visible=False,
            hint="apply the spec from before it, through the same Apply path (a new modification)",
        )
        self.result = g.add_markdown("")
        self.buttons = [self.b_check, self.b_revert]
        self.pick.on_update(self._on_pick)
        self.b_check.on_click(self._on_revert(dry_run=True))
        self.b_revert.on_click(self._on_revert(dry_run=False))

    async def _on_pick(self, ev: Any) -> None:
        found = self.gui.modification(str(self.pick.value))
        self.result.content = ""
        if found is None:
            self.n = None
            self.diff.content = ""
            for b in self.buttons:
                b.visible = False
            return
        h, before = found
        self.n = int(h["n"])
        who = f" by {h['author']}" if h.get("author") else ""
        lines = [f"**#{self.n}** at t = {_num(h.get('t'), T_FMT)} s{who}: {', '.join(h.get('kinds') or [])}"]
        lines += mods_lines(h.get("mods")) or ["- (findMods' details are not in this record)"]
        if before is None:
            lines.append("\nThe spec before it is no longer kept: it cannot be reverted here.")
        else:
            diff = spec_diff(self.gui.formatted(before), str(h.get("spec")))
            lines.append("\nThe running spec (- before, + after):\n\n" + _md_code(diff))
        self.diff.content = "\n".join(lines)
        for b in self.buttons:
            b.visible = before is not None

    def _on_revert(self, dry_run: bool) -> Any:
        async def cb(ev: Any) -> None:
            n = self.n
            label = f"{'Validate revert' if dry_run else 'Revert'} #{n}"
            self.gui._submit(ev, label, lambda: self._revert(ev, n, dry_run))

        return cb

    def _revert(self, ev: Any, n: int | None, dry_run: bool) -> str:
        if n is None:
            raise RetaskError("choose a modification first", kind="bad_request")
        try:
            text = self.gui.app.revert_spec(n)
        except RetaskError as e:
            self.show(f"**Refused:** {_md_inline(e.message)}", None)
            raise
        return self.gui._apply_text(ev, text, "Revert", dry_run=dry_run, view=self)

    def show(self, markdown: str, suggestion: str | None) -> None:
        self.result.content = markdown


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
        self.anchor = g.add_html("")  # a new result bumps its data-seq: the page scrolls it into view
        self._shown = 0
        self.buttons = [self.b_validate, self.b_apply, self.b_suggest]
        self.editor.on_update(self._on_edit)
        # through the GUI's action queue: in click order with every other click, each acknowledged
        self.b_validate.on_click(
            gui._queued("Validate", lambda ev: gui._apply_text(ev, self.editor.value, "Validate", dry_run=True))
        )
        self.b_apply.on_click(gui._queued("Apply", lambda ev: gui._apply_text(ev, self.editor.value, "Apply")))
        self.b_load.on_click(self._on_load)
        self.b_suggest.on_click(
            gui._queued("Apply suggestion", lambda ev: gui._apply_text(ev, self.suggestion, "Suggestion"))
        )

    async def _on_edit(self, ev: Any) -> None:
        """Inline on viser's loop (in order with the next edit): a text over the spec limit is refused."""
        text = self.editor.value
        size = oversize(text)
        if size is None:
            self._accepted = text
            return
        self.editor.value = self._accepted
        self.result.content = f"**Refused:** {oversize_message(size)}. The editor keeps its previous text."
        notify(ev, "Text too large", oversize_message(size), "red")

    async def _on_load(self, ev: Any) -> None:
        """Instant: this browser's editor only, straight from the latest snapshot."""
        spec = str(self.gui.app.loop.snapshot().get("spec") or "")
        self._accepted = spec
        self.editor.value = spec

    def show(self, markdown: str, suggestion: str | None) -> None:
        """The result under this browser's editor; a final one (not "_Validating…_", not cleared) is scrolled
        into view by the page script (_link_html) when it ends below the fold."""
        self.result.content = markdown
        if markdown and not markdown.startswith("_"):
            self._shown += 1
            self.anchor.content = f"<div data-testid='retask-result-end' data-seq='{self._shown}'></div>"
        self.suggestion = suggestion
        self.b_suggest.visible = suggestion is not None
        if suggestion is not None:
            conj = suggestion.lstrip().startswith("&")
            self.b_suggest.label = "Apply suggestion (add via conjunction)" if conj else "Apply suggestion"
