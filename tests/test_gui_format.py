"""The panel's formatting helpers, one by one, on chosen inputs: numbers and times, the banner (which
message wins and what fix it offers), located errors, phase states, the timeline bar, the telemetry clip,
and the JSON values everything is sent as."""

from __future__ import annotations

import dataclasses
import html
import json
import re

import numpy as np
import pytest
from _lab import LAB

from console.gui import RELEASE_LABEL, _md_inline, _num, banner_html, format_error, obligation_tag
from console.phases import Lane, Node, lanes_html, node_state
from console.scene import drag_readout
from console.telemetry import clip
from console.timeline import Mark, spec_diff, timeline_html
from core.parse import parse
from sim2d.task.jsonable import json_default, jsonable

# ---------------------------------------------------------------------------------------------- numbers


@pytest.mark.parametrize(("v", "fmt", "shown"), [
    (1.26, "{:.1f}", "1.3"), (3, "{:.2f}", "3.00"), (-0.004, "{:.2f}", "-0.00"), (None, "{:.1f}", "–"),
    (True, "{:.1f}", "–"), (float("nan"), "{:.1f}", "–"), (float("inf"), "{:.1f}", "–"), ("2", "{:.1f}", "–"),
])
def test_a_number_or_a_dash(v, fmt, shown):
    assert _num(v, fmt) == shown


def test_a_dragged_entity_shows_where_it_would_go():
    assert drag_readout("dep2", 1.234, 5.0) == "dep2 (1.23, 5.00) m"


def test_inline_code_in_a_table_escapes_the_bar_the_gfm_way():
    assert _md_inline("a | b`c\nd", table=True) == "`a \\| b\u02cbc d`"
    assert _md_inline("a | b") == "`a | b`"


# ---------------------------------------------------------------------------------------------- the banner


def _banner(snap=None, con=None, mode="running", warnings=(), active=(), busy=None, replay=False):
    html_, fix = banner_html({"t": 12.345, **(snap or {})}, {"dt": 0.05, **(con or {})}, mode, list(warnings),
                             list(active), busy, replay)
    level = re.search(r"data-level='(\w+)'", html_)[1]
    title = html.unescape(re.search(r"<b>(.*?)</b>", html_)[1])
    return level, title, html.unescape(html_), fix


def _w(kind, text="d_obj < 1 misses t = 30", t=4.0, suggestion=None):
    return {"kind": kind, "text": text, "t": t, "suggestion": suggestion}


def _ob(**kw):
    return {"text": "F[0,30](d_obj < 1)", "kind": "F", "deadline": 30.0, "slack": 10.0, "met_at": None,
            "robustness": -1.0, "armed_at": 0.0} | kw


def test_a_stop_outranks_everything_and_says_how_to_go_on():
    level, title, html_, fix = _banner({"stopped": "non-finite control"}, warnings=[_w("violation")])
    assert (level, title, fix) == ("red", "SIMULATOR RUN-STOP — the robot is stopped", None)
    assert "non-finite control. Press Reset" in html_
    level, title, html_, _ = _banner(con={"run_stop_reason": "operator pressed run-stop"}, mode="run-stopped")
    assert (level, title) == ("red", "RUN-STOP ENGAGED — the robot is stopped")
    # the banner names the button by the label it has then (it said "Resume releases it")
    assert "RUN-STOP: <b>ENGAGED — 'Release run-stop and resume' releases it</b>" in html_
    assert RELEASE_LABEL == "Release run-stop and resume"


def test_the_banner_gives_the_mode_and_the_next_deadline_as_a_time():
    active = [_ob(deadline=30.0), _ob(deadline=20.0, met_at=3.0), _ob(deadline=45.0)]
    html_ = _banner(active=active)[2]
    assert "running · t = 12.35 s · next deadline t = 30.0 s (in 17.7 s)" in html_  # the met one is not next
    assert "paused · t = 12.35 s · no deadline pending" in _banner(mode="paused")[2]


