"""What the panels print: pure functions from telemetry (plain dicts) to HTML and markdown.

No widget and no state here: every panel of console.gui renders through these, and the fleet page reuses
``notify`` and the spec-size checks. Every t an operator reads is to the control step's resolution
(``t_format``); a value that is missing or not finite prints as "–".
"""

from __future__ import annotations

import html
import math
from typing import Any

from console.actions import DONE, FAILED, QUEUED, REFUSED, Ack
from console.loop import time_slack
from console.scene import AMBER as SCENE_AMBER
from console.scene import BLUE as SCENE_BLUE
from console.scene import GREEN as SCENE_GREEN
from console.scene import GREY as SCENE_GREY
from console.scene import HIGHLIGHT as SCENE_HIGHLIGHT
from console.scene import RED as SCENE_RED
from core.clock import past
from core.parse import MAX_BYTES as MAX_SPEC_BYTES

TIGHT_SLACK_S = 5.0
"""Time slack (s) below which an obligation is reported as tight (yellow)."""
T_FMT = "{:.2f}"
"""Simulated time to the control step's resolution (dt = 0.05 s; see t_format for other steps)."""
SHOWN_ACKS = 4
"""How many of the last clicks the acknowledgements show."""


def facts(snap: dict) -> tuple[dict, str, list[dict], list[dict]]:
    """(console status, mode, warnings, active obligations) of a telemetry snapshot, each of the right type."""
    con = snap.get("console") if isinstance(snap.get("console"), dict) else {}
    warnings = [w for w in snap.get("warnings") or [] if isinstance(w, dict)]
    active = [p for p in snap.get("active") or [] if isinstance(p, dict)]
    return con, str(con.get("mode", "?")), warnings, active


def t_format(dt: float | None) -> str:
    """A format for t with as many decimals as the control step has (0.05 s -> 2, 0.001 s -> 3)."""
    if not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        return T_FMT
    return "{:." + str(max(1, min(4, math.ceil(-math.log10(dt) - 1e-9)))) + "f}"


HANDLE_X, HANDLE_Y, HANDLE_XY = (255, 32, 96), (32, 223, 128), (32, 128, 255)
"""The colours of viser's drag handles (drei's PivotControls: its x and y arrows, the xy plane's square), the
red, green and blue marks on every entity: the scene legend names them (issue 21 §6: they were unexplained)."""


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
    + "<br><b>Handles on each entity</b> (drag them to move it):"
    + _swatch(HANDLE_X, "arrow: along x", thin=True)
    + _swatch(HANDLE_Y, "arrow: along y", thin=True)
    + _swatch(HANDLE_XY, "square: anywhere on the floor")
    + "</div>"
)
"""What the scene's rings and colours mean (the same constants the scene draws with)."""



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
        "font-size:0.81rem;line-height:1.35;background:#f6f8fa;border-radius:4px;padding:6px 8px;margin:0'>"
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
        out.append(f"- **{html.escape(str(f.get('kind')))}:** {html.escape(_without_kind(f))}")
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


def _without_kind(f: dict) -> str:
    """A feedback's text without its kind repeated in front ("feasible: feasible: …" on the page)."""
    text, kind = str(f.get("text")), str(f.get("kind"))
    return text[len(kind) + 1:].lstrip() if text.startswith(kind + ":") else text


def result_note(res: dict, what: str, dry_run: bool) -> tuple[str, str, str]:
    """(title, body, colour) of the notification that repeats Validate's or Apply's result where the operator
    is looking (the full result stays under the editor)."""
    kinds = ", ".join(res.get("kinds") or []) or "no change"
    fb = {f.get("kind"): _without_kind(f) for f in res.get("feedback") or []}
    infeasible = "infeasible" in fb
    verdict = "valid but predicted infeasible" if infeasible else "valid"
    title = f"{what}: {verdict + ' — nothing changed yet' if dry_run else 'applied'} ({kinds})"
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
    passed = isinstance(dl, (int, float)) and past(t, dl)  # core.clock: at the deadline itself it is not late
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


RELEASE_LABEL = "Release run-stop and resume"
"""The Resume button's label while a run-stop is engaged (the banner names it by this text)."""
OPEN_ACCESS_HTML = (
    "<div data-testid='retask-open-access' style='font-size:0.8em;margin-top:2px'><b>OPEN ACCESS</b> "
    "(--no-token): anyone who can reach this page or the API may change the task</div>"
)
"""The banner's last line when the console was started with ``--no-token`` (issue 19 §4)."""


REPLAY_FOOT_HTML = (
    "<div data-testid='retask-replay-state' style='font-size:0.8em;margin-top:4px'>"
    "REPLAY of a log: <b>nothing is sent to a robot</b> — Play / Pause and the time slider move the playback</div>"
)
"""The banner's last line in a replay, instead of the RUN-STOP state (there is no robot to stop)."""


