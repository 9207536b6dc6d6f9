"""Replay (issue 14 §3): a ``retask sim --log`` run played in the console reproduces the logged states at
any seek time, its modifications and events, and every op that would reach a robot is refused.

The run is demo1 cut to 6 s (lab_far: pick at t = 1 s, a timing modification at t = 3 s), ~1 s in process.
"""

from __future__ import annotations

import math
import re
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT, ApiClient, console_process, free_port

from console.app import ConsoleApp
from console.cli import main as retask
from console.replay import ReplayLoop, ReplaySource
from console.startup import main, replay_session
from core.errors import RetaskError
from sim2d.task.mcap_log import McapLog, read_log

LAB_FAR = ROOT / "static" / "scenarios" / "lab_far.toml"
DEMO1 = ROOT / "static" / "scripts" / "demo1.toml"
UNTIL = 6.0


def sim_log(tmp: Path) -> Path:
    """``retask sim lab_far.toml --script demo1 (until 6 s) --log run.mcap``; returns the log."""
    script = tmp / "demo1_short.toml"
    text = DEMO1.read_text(encoding="utf-8").replace("until = 95.0", f"until = {UNTIL:g}")
    assert f"until = {UNTIL:g}" in text
    script.write_text(text, encoding="utf-8")
    log = tmp / "run.mcap"
    assert retask(["sim", str(LAB_FAR), "--script", str(script), "--log", str(log)]) in (0, 1)
    return log


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    return sim_log(tmp_path_factory.mktemp("replay"))


