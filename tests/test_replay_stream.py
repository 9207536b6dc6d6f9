"""Issue 19 §3: opening a log never touches the live robot. A log is read by streaming with an index per
chunk (bounded memory, bounded decompression), a log opened from a live console plays in a process of its
own, bad records are refused naming the file and the byte, a crafted /run cannot name a scenario file, and
every rotated file starts with its own /run."""

from __future__ import annotations

import json
import threading
import time
import tracemalloc

import pytest
from conftest import LAB

import console.replay as replay_mod
import sim2d.task.mcap_log as mcap_log
from console.replay import ReplayLoop, ReplaySource
from console.startup import replay_session
from core.errors import RetaskError
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import MAX_CHUNK_BYTES, MAX_MESSAGE_BYTES, McapLog, part_path, read_log
from sim2d.task.monitor import check_file
from sim2d.task.session import Session

PAD = 2000
"""Bytes of padding per record: the big log is ~100 MB of JSON in a few MB of file (as in the report)."""
BIG_STEPS = 15_000


def _run_record() -> dict:
    sc = load_scenario(LAB)
    return {"scenario": sc.name, "path": sc.path, "spec": sc.spec_text, "vocabulary": sc.vocabulary.to_dict(),
            "dt": 0.05}


def _state(k: int) -> dict:
    return {"state": {"x": 0.001 * k, "y": 0.0, "theta": 0.0, "d": 0.3, "z": 0.8, "beta": 1.0},
            "tip": {"x": 0.0, "y": 0.0, "z": 0.8}, "entities": {"obj1": [1.0, 1.0, 0.8]}, "held": None,
            "pad": "s" * PAD}


def write_big_log(path, steps: int = BIG_STEPS) -> int:
    """A console-like log of ``steps`` control steps; returns the JSON bytes written."""
    lg = McapLog(path)
    lg.write("/run", 0.0, _run_record())
    size = 0
    for k in range(steps):
        t = k * 0.05
        recs = (("/state", _state(k)),
                ("/control", {"u": {"v": 0.1}, "v": 0.1, "w": 0.0, "qp_status": "solved", "pad": "c" * PAD}),
                ("/obligations", {"active": [{"name": "p0", "text": "F[0,30](d_obj < 1)", "robustness": -k,
                                              "deadline": 30.0, "t": t}], "pad": "o" * PAD}))
        for topic, payload in recs:
            lg.write(topic, t, payload)
            size += len(json.dumps(payload)) + 10
        if k % 500 == 0:
            lg.write("/event", t, {"name": "pick", "value": None})
    lg.close()
    return size


@pytest.fixture(scope="module")
def big_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("big") / "big.mcap"
    json_bytes = write_big_log(path)
    assert json_bytes > 80e6 and path.stat().st_size < json_bytes / 5
    return path


# ---------------------------------------------------------------------------------------------- streaming


