"""One timeline (issue 14 §2) without a browser: the marks on the slack plot's x axis, a modification's
record (its number, author and findMods' result), and reverting one through the API's ``revert`` op."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import LAB

from console.gui import _at_times
from console.loop import ControlLoop
from console.timeline import MARK_KINDS, Mark, lane, spec_before, with_marks
from core.errors import RetaskError
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

TOKEN = "timeline-token"


def test_marks_join_the_plot_x_axis_in_their_lanes_and_gaps_stay_gaps():
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    slack = np.array([10.0, 9.0, np.nan, 7.0, 6.0])
    marks = [Mark(0.25, "event", "pick"), Mark(1.0, "modification", "timing"), Mark(1.25, "warning", "w"),
             Mark(2.5, "run-stop", "past the plot's last sample"), Mark(9.0, "event", "too far ahead"),
             Mark(-1.0, "phase", "before the window")]
    x, s, *lanes = with_marks(t, [slack], marks)
    assert list(x) == [0.0, 0.25, 0.5, 1.0, 1.25, 1.5, 2.0, 2.5]  # each mark's time on the x axis
    assert len(lanes) == len(MARK_KINDS)
    by_kind = dict(zip(MARK_KINDS, lanes))
    assert s[1] == pytest.approx(9.5)  # interpolated between two finite samples
    assert np.isnan(s[3]) and np.isnan(s[4])  # at and next to the gap: still a gap
    assert s[5] == 7.0 and np.isnan(s[7])  # a sample keeps its value; nothing past the last sample
    for kind, at in (("event", 1), ("modification", 3), ("warning", 4), ("run-stop", 7)):
        col = by_kind[kind]
        assert col[at] == lane(kind)
        assert np.count_nonzero(np.isfinite(col)) == 1, kind
    assert not np.isfinite(by_kind["phase"]).any()
    assert len({lane(k) for k in MARK_KINDS}) == len(MARK_KINDS)  # one lane per kind


def test_spec_before_a_modification_and_errors_that_say_what_is_kept():
    mods = [{"n": 3, "spec": "A"}, {"n": 4, "spec": "B"}]  # #1, #2 trimmed away
    assert spec_before(mods, 4, "S0") == "A"
    assert spec_before([{"n": 1, "spec": "A"}], 1, "S0") == "S0"
    with pytest.raises(RetaskError) as e:
        spec_before(mods, 3, "S0")
    assert "before modification #3 is no longer kept" in e.value.message
    with pytest.raises(RetaskError) as e:
        spec_before(mods, 7, "S0")
    assert "no modification #7" in e.value.message and "#3–#4" in e.value.message


@pytest.fixture
def console(make_console):
    return make_console(LAB, token=TOKEN, paused=True, viser=False)


def test_revert_over_the_api_is_a_new_modification_back_to_the_spec_before(console, api_client):
    api = api_client(console, token=TOKEN)
    spec0 = api.ok("state")["spec"]
    api.ok("event", name="pick")
    api.ok("step", n=4)
    timing = re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,45](d_obj < 1)", spec0, count=1)
    api.ok("modify", spec=timing)
    rec = console.session.modifications[-1]
    assert rec["n"] == 1 and rec["author"] == "API"
    api.ok("step", n=1)
    assert "F[0,45](d_obj < 1)" in console.loop.prop_text.values()  # the plot's label follows the change
    assert [c["kinds"] for c in rec["mods"]["changes"]] == [["timing"]]  # findMods' π change, kept
    # the dry run changes nothing and says what findMods found
    dry = api.ok("revert", index=1, dry_run=True)
    assert dry["reverted"] == 1 and dry["kinds"] == ["timing"]
    assert api.ok("state")["spec"] == console.session.modifications[-1]["spec"]
    api.ok("step", n=2)
    done = api.ok("revert", index=1)
    assert done["kinds"] == ["timing"] and done["dry_run"] is False
    st = api.ok("state")
    assert "F[0,30](d_obj < 1)" in st["spec"] and "F[0,45]" not in st["spec"]
    assert [h["n"] for h in st["history"]] == [1, 2]
    # on the timeline as a modification by the API
    mods = [m for m in console.timeline.marks() if m.kind == "modification"]
    assert [m.who for m in mods] == ["API", "API"]
    # reverting #2 restores #1's spec
    api.ok("revert", index=2)
    assert "F[0,45](d_obj < 1)" in api.ok("state")["spec"]


def test_revert_needs_the_token_and_a_known_number(console, api_client):
    anon = api_client(console)
    assert anon.call("revert", index=1)["error"]["kind"] == "unauthorized"
    api = api_client(console, token=TOKEN)
    err = api.call("revert", index=1)["error"]
    assert err["kind"] == "bad_request" and "no modification #1" in err["message"]
    err = api.call("revert", index=0)["error"]
    assert err["kind"] == "bad_request" and "revert.index" in err["message"]
    assert api.call("revert", index=True)["error"]["kind"] == "bad_request"
    assert api.ok("state")["history"] == []  # nothing changed


def test_a_slack_series_is_sampled_at_the_plots_times():
    """The plot's slack columns: a row's slack at its time (the last row of a repeated time), NaN where a
    series has no row or its slack is not a time."""
    rows = [(0.0, 1.0, 0.2), (0.05, None, 0.1), (0.1, 3.0, 0.0), (0.1, 4.0, 0.0), (0.30000000001, 5.0, 0.0)]
    got = _at_times(rows, np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.35]))
    assert got[0] == 1.0 and got[2] == 4.0 and got[4] == 5.0
    assert np.isnan(got[[1, 3, 5]]).all()


def test_the_plot_history_covers_the_whole_run_evenly_spaced():
    """Issue 21 §6: the plot kept only the last minute. A full history keeps every other sample and records
    every other step from then on: it starts at the run's first step, evenly spaced, each obligation's rows at
    the plot's own times (a row at no plot time would be a gap on the page)."""
    session = Session(load_scenario(LAB))
    loop = ControlLoop(session, paused=True, history_s=1.0)  # 20 samples at dt = 0.05 s
    try:
        loop.step(1)
        first = loop.plot_t[0]
        session.event("pick")
        loop.step(99)
        ts = list(loop.plot_t)
        assert ts[0] == first and len(ts) <= loop.plot_t.maxlen
        gaps = np.diff(ts)
        assert np.allclose(gaps, gaps[0]) and gaps[0] >= 0.05 * 4 - 1e-9, gaps  # 100 steps in <= 20 samples
        for rows in loop.plot_props.values():
            assert {r[0] for r in rows} <= set(ts)
        assert loop.plot_props  # the reach obligation pick armed is among them
        loop.reset()
        loop.step(3)
        assert len(loop.plot_t) == 3  # a reset starts the history afresh at full resolution
    finally:
        loop.close()