def test_a_replay_banner_has_the_logs_words_and_no_robot_to_stop():
    level, title, html_, _ = _banner(mode="paused", replay=True)
    assert title == "Paused at t = 12.35 s of the replayed log" and "Press Play to play the log from here." in html_
    assert "<b>no robot here — this page replays a log</b>" in html_ and "RUN-STOP" not in html_
    assert "REPLAY of a log: <b>nothing is sent to a robot</b>" in html_
    assert "replay paused · t = 12.35 s" in html_


def test_the_most_urgent_warning_is_shown_with_its_fix():
    warnings = [_w("what-if", "a note"), _w("deadline", suggestion="F[0,40](d_obj < 1)"), _w("violation", "G broke")]
    level, title, html_, fix = _banner(warnings=warnings)
    assert (level, title, fix) == ("red", "VIOLATION: G broke", None)
    assert "since t = 4.00 s" in html_  # to the control step (dt = 0.05 s)
    level, title, html_, fix = _banner(warnings=warnings[:2])
    assert (level, title, fix) == ("orange", "AT RISK: d_obj < 1 misses t = 30", "F[0,40](d_obj < 1)")
    assert "raised at t = 4.00 s — 'Apply suggested fix' below applies the proposed bound." in html_
    level, title, _, fix = _banner(warnings=[_w("qp-slack", "slack in the QP")])
    assert (level, title, fix) == ("orange", "WARNING: slack in the QP", None)


def test_busy_outranks_a_note_and_a_note_outranks_paused():
    assert _banner(warnings=[_w("what-if", "a note")], busy="validating a modification…")[:2] == (
        "blue", "Validating a modification…")
    level, title, html_, _ = _banner(warnings=[_w("what-if", "a note")], mode="paused")
    assert (level, title) == ("yellow", "Note: a note") and "nothing is failing now" in html_
    level, title, _, _ = _banner(mode="paused", con={"dt": 0.001})
    assert (level, title) == ("grey", "Paused at t = 12.345 s")  # t to the control step's resolution
    done = [_ob(met_at=9.0, slack=None)]
    assert _banner(mode="paused", active=done)[1] == "Task complete — paused at t = 12.35 s"  # the news first


def test_progress_from_the_tightest_obligation():
    assert _banner(active=[_ob(slack=12.0), _ob(slack=8.0)])[:2] == (
        "green", "On track — 2 active obligations, tightest time slack 8.0 s")
    level, title, html_, _ = _banner(active=[_ob(slack=3.0)])
    assert (level, title) == ("yellow", "Tight: F[0,30](d_obj < 1) has 3.0 s to spare")
    assert "1 active obligation; its deadline is t = 30.0 s" in html_
    assert _banner(active=[_ob(slack=-2.5)])[1] == (
        "AT RISK: F[0,30](d_obj < 1) is predicted to miss its deadline by 2.5 s")


def test_complete_and_waiting_name_what_starts_the_next_task():
    events = {"events": {"declared": ["pick"], "latched": [], "pending": []}}
    level, title, html_, _ = _banner(events, active=[_ob(met_at=9.0, slack=None), _ob(kind="G", slack=None)])
    assert (level, title) == ("green", "Task complete")
    assert "every deadline met; 1 condition still holding; an event (pick) starts the next task" in html_
    level, title, html_, _ = _banner(events)
    assert (level, title) == ("green", "Running — no active obligation") and "waiting for an event: pick" in html_


# ---------------------------------------------------------------------------------------------- errors


def test_a_located_error_shows_the_line_a_caret_and_what_was_expected():
    text = "G(pick -> F[0,30](d_obj < 1))\nF[0,9](x >> 2)"
    md = format_error({"message": "unexpected '>'", "line": 2, "column": 11, "expected": "a number"}, text)
    assert md.startswith("**Error at line 2, column 11:** `unexpected '>'`")
    assert "```\nF[0,9](x >> 2)\n          ^\n```" in md
    assert "Expected: `a number`" in md and md.endswith("The running task is unchanged.")
    assert format_error({"message": "boom"}).startswith("**Error:** `boom`")


# ---------------------------------------------------------------------------------------------- phases