def test_a_large_log_opens_and_seeks_in_bounded_memory(big_log):
    tracemalloc.start()
    try:
        src = ReplaySource(big_log)
        loop = ReplayLoop(src)
        for k in (0, 1, 777, BIG_STEPS // 2, BIG_STEPS - 2, BIG_STEPS - 1):
            loop.seek(k * 0.05)
            snap = loop.snapshot()
            assert snap["t"] == pytest.approx(k * 0.05) and snap["state"]["x"] == pytest.approx(0.001 * k)
            assert snap["steps"] == k
            # the slack plot's window: the last 60 s of the logged obligations, up to the step shown
            assert loop.plot_t[-1] == pytest.approx(k * 0.05)
            assert len(loop.plot_t) == min(k + 1, loop.plot_t.maxlen)
            assert [r for _t, _s, r in loop.plot_props["p0"]][-1] == -k
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert src.steps == BIG_STEPS and src.t_end == pytest.approx((BIG_STEPS - 1) * 0.05)
    assert len(src.events) == BIG_STEPS // 500
    # Why: the whole log was held (100 MB of JSON took 577 MB); now an index and a few chunks
    assert peak < 60e6, f"opening and seeking a ~100 MB JSON log peaked at {peak / 1e6:.0f} MB"


def test_every_step_of_a_streamed_log_matches_the_file(tmp_path):
    """Steps whose /control and /obligations fall in the next chunk are matched too (small chunks)."""
    path = tmp_path / "small.mcap"
    lg = McapLog(path, chunk_size=700)
    lg.write("/run", 0.0, _run_record())
    for k in range(60):
        lg.write("/state", k * 0.05, {**_state(k), "pad": ""})
        lg.write("/control", k * 0.05, {"u": {}, "v": float(k), "w": 0.0})
        lg.write("/obligations", k * 0.05, {"active": [{"name": "p", "robustness": float(k)}]})
    lg.close()
    src = ReplaySource(path)
    assert src.steps == 60 and len(src._refs) > 10
    for k in range(60):
        s, c, ob = src.step(k)
        assert (s["state"]["x"], c["v"], ob["active"][0]["robustness"]) == (pytest.approx(0.001 * k), k, k)
        assert src.index(k * 0.05 + 0.01) == k
    got = list(src.obligations_between(5, 50))
    assert [round(t / 0.05) for t, _ in got] == list(range(5, 50))
    assert [ob["active"][0]["robustness"] for _, ob in got] == list(range(5, 50))


def _one_message_log(path, payload: dict | None = None, data: bytes | None = None) -> None:
    lg = McapLog(path)
    lg.write("/run", 0.0, _run_record())
    lg.write("/state", 0.0, _state(0))
    if data is None:
        lg.write("/state", 0.05, payload)
    else:
        lg._add(False, "/state", lg.log_time_ns(0.05), data)
    lg.close()


def test_an_oversized_message_is_refused_naming_the_file_and_byte_in_bounded_memory(tmp_path):
    big = tmp_path / "big_message.mcap"
    _one_message_log(big, {**_state(1), "pad": "x" * (MAX_MESSAGE_BYTES + 10)})
    huge = tmp_path / "huge_message.mcap"  # 64 MB of one message in a file of a few KB (the report's)
    _one_message_log(huge, {**_state(1), "pad": "x" * (64 << 20)})
    assert huge.stat().st_size < 1 << 20
    for path, what in ((big, f"over the {MAX_MESSAGE_BYTES}-byte limit"),
                       (huge, f"uncompressed, over the {MAX_CHUNK_BYTES}-byte limit")):
        tracemalloc.start()
        try:
            with pytest.raises(RetaskError) as e:
                ReplaySource(path)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert e.value.kind == "bad_log" and str(path) in e.value.message and "byte " in e.value.message
        assert what in e.value.message, e.value.message
        assert peak < 3 * MAX_MESSAGE_BYTES + (8 << 20), f"{path.name}: refusing it took {peak / 1e6:.0f} MB"
        with pytest.raises(RetaskError, match=what):  # the monitor reads through the same bounded reader
            check_file(str(path))


@pytest.mark.parametrize("data, problem", [
    (b"[" * 200_000 + b"]" * 200_000, "nested too deeply"),  # was RecursionError: 'internal'
    (b"\xff\xfe not json", "not JSON"),  # was ValueError: 'internal'
    (b"[1, 2]", "not a JSON object"),
    (b'{"state": {}}', "no finite number 't'"),
    (b'{"t": "soon"}', "no finite number 't'"),
])
def test_a_malformed_message_is_a_located_error_not_internal(tmp_path, data, problem):
    path = tmp_path / "bad.mcap"
    _one_message_log(path, data=data)
    with pytest.raises(RetaskError) as e:
        ReplaySource(path)
    assert e.value.kind == "bad_log" and problem in e.value.message
    assert e.value.message.startswith(f"{path}: /state message at log time ")


def test_bad_logs_reach_api_clients_as_located_errors(make_console, api_client, tmp_path):
    app = make_console(LAB, viser=False)
    api = api_client(app)
    bad = tmp_path / "deep.mcap"
    _one_message_log(bad, data=b"[" * 200_000)  # was RecursionError in the console: 'internal'
    err = api.call("open_replay", path=str(bad))["error"]
    assert err["kind"] == "bad_log" and str(bad) in err["message"] and "nested too deeply" in err["message"]
    assert api.ok("state")["console"]["mode"] == "paused" and app.replay_app is None


# ---------------------------------------------------------------------------------------------- the live console


def test_the_live_loop_keeps_stepping_while_a_large_log_opens_in_a_process_of_its_own(make_console, big_log,
                                                                                     monkeypatch):
    opened_here: list[str] = []
    real_init = mcap_log.LogReader.__init__

    def spy(self, path):
        opened_here.append(str(path))
        real_init(self, path)

    monkeypatch.setattr(mcap_log.LogReader, "__init__", spy)
    app = make_console(LAB, viser=False, paused=False)
    s0 = app.loop.steps
    out: dict = {}

    def open_it():
        try:
            out["reply"] = app.op_open_replay(str(big_log))
        except BaseException as e:  # noqa: BLE001 - handed to the test
            out["error"] = e

    th = threading.Thread(target=open_it)
    th.start()
    seen_while_opening = []
    deadline = time.monotonic() + 180
    while th.is_alive() and time.monotonic() < deadline:
        seen_while_opening.append(app.loop.steps)
        time.sleep(0.05)
    th.join(60)
    assert "reply" in out, out.get("error")
    child = app.replay_app
    assert child is not None and child.alive and child.proc.pid
    assert opened_here == []  # the live console's process never read the log
    # the loop stepped on while the replay started (its step count kept rising: nothing held it)
    assert seen_while_opening and max(seen_while_opening) > s0
    assert out["reply"]["runs"] == 1 and out["reply"]["t_end"] == pytest.approx((BIG_STEPS - 1) * 0.05, abs=1e-3)
    s1 = app.loop.steps
    deadline = time.monotonic() + 90
    while app.loop.steps < s1 + 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert app.loop.steps >= s1 + 5
    assert app.close_replay() and not child.alive


def test_a_log_that_fails_to_open_in_its_process_says_why(make_console, tmp_path):
    app = make_console(LAB, viser=False)
    bad = tmp_path / "huge.mcap"
    _one_message_log(bad, {**_state(1), "pad": "x" * (MAX_MESSAGE_BYTES + 10)})
    with pytest.raises(RetaskError) as e:
        app.op_open_replay(str(bad))
    assert e.value.kind == "bad_log" and str(bad) in e.value.message and "byte " in e.value.message
    assert app.replay_app is None


def test_a_replay_process_ends_when_the_console_that_started_it_is_gone(tmp_path):
    log = tmp_path / "small.mcap"
    _one_message_log(log, {**_state(1), "pad": ""})
    from conftest import free_port

    child = replay_mod.ReplayProcess(str(log), host="127.0.0.1", port=free_port(), api_port=free_port(),
                                     token=None, urdf=False).start()
    try:
        assert child.alive and child.url and child.api_url
        child.proc.stdin.close()  # what the parent's death does to the pipe only it held
        child.proc.wait(90)
        assert not child.alive
    finally:
        child.stop()


def test_replay_process_reaches_the_child_with_the_token_in_its_environment_only(monkeypatch):
    p = replay_mod.ReplayProcess("x.mcap", host="127.0.0.1", port=1, api_port=2, token="s3cret")
    cmd, env = p._command()
    assert "s3cret" not in " ".join(cmd) and env["RETASK_TOKEN"] == "s3cret" and "--no-token" not in cmd
    monkeypatch.setenv("RETASK_TOKEN", "other")
    cmd, env = replay_mod.ReplayProcess("x.mcap", host="127.0.0.1", port=1, api_port=2, token=None)._command()
    assert "--no-token" in cmd and "RETASK_TOKEN" not in env


# ---------------------------------------------------------------------------------------------- the /run record


def test_a_crafted_run_record_cannot_name_a_scenario_file(tmp_path):
    secret_dir = tmp_path / "elsewhere"
    secret_dir.mkdir()
    secret = secret_dir / "secret.toml"
    secret.write_text('[vault]\npassword_hint = "hunter2"\n', encoding="utf-8")
    logs = tmp_path / "runs"
    logs.mkdir()
    path = logs / "crafted.mcap"
    lg = McapLog(path)
    lg.write("/run", 0.0, {**_run_record(), "scenario": "not-built-in", "path": str(secret)})
    lg.write("/state", 0.0, _state(0))
    lg.close()
    src = ReplaySource(path)
    with pytest.raises(RetaskError) as e:
        replay_session(src)
    msg = e.value.message
    assert "neither built in nor a file beside the log" in msg
    assert "vault" not in msg and "password" not in msg and "hunter2" not in msg and str(secret) not in msg
    # the same file name beside the log is the owner's: that one is used (and checked as a scenario)
    spec_file = (LAB.parent.parent / "specs" / "collect.stl").resolve()
    text = LAB.read_text(encoding="utf-8").replace('"../specs/collect.stl"', json.dumps(str(spec_file)))
    (logs / "secret.toml").write_text(text, encoding="utf-8")
    assert replay_session(src).scenario.path == str(logs / "secret.toml")


# ---------------------------------------------------------------------------------------------- rotated files


def test_every_rotated_file_judges_and_replays_alone(tmp_path):
    path = tmp_path / "run.mcap"
    session = Session(load_scenario(LAB), log=McapLog(path, max_bytes=40_000))
    session.event("pick")
    session.step(40)
    spec = session.executor.spec_text
    edited = spec.replace("F[0,30](d_obj < 1)", "F[0,45](d_obj < 1)", 1)
    assert edited != spec
    session.modify(edited)
    while len(session.log.paths) < 3:
        session.step(20)
    session.log.close()
    assert session.log.paths[1] == part_path(path, 1)
    for n, part in enumerate(session.log.paths):
        runs = read_log(part)["/run"]
        assert len(runs) == 1 and runs[0]["scenario"] == "lab"
        if n:
            assert runs[0]["part"] == n and runs[0]["previous"] == session.log.paths[n - 1]
            assert runs[0]["spec"] == session.executor.spec_text  # the spec running when the part began
        result = check_file(part)  # was: "the log has no /run record" for every part after the first
        assert result.satisfied_so_far in (True, False)
        assert bool(result.obligations) == (n == 0)  # pick rose in the first file: its instance is judged there
        src = ReplaySource(part)
        assert src.steps > 0 and src.runs == 1
        assert replay_session(src).scenario.name == "lab"
