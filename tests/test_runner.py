"""``retask sim``: scripts, the JSON summary, exit codes, the MCAP log and the independent trace monitor."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.errors import RetaskError
from core.parse import parse
from core.vocabulary import Vocabulary
from sim2d.task.mcap_log import McapLog, read_log
from sim2d.task.monitor import Trace, check
from sim2d.task.runner import load_script, main, run

ROOT = Path(__file__).resolve().parents[1]
LAB = str(ROOT / "static" / "scenarios" / "lab.toml")

PICK_SCRIPT = """
spec = "G(pick -> F[0,30](d_obj < 1))"
until = 12.0
[[action]]
t = 1.0
event = "pick"
[[action]]
t = 2.0
modify = "G(pick -> F[0,45](d_obj < 1))"
[[action]]
t = 3.0
move = {entity = "dep2", x = 10.0, y = 1.0}
[[action]]
t = 4.0
event = {name = "pick", value = true}
"""


def script(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------- scripts


def test_script_loads_in_time_order(tmp_path):
    sc = load_script(script(tmp_path, PICK_SCRIPT))
    assert sc.until == 12.0
    assert [(a.t, a.kind) for a in sc.actions] == [(1.0, "event"), (2.0, "modify"), (3.0, "move"), (4.0, "event")]
    assert sc.actions[0].value is None and sc.actions[3].value is True
    assert sc.actions[2].name == "dep2" and sc.actions[2].x == 10.0


@pytest.mark.parametrize(
    "text,where",
    [
        ("[[action]]\nevent = 'pick'", "action[0].t: missing key"),
        ("[[action]]\nt = 1\nevent = 'pick'\nmodify = 'x'", "action[0]: expected exactly one"),
        ("[[action]]\nt = 1\nevent = {name = 'pick', value = 3}", "action[0].event.value"),
        ("[[action]]\nt = 1\nmove = {entity = 'dep2', x = 1}", "action[0].move"),
        ("[[action]]\nt = 1\nmove = {entity = 'dep2', x = 1, y = 'a'}", "action[0].move.y"),
        ("[[action]]\nt = -1\nevent = 'pick'", "action[0].t: must be >= 0"),
        ("[[action]]\nt = 1\nevent = 'pick'\ncolour = 1", "action[0].colour: unknown key"),
        ("until = 'soon'", "until: expected a number, got str 'soon'"),
        ("until = 0", "until: expected 0 < until"),
        ("speed = 3", "speed: unknown key"),
        ("robot = {w = 1}", "robot.w: unknown key"),
        ("spec = 3", "spec: expected spec text"),
        ("[[action", "not valid TOML"),
    ],
)
def test_script_errors_name_file_and_key(tmp_path, text, where):
    p = script(tmp_path, text)
    with pytest.raises(RetaskError) as e:
        load_script(p)
    assert str(p) in e.value.message and where in e.value.message, e.value.message


# ---------------------------------------------------------------- the runner


def test_json_summary_has_the_issue_keys(tmp_path, capsys):
    p = script(tmp_path, PICK_SCRIPT)
    rc = main([LAB, "--script", str(p), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1  # 12 s is not enough for the pick obligation: pending -> not satisfied
    for k in ("satisfied", "obligations", "warnings", "feedback", "modifications", "step_ms", "final"):
        assert k in out
    ob, ob2 = out["obligations"]
    assert {"prop", "armed_at", "deadline", "met_at"} <= set(ob)
    assert ob["prop"] == "F[0,45](d_obj < 1)" and ob["armed_at"] == pytest.approx(1.0)
    # the latched pick at 4 s arms a second instance; the first one (due at 46 s) is still open and binds
    assert ob["deadline"] == pytest.approx(46.0) and ob["status"] == "pending"
    assert ob2["armed_at"] == pytest.approx(4.0) and ob2["status"] == "pending"
    assert out["modifications"][0]["kinds"] == ["timing"] and "total" in out["modifications"][0]["ms"]
    assert out["feedback"][0]["kind"] == "applied"
    assert set(out["step_ms"]) >= {"median", "p99"} and out["step_ms"]["median"] > 0
    assert out["final"]["entities"]["dep2"]["x"] == 10.0
    assert out["satisfied"] is False and out["final"]["t"] == pytest.approx(12.05)


def test_text_summary_and_until(tmp_path, capsys):
    rc = main([LAB, "--script", str(script(tmp_path, PICK_SCRIPT)), "--until", "3"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "satisfied: NO" in out and "modification t=2.00 timing" in out and "step ms" in out


def test_spec_flag_overrides(tmp_path, capsys):
    spec = tmp_path / "s.stl"
    spec.write_text("F[0,5](d < 0.5)\n")
    rc = main([LAB, "--spec", str(spec), "--until", "6", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["satisfied"] is True
    assert out["obligations"][0]["met_at"] is not None
    assert out["final"]["spec"].startswith("F[0,5]")


def test_bad_inputs_exit_2(tmp_path, capsys):
    assert main([str(tmp_path / "none.toml")]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    bad = tmp_path / "bad.stl"
    bad.write_text("G(pick -> F[0,30](d_obj <))\n")
    assert main([LAB, "--spec", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.stl:1:" in err and "^" in err
    assert main([LAB, "--spec", str(bad), "--json"]) == 2
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and out["error"]["line"] == 1
    assert main([LAB, "--until", "-1"]) == 2
    assert main([LAB, "--bogus"]) == 2


def test_bad_action_is_reported_not_fatal(tmp_path, capsys):
    p = script(tmp_path, "until = 1\n[[action]]\nt = 0.5\nmove = {entity = 'dep2', x = 99, y = 1}\n")
    sm = run(LAB, script=p)
    assert sm["action_errors"] and "outside the arena" in sm["action_errors"][0]["error"]


def test_mcap_log_round_trip(tmp_path):
    log = tmp_path / "run.mcap"
    sm = run(LAB, script=script(tmp_path, PICK_SCRIPT), log_path=str(log))
    msgs = read_log(log)
    n = sm["step_ms"]["n"]
    assert len(msgs["/state"]) == n and len(msgs["/control"]) == n and len(msgs["/obligations"]) == n
    assert [e["name"] for e in msgs["/event"]] == ["pick", "pick"]
    assert msgs["/modification"][0]["kinds"] == ["timing"]
    assert msgs["/feedback"][0]["kind"] == "applied"
    assert msgs["/move"][0]["entity"] == "dep2"
    st = msgs["/state"][25]
    assert st["t"] == pytest.approx(1.25) and set(st["state"]) == {"x", "y", "theta", "d", "z", "beta"}
    assert "pick" in msgs["/state"][20]["events"] and "pick" not in msgs["/state"][21]["events"]
    # the trace rebuilt from the log gives the same verdicts as the runner's in-memory trace
    vocab = __import__("sim2d.robot.scenario", fromlist=["load_scenario"]).load_scenario(LAB).vocabulary
    tr = Trace.from_records(msgs["/state"], vocab.state)
    res = check(parse(sm["final"]["spec"], vocab), vocab, tr)
    assert [o.to_dict() for o in res.obligations] == sm["obligations"]


def test_mcap_crash_loses_at_most_the_last_chunk(tmp_path):
    p = tmp_path / "crash.mcap"
    log = McapLog(p, chunk_size=4096)
    for i in range(3000):
        log.write("/state", i * 0.05, {"state": {"x": float(i)}, "entities": {}})
    # no close(): the process "crashed"; what reached the file is readable
    got = read_log(p)["/state"]
    assert 2500 < len(got) < 3000
    assert [m["state"]["x"] for m in got] == [float(i) for i in range(len(got))]
    # a file cut in the middle of a chunk
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert 0 < len(read_log(cut)["/state"]) <= len(got)
    with pytest.raises(RetaskError):
        log.write("/nope", 0.0, {})
    log.close()
    assert len(read_log(p)["/state"]) == 3000


# ---------------------------------------------------------------- the independent monitor


VOC = Vocabulary(state=("x", "y"), entities=(("g", ("x", "y", "z")),), events=("e",))


def trace(xs, events=None, dt=1.0):
    xs = np.asarray(xs, float)
    n = len(xs)
    t = np.arange(n) * dt
    x = np.stack([xs, np.zeros(n)], axis=1)
    ents = {"g": {"x": np.full(n, 5.0), "y": np.zeros(n), "z": np.zeros(n)}}
    ev = {"e": np.zeros(n, bool)}
    for i in events or ():
        ev["e"][i] = True
    return Trace(t, x, ("x", "y"), ents, ev)


def verdict(spec, tr):
    return check(parse(spec, VOC), VOC, tr)


def test_monitor_eventually_window():
    tr = trace([0, 1, 2, 3, 4, 5, 5, 5])
    r = verdict("F[0,10](dist(g) < 1.5)", tr)  # dist < 1.5 from x = 4 (t = 4); window open to 10 > 7
    assert r.satisfied and r.obligations[0].met_at == 4.0
    r = verdict("F[0,3](dist(g) < 1.5)", tr)
    assert not r.satisfied and r.obligations[0].status == "violated" and r.obligations[0].violated_at == 3.0
    r = verdict("F[5,20](x < 1)", tr)
    assert not r.satisfied and r.obligations[0].status == "pending"


def test_monitor_always_and_until():
    tr = trace([0, 1, 2, 3, 4, 5])
    assert verdict("G[0,3](x < 3.5)", tr).satisfied
    r = verdict("G[0,5](x < 3.5)", tr)
    assert not r.satisfied and r.obligations[0].violated_at == 4.0
    assert verdict("G[0,100](x > -1)", tr).satisfied  # pending G holds so far
    assert verdict("(x < 10) U[0,5] (x > 2.5)", tr).obligations[0].met_at == 3.0
    r = verdict("(x < 1.5) U[0,5] (x > 2.5)", tr)  # left fails at t = 2 before the right holds
    assert not r.satisfied and r.obligations[0].violated_at == 2.0


def test_monitor_trigger_rising_edges_and_or():
    tr = trace([0, 0, 1, 2, 3, 4, 5, 5, 5, 5], events=[1, 2, 6])
    r = verdict("G(e -> F[0,3](x > 2.5))", tr)
    # rising edges at t = 1 (held through 2) and t = 6
    assert [o.armed_at for o in r.obligations] == [1.0, 6.0]
    assert [o.met_at for o in r.obligations] == [4.0, 6.0] and r.satisfied
    r = verdict("G(e -> F[0,2](x > 2.5))", tr)
    assert not r.satisfied
    r = verdict("F[0,2](x > 2.5) | F[0,9](x > 4.5)", tr)
    assert r.satisfied and r.branches == (("0", False), ("1", True))
    r = verdict("G(x > 0.5 -> F[0,20](x > 100))", tr)
    assert not r.satisfied and r.obligations[0].status == "pending"


def test_monitor_bearing_and_lets():
    voc = Vocabulary(
        state=("x", "y", "theta"), heading="theta", entities=(("g", ("x", "y", "z")),), lets=(("b", "bearing(g)"),)
    )
    n = 3
    tr = Trace(
        np.arange(n) * 1.0,
        np.array([[0, 0, 0.0], [0, 0, np.pi / 2], [0, 0, -np.pi / 2]]),
        ("x", "y", "theta"),
        {"g": {"x": np.zeros(n), "y": np.full(n, 2.0), "z": np.zeros(n)}},
    )
    # the entity is at +y: bearing = |theta - pi/2 + pi/2| = |theta|
    r = check(parse("G[0,0](b < 0.01) & F[0,2](b > 1.5)", voc), voc, tr)
    assert r.satisfied
