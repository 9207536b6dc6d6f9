"""Open a log from a live console (issue 14 §3) through the API's ``open_replay`` op: the log plays in a
replay console of its own (own API, own Session), which refuses everything that would command a robot,
while the live console, its robot and its log carry on untouched."""

from __future__ import annotations

import re

import pytest
from conftest import LAB, ApiClient
from test_replay import sim_log

from console.replay import ReplaySource
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog
from sim2d.task.session import Session

TOKEN = "replay-token"


@pytest.fixture
def live(make_console, tmp_path):
    """A live console (no page) whose run log is runs/live.mcap under tmp_path, after pick and a timing
    modification."""
    (tmp_path / "runs").mkdir()
    session = Session(load_scenario(LAB), log=McapLog(tmp_path / "runs" / "live.mcap"))
    app = make_console(LAB, token=TOKEN, session=session, viser=False)
    app.op_event("pick")
    app.op_step(10)
    spec = app.loop.snapshot()["spec"]
    app.op_modify(re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,45](d_obj < 1)", spec, count=1))
    app.op_step(10)
    return app


def test_open_replay_plays_the_live_log_beside_the_console_and_never_commands_the_robot(live, api_client):
    api = api_client(live, token=TOKEN)
    own = live.session.log.current
    assert live.log_files() == [own]  # Open log offers the console's own runs folder
    before = api.ok("state")
    r = api.ok("open_replay", path=own)
    assert r["path"] == own and r["t_start"] == 0.0 and r["t_end"] >= before["t"] - live.session.dt - 1e-9  # all so far
    assert r["port"] not in (live.port, live.api_port) and r["api_port"] not in (live.port, live.api_port)
    rep = ApiClient(r["api_url"], token=TOKEN)
    try:
        st = rep.ok("state")
        assert st["replay"]["path"] == own
        # the replay's own timeline: the logged modification with who sent it
        rep.ok("seek", t=r["t_end"])
        hist = rep.ok("state")["history"]
        assert [(h["n"], h["author"], h["kinds"]) for h in hist] == [(1, "API", ["timing"])]
        for op, fields in (("event", {"name": "pick"}), ("modify", {"spec": "& G(d_obj > 0)"}),
                           ("move", {"entity": "obj1", "x": 1.0, "y": 1.0}), ("reset", {}), ("speed", {"percent": 50}),
                           ("revert", {"index": 1})):
            err = rep.call(op, **fields)["error"]
            assert err["kind"] == "replay", (op, err)
        assert rep.call("step", n=1)["ok"] is False
        assert rep.call("open_replay", path=own)["error"]["kind"] == "state"  # a replay opens logs itself
    finally:
        rep.close()
    after = api.ok("state")
    assert (after["t"], after["spec"], len(after["history"])) == (before["t"], before["spec"], len(before["history"]))
    assert after["console"]["mode"] == "paused"
    # the live console still acts on its robot, and its log still grows
    assert api.ok("step", n=2)["t"] == pytest.approx(before["t"] + 2 * live.session.dt)


def test_open_replay_needs_the_token_and_a_run_log(live, api_client, tmp_path):
    anon = api_client(live)
    assert anon.call("open_replay", path=live.session.log.current)["error"]["kind"] == "unauthorized"
    api = api_client(live, token=TOKEN)
    missing = tmp_path / "nope.mcap"
    err = api.call("open_replay", path=str(missing))["error"]
    assert str(missing) in err["message"] and "no such log file" in err["message"]
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a log", encoding="utf-8")
    err = api.call("open_replay", path=str(junk))["error"]
    assert "not a retask run log" in err["message"]
    assert api.call("open_replay", path=7)["error"]["kind"] == "bad_request"
    assert live.replay_app is None


def test_opening_another_log_replaces_the_replay(live, api_client, tmp_path):
    api = api_client(live, token=TOKEN)
    first = api.ok("open_replay", path=live.session.log.current)
    old = live.replay_app
    other = sim_log(tmp_path)  # a retask sim --log run of another scenario (lab_far)
    second = api.ok("open_replay", path=str(other))
    assert live.replay_app is not old and second["path"] == str(other)
    assert not old.alive  # the first replay's process was ended, not left running
    rep = ApiClient(second["api_url"], token=TOKEN)
    try:
        assert rep.ok("state")["replay"]["path"] == str(other)
    finally:
        rep.close()
    assert first["path"] != second["path"]
    newest = live.replay_app
    assert live.close_replay() is True and not newest.alive and live.replay_app is None
    assert live.close_replay() is False


def test_a_log_whose_first_run_is_empty_replays_its_first_run_with_steps(make_console, tmp_path):
    """A console reset before any step leaves an empty run at the log's start: the replay skips it."""
    (tmp_path / "runs").mkdir()
    path = tmp_path / "runs" / "resets.mcap"
    session = Session(load_scenario(LAB), log=McapLog(path))
    app = make_console(LAB, session=session, viser=False)
    app.op_reset()
    app.op_event("pick")
    app.op_step(5)
    app.op_reset()
    app.op_step(3)
    session.log.sync()
    src = ReplaySource(path)
    assert (src.runs, src.shown, src.steps) == (3, 2, 5)
    assert [e["name"] for e in src.events] == ["pick"]