def test_seeking_reproduces_the_logged_states_spec_and_events(run_log):
    logged = read_log(run_log)
    states = logged["/state"]
    mod = next(m for m in logged["/modification"] if m["ok"])
    loop = ReplayLoop(ReplaySource(run_log))
    assert loop.mode == "paused" and loop.snapshot()["t"] == states[0]["t"]
    for k in (0, 7, len(states) // 2, len(states) - 1):
        for t in (states[k]["t"], states[k]["t"] + 0.4 * (states[1]["t"] - states[0]["t"])):  # on and between steps
            shown = loop.seek(t)
            snap = loop.snapshot()
            assert shown == states[k]["t"] == snap["t"]
            assert snap["state"] == states[k]["state"]
            assert snap["tip"] == states[k]["tip"]
            for name, (x, y, z) in states[k]["entities"].items():
                assert (snap["entities"][name]["x"], snap["entities"][name]["y"], snap["entities"][name]["z"]) == (
                    x, y, z)
            assert snap["replay"]["t"] == pytest.approx(min(t, states[-1]["t"]))  # clamped to the run
    run_spec = logged["/run"][0]["spec"]
    loop.seek(mod["t"] - 0.5)
    assert loop.snapshot()["spec"] == run_spec and loop.snapshot()["history"] == []
    loop.seek(mod["t"] + 0.5)
    snap = loop.snapshot()
    assert snap["spec"] == mod["spec"] != run_spec
    assert [h["kinds"] for h in snap["history"]] == [mod["kinds"]]
    assert "pick" in snap["events"]["declared"]
    # the slack plot's window ends at the time shown, with the logged obligations in it
    assert loop.plot_t[-1] == snap["t"] and len(loop.plot_t) == loop.source.index(snap["t"]) + 1
    names = {p["name"] for p in logged["/obligations"][len(loop.plot_t) - 1]["active"]}
    assert names and names <= set(loop.plot_props)
    loop.seek(-100.0)
    assert loop.snapshot()["t"] == states[0]["t"]  # clamped to the run
    loop.seek(1e6)
    assert loop.snapshot()["t"] == states[-1]["t"]


def test_playback_advances_and_stops_at_the_end(run_log):
    loop = ReplayLoop(ReplaySource(run_log)).start()
    try:
        loop.set_speed(8.0)
        with pytest.raises(RetaskError, match="replay speed must be one of"):
            loop.set_speed(3.0)
        loop.seek(4.0)
        ended = threading.Event()
        loop.add_listener(lambda: loop.mode != "running" and ended.set())
        loop.resume()
        assert ended.wait(60), "the playback did not reach the end"
        assert loop.mode == "paused"
        assert loop.snapshot()["t"] == loop.source.t_end
        loop.resume()  # Play at the end starts again from the beginning
        assert loop.snapshot()["t"] == loop.source.t_start
        loop.pause()
        with pytest.raises(RetaskError, match="no robot to step"):
            loop.step(1)
        with pytest.raises(RetaskError, match="no robot to reset"):
            loop.reset()
    finally:
        loop.close()


@pytest.fixture
def replay_app(run_log):
    src = ReplaySource(run_log)
    app = ConsoleApp(replay_session(src), port=free_port(), api_port=free_port(), viser=False, paused=True,
                     replay=src)
    app.start()
    yield app
    app.stop()


def test_api_replays_and_refuses_every_op_that_would_reach_a_robot(replay_app, api_client, run_log):
    api = api_client(replay_app)
    states = read_log(run_log)["/state"]
    r = api.ok("seek", t=2.0)
    k = max(i for i, s in enumerate(states) if s["t"] <= 2.0)
    assert r["t"] == states[k]["t"] and r["path"] == str(run_log)
    st = api.ok("state")
    assert st["t"] == states[k]["t"] and st["state"] == states[k]["state"]
    ops = {
        "event": {"name": "pick"},
        "modify": {"spec": "& F[0,10](d_obj < 1)", "dry_run": True},
        "move": {"entity": "dep2", "x": 1.0, "y": 1.0},
        "speed": {"percent": 50},
        "step": {"n": 1},
        "reset": {},
    }
    for op, fields in ops.items():
        rep = api.call(op, **fields)
        assert rep["ok"] is False, (op, rep)
        assert rep["error"]["kind"] == "replay", (op, rep)
        assert str(run_log) in rep["error"]["message"] and "nothing is sent to a robot" in rep["error"]["message"]
    assert api.ok("state")["t"] == states[k]["t"]  # nothing moved
    # play, run-stop (pauses the playback), and the Session is never stepped
    assert api.ok("replay_speed", speed=4)["speed"] == 4.0
    api.ok("resume")
    deadline = time.monotonic() + 60
    while api.ok("state")["t"] <= states[k]["t"] and time.monotonic() < deadline:
        time.sleep(0.05)
    assert api.ok("state")["t"] > states[k]["t"]
    assert api.ok("run_stop")["mode"] == "paused"
    assert replay_app.session.steps == 0 and replay_app.session.t == 0.0
    kinds = {m.kind for m in replay_app.timeline.marks()}
    assert {"event", "modification", "warning"} <= kinds  # the log's timeline


def test_open_log_takes_a_log_of_the_same_scenario_only(replay_app, run_log, tmp_path):
    other = tmp_path / "other.mcap"
    with McapLog(other) as lg:
        lg.write("/run", 0.0, {"scenario": "lab", "spec": "F[0,5](d_obj < 1)", "dt": 0.05})
        lg.write("/state", 0.0, {"state": {}, "tip": {}, "entities": {}, "held": None})
    with pytest.raises(RetaskError, match="a run of scenario 'lab', this console shows 'lab_far'"):
        replay_app.op_open_log(str(other))
    with pytest.raises(RetaskError, match="no such log file"):
        replay_app.op_open_log(str(tmp_path / "missing.mcap"))
    replay_app.op_seek(3.5)
    assert replay_app.op_open_log(str(run_log))["t"] == replay_app.replay.t_start


def test_cli_replay_of_a_missing_or_foreign_file_says_which(tmp_path, capsys):
    assert main(["--replay", str(tmp_path / "nope.mcap"), "--no-urdf", "--no-token"]) == 2
    assert f"--replay {tmp_path / 'nope.mcap'}: no such log file" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    assert main(["--replay", str(junk), "--no-urdf", "--no-token"]) == 2
    assert "not a retask run log" in capsys.readouterr().err


def test_cli_console_replays_a_sim_log_and_its_api_answers(run_log):
    """``retask console --replay run.mcap`` on a ``retask sim --log`` run: it starts, says nothing is sent to
    a robot, its API shows the logged run (seek to a logged state) and refuses an event."""
    src = ReplaySource(run_log)
    args = ["--replay", str(run_log), "--no-urdf", "--port", str(free_port()), "--api-port", str(free_port())]
    with console_process(args) as p:
        assert f"replaying {run_log}" in p.output and "nothing is sent to a robot" in p.output, p.output
        c = ApiClient(re.search(r"websocket API at (\S+)", p.output).group(1))
        try:
            assert c.ok("state")["t"] == src.t_start
            states = read_log(run_log)["/state"]
            k = max(i for i, s in enumerate(states) if s["t"] <= 2.0)
            assert c.ok("seek", t=2.0)["t"] == states[k]["t"]
            assert c.ok("state")["state"] == states[k]["state"]
            rep = c.call("event", name="pick")
            assert rep["ok"] is False and rep["error"]["kind"] == "replay", rep
        finally:
            c.close()


def test_live_console_has_no_seek(make_console):
    app = make_console(viser=False)
    with pytest.raises(RetaskError, match="not replaying a log"):
        app.op_seek(1.0)


def test_a_console_log_replays_its_first_run(make_console, tmp_path):
    """The console's own log (same Session logging, plus a /run record per Reset) opens too."""
    from sim2d.robot.scenario import load_scenario
    from sim2d.task.session import Session

    path = tmp_path / "console.mcap"
    lg = McapLog(path)
    app = make_console(session=Session(load_scenario(LAB_FAR), log=lg), viser=False)
    app.op_step(10)
    app.op_event("pick")
    app.op_step(10)
    app.op_reset()
    app.op_step(5)
    app.stop()
    lg.close()
    logged = read_log(path)
    assert len(logged["/run"]) == 2
    src = ReplaySource(path)
    assert src.runs == 2 and src.steps == 20  # the first run's 20 steps; the second is played on its own
    loop = ReplayLoop(src)
    loop.seek(src.time(12))
    assert loop.snapshot()["state"] == logged["/state"][12]["state"]
    assert "pick" in loop.snapshot()["events"]["declared"]
    assert [k for _, k, _, _ in src.marks].count("event") == 1


def test_the_scene_draws_the_rings_of_the_spec_running_at_the_replayed_time(run_log):
    from console.replay import ReplayTask
    from core.printer import format_spec

    logged = read_log(run_log)
    mod = next(m for m in logged["/modification"] if m["ok"])
    src = ReplaySource(run_log)
    session = replay_session(src)
    loop = ReplayLoop(src)
    task = ReplayTask(session, loop)
    loop.seek(mod["t"] - 0.5)
    before = task.task
    assert before.spec_text == session.task.spec_text == session.executor.spec_text
    loop.seek(mod["t"] + 0.5)
    after = task.task
    assert after is not before
    assert "F[0,45](d_obj < 1)" in format_spec(after.spec) and "F[0,45]" not in format_spec(before.spec)
    assert task.task is after  # built once per spec
    assert session.steps == 0


def test_the_replayed_rings_come_from_the_spec_alone_no_executor_is_built(run_log, monkeypatch):
    """Issue 20 §5: the rings of the replayed spec come from its abstraction (parse + prep), computed once
    per spec; reading them builds no Executor (Spot, a QP, a thread), before or after a modification."""
    from console.replay import ReplayTask
    from core import runtime
    from sim2d.task.session import spec_view, task_view

    logged = read_log(run_log)
    mod = next(m for m in logged["/modification"] if m["ok"])
    src = ReplaySource(run_log)
    session = replay_session(src)  # the replay console's own (idle) session: built before counting
    built: list[str] = []
    real_init = runtime.Executor.__init__

    def counting(self, *a, **k):
        built.append("executor")
        real_init(self, *a, **k)

    monkeypatch.setattr(runtime.Executor, "__init__", counting)
    loop = ReplayLoop(src)
    task = ReplayTask(session, loop)
    views = []
    for t in (src.t_start, mod["t"] - 0.5, mod["t"] + 0.5, src.t_end, mod["t"] - 0.5):
        loop.seek(t)
        views.append(task.task)
    assert built == []
    assert views[0] is views[1] is views[4] and views[2] is views[3] and views[2] is not views[1]
    monkeypatch.setattr(runtime.Executor, "__init__", real_init)
    # the same propositions, formulas and lets as an executor started on each spec would publish
    vocab = session.scenario.vocabulary
    for view in (views[0], views[2]):
        ex = runtime.Executor(view.spec, vocab, session.model, session.options)
        want = task_view(ex)
        assert view.spec_text == want.spec_text and view.props == want.props and view.props
        assert dict(view.lets) == dict(want.lets)
        assert spec_view(view.spec, vocab).props == view.props


def test_a_warning_shows_from_when_it_was_raised_until_a_modification(run_log):
    logged = read_log(run_log)
    mod = next(m for m in logged["/modification"] if m["ok"])
    warn = next(w for w in logged["/warning"] if 0.5 < w["raised_at"] < mod["t"])
    loop = ReplayLoop(ReplaySource(run_log))
    loop.seek(warn["raised_at"] - 0.2)
    assert warn not in loop.snapshot()["warnings"]
    loop.seek(warn["raised_at"] + 0.1)
    assert warn in loop.snapshot()["warnings"]
    loop.seek(mod["t"] + 0.1)
    assert warn not in loop.snapshot()["warnings"]


def test_phases_and_trail_show_the_log_at_the_seeked_time(run_log):
    """Issue 21 §4: at any seek time the snapshot's propositions are the logged ones (waiting, armed and met,
    so Phases agrees with the scene), and the trail is the logged path up to that time, not a straight line
    from where the scene last was."""
    from console.gui.text import obligation_tag
    from console.phases import build_lanes
    from console.replay import ReplayTask
    from core.parse import parse

    logged = read_log(run_log)
    states, obs = logged["/state"], logged["/obligations"]
    src = ReplaySource(run_log)
    session = replay_session(src)
    loop = ReplayLoop(src)
    task = ReplayTask(session, loop)
    k = len(states) - 1
    loop.seek(states[k]["t"])
    snap = loop.snapshot()
    assert snap["props"] == obs[k]["active"] + obs[k]["inactive"]
    armed = [p for p in snap["props"] if p.get("armed_at") is not None]
    assert armed, "no proposition armed at the end of the run"
    lanes = build_lanes(parse(snap["spec"], session.scenario.vocabulary).formula, snap["props"], snap["t"],
                        obligation_tag)
    assert any(n.state != "waiting" for lane in lanes for n in lane.nodes)
    # the trail: logged positions only, from the first step to the one shown, with the path's turns in it
    path = [(s["state"]["x"], s["state"]["y"]) for s in states[: k + 1]]
    trail = task.trail
    assert trail[0] == path[0] and set(trail) <= set(path) and len(trail) > 2
    assert math.hypot(trail[-1][0] - path[-1][0], trail[-1][1] - path[-1][1]) <= 0.03 + 1e-9
    # seeking back and forward again rebuilds it to the time shown
    mid = k // 2
    loop.seek(states[mid]["t"])
    back = task.trail
    assert set(back) <= set(path[: mid + 1]) and len(back) < len(trail)
    loop.seek(states[k]["t"])
    assert task.trail == trail


def _reset_log(make_console, path: Path) -> None:
    """A console log with Resets: run 1 of 20 steps, run 2 empty (two Resets in a row), run 3 of 5, run 4 of 7."""
    from sim2d.robot.scenario import load_scenario
    from sim2d.task.session import Session

    lg = McapLog(path)
    app = make_console(session=Session(load_scenario(LAB_FAR), log=lg), viser=False)
    app.op_step(10)
    app.op_event("pick")
    app.op_step(10)
    app.op_reset()
    app.op_reset()
    app.op_step(5)
    app.op_reset()
    app.op_event("pick")
    app.op_step(7)
    app.stop()
    lg.close()


def test_the_runs_of_a_console_log_follow_each_other_on_its_time_axis(make_console, tmp_path):
    """Issue 21 §4: never two records of different runs at the same log time (Foxglove drew the runs on top
    of each other); each run keeps its own task time in its payloads, and the monitor judges the last one."""
    from mcap.reader import make_reader

    from sim2d.task.mcap_log import iter_log
    from sim2d.task.monitor import MONITOR_TOPICS, check_file, check_records

    path = tmp_path / "resets.mcap"
    _reset_log(make_console, path)
    runs: list[list[tuple[str, int]]] = []
    with open(path, "rb") as f:  # every channel in file order, the Foxglove /tf and /scene too
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic == "/run":
                runs.append([])
            runs[-1].append((channel.topic, message.log_time))
    assert len(runs) == 4
    assert {"/tf", "/state"} <= {topic for topic, _ in runs[0]}
    for before, after in zip(runs, runs[1:], strict=False):
        assert max(ns for _, ns in before) < min(ns for _, ns in after)
    logged = list(iter_log(path))
    starts = [i for i, (topic, _, _) in enumerate(logged) if topic == "/run"]
    first_state = [next(m for topic, _, m in logged[i:] if topic == "/state") for i in starts[2:]]
    assert [m["t"] for m in first_state] == [0.0, 0.0]  # task time from 0 in every run
    last = [(topic, m) for topic, _, m in logged[starts[-1]:] if topic in MONITOR_TOPICS]
    assert check_file(str(path)).to_dict() == check_records(last).to_dict()


def test_replay_plays_the_run_the_operator_picks(make_console, api_client, tmp_path):
    path = tmp_path / "resets.mcap"
    _reset_log(make_console, path)
    logged = read_log(path)
    states = logged["/state"]
    by_run = [states[:20], [], states[20:25], states[25:]]
    src = ReplaySource(path)
    assert (src.runs, src.shown, src.steps, src.run_steps) == (4, 1, 20, [20, 0, 5, 7])
    third = ReplaySource(path, run=3)
    assert third.shown == 3 and third.steps == 5 and third.t_end == by_run[2][-1]["t"]
    assert [third.snapshot(i)["state"] for i in range(5)] == [s["state"] for s in by_run[2]]
    with pytest.raises(RetaskError, match="no run 2 with control steps"):
        ReplaySource(path, run=2)
    app = ConsoleApp(replay_session(src), port=free_port(), api_port=free_port(), viser=False, paused=True,
                     replay=src)
    app.start()
    try:
        api = api_client(app)
        r = api.ok("seek", t=1e6, run=4)
        assert (r["run"], r["runs"], r["t"], r["t_end"]) == (4, 4, by_run[3][-1]["t"], by_run[3][-1]["t"])
        st = api.ok("state")
        assert st["state"] == by_run[3][-1]["state"] and st["replay"]["run"] == 4
        assert [e["name"] for e in app.replay.events] == ["pick"]  # run 4's own event, not run 1's
        assert [k for _, k, _, _ in app.replay.marks].count("event") == 1
        api.ok("seek", t=0.0, run=3)
        assert app.replay.events == [] and api.ok("state")["replay"]["t_end"] == by_run[2][-1]["t"]
        for bad in ({"run": 2}, {"run": 9}, {"run": "2"}, {"run": 0}):
            rep = api.call("seek", t=0.0, **bad)
            assert rep["ok"] is False and rep["error"]["kind"] == "bad_request", (bad, rep)
        assert api.ok("state")["replay"]["run"] == 3  # a refused pick leaves the run shown
        assert app.session.steps == 0
    finally:
        app.stop()