@pytest.mark.parametrize(("props", "shown"), [
    ([], ("waiting", None, "not armed")),
    ([_ob(armed_at=None)], ("waiting", None, "not armed yet")),
    ([_ob(met_at=7.5, slack=None)], ("met", 30.0, "met at t = 7.50 s")),
    ([_ob(slack=4.25)], ("tight", 30.0, "4.2 s to spare")),
    ([_ob(slack=-1.5)], ("AT RISK", 30.0, "predicted 1.5 s late")),
    ([_ob(kind="G", slack=None, deadline=float("inf"), robustness=0.25)], ("holds", None, "h = 0.25")),
    ([_ob(kind="G", slack=None, deadline=float("inf"), robustness=-0.1, violated=True)],
     ("VIOLATED", None, "h = -0.10")),
])
def test_a_phase_nodes_state_and_detail(props, shown):
    assert node_state(props, 10.0, obligation_tag) == shown


def test_the_lanes_mark_the_followed_alternative_and_the_highlight():
    node = Node("F[0,30](d_obj < 1)", ("p1",), "ok", 30.0, "10.0 s to spare")
    lanes = [Lane("pick", True, (node,), 0), Lane(None, False, (), 1)]
    page = lanes_html(lanes, followed=1, robustness={0: -0.5}, highlight="p1")
    assert "alternative 1: not followed, robustness -0.50" in page and "alternative 2: followed" in page
    assert "when pick" in page and "from the start" in page and "<i>no obligation</i>" in page
    assert "due t = 30.00 s · 10.0 s to spare" in page and "3px solid #c828c8" in page


# ---------------------------------------------------------------------------------------------- timeline


def test_the_timeline_lists_the_latest_marks_first_with_who_made_them():
    marks = [Mark(5.0, "event", "pick", "API"), Mark(15.0, "modification", "conjunction", "browser 2"),
             Mark(40.0, "warning", "<late>")]
    page = timeline_html(marks, n_list=2)
    rows = re.findall(r"data-testid='retask-mark' data-kind='(\w+)' data-t='([\d.]+)'", page)
    assert rows == [("warning", "40.000000"), ("modification", "15.000000")]  # the last two, newest first
    assert "(browser 2)" in page and "pick" not in page
    assert "&lt;late&gt;" in page and "<late>" not in page  # mark text is escaped
    assert "Nothing on the timeline yet" in timeline_html([])


def test_spec_diff_lists_the_changed_lines_only():
    assert spec_diff("a\nb\nc", "a\nB\nc") == "- b\n+ B"
    assert spec_diff("a", "a") == "(no textual change)"


def test_a_long_text_is_clipped_with_the_count_left_out():
    assert clip("abcdef", 4) == "abcd… [2 more characters]" and clip("abc", 4) == "abc"


# ---------------------------------------------------------------------------------------------- JSON values


@dataclasses.dataclass(frozen=True)
class _Point:
    x: float
    tags: frozenset


def test_json_values_are_strict_and_readable():
    spec = parse("F[0,30](d_obj < 1)", LAB)
    value = {
        1: (np.float64(0.5), np.int64(3), float("inf")),
        "arr": np.array([[1.0, float("nan")]]),
        "set": {"b", "a"},
        "point": _Point(float("-inf"), frozenset({2, 1})),
        "spec": spec,
        "pred": spec.formula.body,
        "other": object,
    }
    out = jsonable(value)
    assert out == {
        "1": [0.5, 3, None],
        "arr": [[1.0, None]],
        "set": ["a", "b"],
        "point": {"x": None, "tags": [1, 2]},
        "spec": "F[0,30](d_obj < 1)",
        "pred": "d_obj < 1",
        "other": str(object),
    }
    json.dumps(out, allow_nan=False)  # strict JSON: raises on a NaN left behind
    assert type(out["1"][1]) is int


def test_a_value_nested_without_end_is_cut_not_recursed_forever():
    deep: list = []
    cur = deep
    for _ in range(100):
        nxt: list = []
        cur.append(nxt)
        cur = nxt
    out = jsonable(deep)
    depth = 0
    while isinstance(out, list) and out:
        out, depth = out[0], depth + 1
    assert isinstance(out, str) and 40 <= depth <= 42


def test_json_default_for_what_dumps_meets_unconverted():
    assert json.dumps({"a": np.arange(2), "b": (1, 2), "c": {3}}, default=json_default) == \
        '{"a": [0, 1], "b": [1, 2], "c": [3]}'