def banner_html(snap: dict, con: dict, mode: str, warnings: list, active: list,
                busy: str | None = None, replay: bool = False, hold: dict | None = None) -> tuple[str, str | None]:
    """The banner (the single most important thing, most urgent first: a stop, a failure, a risk, what the
    console is doing, a note, paused, progress) with the RUN-STOP state and the mode, t and next deadline
    under it, and the spec that 'Apply suggested fix' applies (None: no such button). ``replay``: the log's
    state at the replayed time in a replay's words (Play, no robot, no fix to apply: issue 21 §4). ``hold``:
    the robot paused for an edit (console.edits.Hold as a dict): its own line under the RUN-STOP state."""
    if replay:
        warnings = [dict(w, suggestion=None) for w in warnings]
    top = min(warnings, key=lambda w: WARNING_RANK.get(w.get("kind"), 9), default=None)
    t_fmt = t_format(con.get("dt"))  # every t to the control step's resolution
    fix = None
    if snap.get("stopped") and not replay:
        html_ = _banner("red", "SIMULATOR RUN-STOP — the robot is stopped",
                        f"{snap.get('stopped')}. Press Reset to start again.")
    elif mode == "run-stopped" and not replay:
        html_ = _banner("red", "RUN-STOP ENGAGED — the robot is stopped",
                        f"{con.get('run_stop_reason') or ''}. Press '{RELEASE_LABEL}' to continue.")
    elif snap.get("telemetry_error"):
        html_ = _banner("red", "Telemetry error", str(snap["telemetry_error"]))
    elif top is not None and top.get("kind") in (*_FAILING, *_WARNING):
        html_, fix = _warning_banner(top, t_fmt), top.get("suggestion")
    elif busy:
        html_ = _banner("blue", busy.capitalize())
    elif top is not None:
        html_, fix = _banner("yellow", f"Note: {top.get('text')}", "nothing is failing now"), top.get("suggestion")
    elif hold is not None and mode == "paused" and not replay:
        html_ = _banner("blue", f"Held for an edit at t = {_num(hold.get('t'), t_fmt)} s",
                        "Apply (or Cancel edit) in the editor resumes the robot.")
    elif mode in ("paused", "run-stopped"):  # run-stopped here: a replay's playback paused by Esc
        done = "Task complete — p" if active and not _pending(active) else "P"  # the news first
        at = f"aused at t = {_num(snap.get('t'), t_fmt)} s"
        html_ = (_banner("grey", f"{done}{at} of the replayed log", "Press Play to play the log from here.")
                 if replay else _banner("grey", f"{done}{at}", "Press Resume to run."))
    else:
        html_ = _progress_banner(snap, active)
    if replay:
        stop = "no robot here — this page replays a log"
    elif mode == "run-stopped":
        stop = f"ENGAGED — '{RELEASE_LABEL}' releases it"
    else:
        stop = "off — Esc or Space stops the robot"
    foot = (
        "<div data-testid='retask-runstop-state' style='font-size:0.8em;margin-top:4px'>"
        f"{'' if replay else 'RUN-STOP: '}<b>{html.escape(stop)}</b></div>"
        "<div data-testid='retask-banner-state' style='font-size:0.8em'>"
        f"{html.escape(state_line(snap, mode, active, t_fmt, replay))}</div>"
    )
    if hold is not None and not replay:
        resumes = "Apply or Cancel edit resumes it" if hold.get("resumes") else "it stays paused after the edit"
        foot += ("<div data-testid='retask-hold-state' style='font-size:0.8em'><b>HELD for an edit</b> by "
                 f"{html.escape(str(hold.get('who')))} since t = {_num(hold.get('t'), t_fmt)} s — "
                 f"{html.escape(resumes)}</div>")
    if replay:  # no robot, no fix to apply: the log's words (issue 21 §4)
        return html_[: -len("</div>")] + foot + REPLAY_FOOT_HTML + "</div>", None
    return html_[: -len("</div>")] + foot + "</div>", fix  # the footer inside the banner's own box


def next_deadline(active: list, t: float) -> dict | None:
    """The pending reach obligation due soonest (its deadline not passed), None if there is none."""
    due = [p for p in _pending(active) if isinstance(p.get("deadline"), (int, float))
           and math.isfinite(p["deadline"]) and p["deadline"] >= t and not p.get("violated")]
    return min(due, key=lambda p: p["deadline"], default=None)


def state_line(snap: dict, mode: str, active: list, t_fmt: str = T_FMT, replay: bool = False) -> str:
    """"running · t = 12.30 s · next deadline t = 30.0 s (in 17.7 s)": the mode and the next deadline as a time."""
    t = snap.get("t") if isinstance(snap.get("t"), (int, float)) else 0.0
    word = ("replay " + ("playing" if mode == "running" else "paused")) if replay else mode
    nxt = next_deadline(active, t)
    due = (f"next deadline t = {_num(nxt['deadline'])} s (in {_num(nxt['deadline'] - t)} s)"
           if nxt is not None else "no deadline pending")
    return f"{word} · t = {_num(t, t_fmt)} s · {due}"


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

