"""The console's JSON websocket API (docs/api.md), end to end on the real Session and lab scenario.

Every op gets a reply; bad input (malformed JSON, missing ids, unknown ops, wrong types, oversized frames,
floods) gets an error reply or — for frames above the transport cap — a clean close of that client only;
the connection, the other clients and the task carry on. Then demonstrations 1 and 3 of issue 5 and the
"no longer relevant" feedback are driven through the websocket alone.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time

import pytest
from conftest import LAB, ROOT, ApiClient, FakeClock

from console.api import RATE_BURST, RATE_MESSAGE, RATE_PER_S

LAB_FAR = ROOT / "static" / "scenarios" / "lab_far.toml"
TOKEN = "tok-3f9a-operator"


@pytest.fixture(scope="module")
def app(make_console_module):
    """One console (paused, primitives) for the generic op tests; tests reset it as they need."""
    return make_console_module(LAB)


@pytest.fixture
def c(app, api_client):
    client = api_client(app)
    client.ok("pause")
    return client


def _prop(state: dict, fragment: str) -> dict | None:
    for p in state.get("props") or []:
        if fragment in str(p.get("text")):
            return p
    return None


# ---------------------------------------------------------------------------------------------- every op


def test_ping_state_and_shape(c):
    assert c.ok("ping") == {"pong": True}
    st = c.ok("state")
    for key in ("t", "state", "entities", "spec", "events", "active", "warnings", "feedback", "console"):
        assert key in st, key
    assert st["console"]["mode"] == "paused"
    assert set(st["state"]) >= {"x", "y", "theta", "d", "z", "beta"}
    assert {"obj1", "dep1", "cone1"} <= set(st["entities"])
    assert "pick" in st["events"]["declared"]
    assert "F[0,30]" in st["spec"].replace(" ", "")


def test_pause_step_resume_reset(c, app):
    c.ok("reset")
    st0 = c.ok("state")
    assert st0["t"] == 0 and st0["console"]["mode"] == "paused"
    r = c.ok("step", n=10)
    assert r["mode"] == "paused" and r["steps"] == 10
    assert math.isclose(r["t"], 10 * app.loop.dt, abs_tol=1e-9)
    assert "qp_status" in r["last"]
    assert c.ok("resume")["mode"] == "running"
    rep = c.call("step", n=1)  # not while running
    assert rep["ok"] is False and rep["error"]["kind"] == "state"
    deadline = time.monotonic() + 60
    while c.ok("state")["t"] <= r["t"] and time.monotonic() < deadline:
        pass
    assert c.ok("state")["t"] > r["t"]  # the real-time loop advanced
    assert c.ok("pause")["mode"] == "paused"
    t_paused = c.ok("state")["t"]
    one = c.ok("step", n=1)  # paused: the one step is the only one since the pause
    assert math.isclose(one["t"], t_paused + app.loop.dt, abs_tol=1e-9) and one["steps"] == 1
    res = c.ok("reset")
    assert res["mode"] == "paused" and res["t"] == 0


def test_run_stop_latches_until_resume(c):
    c.ok("reset")
    r = c.ok("run_stop", reason="test: person in the lab")
    assert r["mode"] == "run-stopped" and "person" in r["run_stop_reason"]
    rep = c.call("step", n=1)
    assert not rep["ok"] and rep["error"]["kind"] == "state"
    assert c.ok("state")["console"]["mode"] == "run-stopped"
    assert c.ok("resume")["mode"] == "running"
    c.ok("pause")


def test_step_is_deterministic(c):
    def run():
        c.ok("reset")
        c.ok("event", name="pick")
        c.ok("step", n=60)
        return c.ok("state")["state"]

    assert run() == run()


def test_event_arms_the_pick_obligation(c):
    c.ok("reset")
    assert _prop(c.ok("state"), "d_obj < 1") is None or _prop(c.ok("state"), "d_obj < 1")["armed_at"] is None
    r = c.ok("event", name="pick")
    assert r["event"] == "pick" and r["value"] is None
    c.ok("step", n=2)
    st = c.ok("state")
    p = _prop(st, "d_obj < 1")
    assert p is not None and p["armed_at"] is not None, st["props"]
    assert any("d_obj < 1" in a["text"] for a in st["active"])
    x0 = st["state"]["x"]
    c.ok("step", n=20)
    assert c.ok("state")["state"]["x"] < x0  # heading for obj1 (to the left)
    # latch on and off
    assert c.ok("event", name="pick", value=True)["value"] is True
    assert "pick" in c.ok("state")["events"]["latched"]
    c.ok("event", name="pick", value=False)
    assert "pick" not in c.ok("state")["events"]["latched"]
    rep = c.call("event", name="no_such_event")
    assert not rep["ok"] and "no_such_event" in rep["error"]["message"]


def test_speed_limit_scales_the_velocity_bounds_the_qp_uses(c):
    """At 30 % the commanded base/joint velocities stay within 30 % of the model's bounds and the robot
    covers less ground in the same steps; the limit survives a reset; bad values are refused by field."""
    from sim2d.robot.stretch import CONTROL_NAMES, StretchModel

    def drive() -> tuple[float, float]:
        c.ok("reset")
        c.ok("event", name="pick")
        top = 0.0
        for _ in range(8):
            c.ok("step", n=5)
            st = c.ok("state")
            top = max(top, max(abs(st["u"][n]) / b for n, b in bounds.items() if b > 0))
        return st["state"]["x"], top

    bounds = dict(zip(CONTROL_NAMES, StretchModel().u_max, strict=True))
    try:
        x0 = c.ok("state")["state"]["x"]
        x_full, top_full = drive()
        assert c.ok("speed", percent=30) == {"speed_percent": 30.0, "speed_scale": 0.3}
        x_slow, top_slow = drive()  # drive() resets: the limit is kept
        assert c.ok("state")["speed_scale"] == 0.3
        assert top_full > 0.5, top_full
        assert top_slow <= 0.3 + 1e-6, top_slow
        assert abs(x_slow - x0) < abs(x_full - x0), (x0, x_slow, x_full)
        for bad in (5, 101, "fast", None, True, -3):
            rep = c.call("speed", percent=bad)
            assert not rep["ok"] and "percent" in rep["error"]["message"], (bad, rep)
        assert not c.call("speed")["ok"]
        assert c.ok("state")["speed_scale"] == 0.3
    finally:
        c.ok("speed", percent=100)
        c.ok("reset")


def test_move(c):
    c.ok("reset")
    e0 = c.ok("state")["entities"]["dep2"]
    x, y = round(e0["x"] - 1.0, 3), round(e0["y"] + 0.5, 3)
    r = c.ok("move", entity="dep2", x=x, y=y)
    assert r == {"entity": "dep2", "x": x, "y": y}
    e = c.ok("state")["entities"]["dep2"]
    assert (e["x"], e["y"]) == (x, y)
    for bad in (
        {"entity": "nope", "x": 1.0, "y": 1.0},
        {"entity": "robot", "x": 1.0, "y": 1.0},
        {"entity": "dep2", "x": -5.0, "y": 1.0},  # outside the arena
    ):
        rep = c.call("move", **bad)
        assert not rep["ok"], bad
        assert rep["error"]["message"]
    assert c.ok("state")["entities"]["dep2"]["x"] == x


def test_modify_dry_run_error_and_apply(c):
    c.ok("reset")
    spec0 = c.ok("state")["spec"]
    new = re.sub(r"F\[0,\s*30\]", "F[0,45]", spec0, count=1)
    r = c.ok("modify", spec=new, dry_run=True)
    assert r["dry_run"] is True and "timing" in r["kinds"]
    assert any("45" in str(ch.get("new")) for ch in r["mods"]["changes"])
    assert "total" in r["ms"]
    assert c.ok("state")["spec"] == spec0  # a dry run changes nothing
    bad = c.call("modify", spec="G(pick -> F[0,30](d_obj < ))")
    assert bad["ok"] is False
    err = bad["error"]
    assert err["kind"] == "spec" and err["line"] == 1 and isinstance(err["column"], int)
    assert c.ok("state")["spec"] == spec0
    r = c.ok("modify", spec=new)
    assert r["dry_run"] is False and "timing" in r["kinds"]
    st = c.ok("state")
    assert "F[0,45]" in st["spec"].replace(" ", "")
    assert st["history"] and "timing" in st["history"][-1]["kinds"]
    c.ok("reset")
    assert c.ok("state")["spec"] == spec0


# ---------------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "text,kind",
    [
        ("{bad", "bad_json"),
        ('{"id": 1, "op": "state"', "bad_json"),
        ('{"id": 1, "op": "move", "entity": "dep2", "x": NaN, "y": 1}', "bad_json"),
        ("[1, 2]", "bad_request"),
        ("42", "bad_request"),
        ('{"op": "state"}', "bad_request"),  # missing id
        ('{"id": [1], "op": "state"}', "bad_request"),
        ('{"id": true, "op": "state"}', "bad_request"),
        ('{"id": 1.5, "op": "state"}', "bad_request"),
        ('{"id": 1}', "bad_request"),  # missing op
        ('{"id": 1, "op": 7}', "bad_request"),
        ('{"id": 1, "op": "launch_missiles"}', "unknown_op"),
        ('{"id": 1, "op": "state", "extra": 1}', "bad_request"),
        ('{"id": 1, "op": "event"}', "bad_request"),
        ('{"id": 1, "op": "event", "name": 5}', "bad_request"),
        ('{"id": 1, "op": "event", "name": "pick", "value": "yes"}', "bad_request"),
        ('{"id": 1, "op": "modify", "spec": 5}', "bad_request"),
        ('{"id": 1, "op": "modify", "spec": "F[0,1](x < 1)", "dry_run": "no"}', "bad_request"),
        ('{"id": 1, "op": "modify", "spec": "   "}', "bad_request"),
        ('{"id": 1, "op": "move", "entity": "dep2", "x": "1", "y": 1}', "bad_request"),
        ('{"id": 1, "op": "move", "entity": "dep2", "x": 1e400, "y": 1}', "bad_request"),
        ('{"id": 1, "op": "move", "entity": "dep2", "x": 1}', "bad_request"),
        ('{"id": 1, "op": "step", "n": 1.5}', "bad_request"),
        ('{"id": 1, "op": "step", "n": 0}', "bad_request"),
        ('{"id": 1, "op": "step", "n": 1000000000}', "bad_request"),
        ('{"id": 1, "op": "step", "n": true}', "bad_request"),
        ('{"id": 1, "op": "subscribe", "rate_hz": 0}', "bad_request"),
        ('{"id": 1, "op": "subscribe", "rate_hz": "fast"}', "bad_request"),
        ('{"id": 1, "op": "run_stop", "reason": 3}', "bad_request"),
    ],
)
def test_bad_requests_get_error_replies_and_the_connection_survives(c, text, kind):
    spec0 = c.ok("state")["spec"]
    rep = c.raw(text)
    assert rep["ok"] is False, rep
    assert rep["error"]["kind"] == kind, rep
    assert rep["error"]["message"]
    assert c.ok("ping") == {"pong": True}
    st = c.ok("state")
    assert st["spec"] == spec0 and st["console"]["mode"] == "paused"


def test_malformed_json_is_located(c):
    rep = c.raw('{"id": 1,\n "op": }')
    assert rep["error"]["kind"] == "bad_json"
    assert rep["error"]["line"] == 2 and rep["error"]["column"] >= 8


def test_binary_frames(c):
    rep = c.raw(b'{"id": 9, "op": "ping"}')
    assert rep == {"id": 9, "ok": True, "result": {"pong": True}}
    rep = c.raw(b"\xff\xfe\x00garbage")
    assert rep["ok"] is False and rep["error"]["kind"] == "bad_json"


def test_huge_nesting_is_an_error_not_a_crash(c):
    rep = c.raw("[" * 100_000 + "]" * 100_000)
    assert rep["ok"] is False and rep["error"]["kind"] in ("bad_json", "bad_request")
    assert c.ok("ping")["pong"]


def test_oversized_messages(app, api_client):
    from websockets.exceptions import ConnectionClosed

    a = api_client(app)
    b = api_client(app)
    b.ok("subscribe", rate_hz=20)
    rep = a.raw(json.dumps({"id": 1, "op": "modify", "spec": "x" * (1536 * 1024)}))  # 1.5 MiB
    assert rep["ok"] is False and rep["error"]["kind"] == "too_large"
    assert a.ok("ping")["pong"]
    rep = a.call("modify", spec="F[0,1](x < 1) & " * 8000)  # ~130 000 characters: spec cap
    assert rep["ok"] is False and rep["error"]["kind"] == "too_large"
    # above the transport cap (4 MiB) the websocket layer closes this client only
    a.send_raw("y" * (5 * 1024 * 1024))
    with pytest.raises(ConnectionClosed) as exc:
        for _ in range(5):
            a.recv(timeout=10)
    assert exc.value.rcvd is not None and exc.value.rcvd.code == 1009, exc.value
    # the other client keeps streaming and the task is intact
    n0 = len(b.telemetry)
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        msg = b.recv(timeout=2)
        if msg.get("type") == "telemetry":
            b.telemetry.append(msg)
    assert len(b.telemetry) > n0
    assert b.ok("state")["console"]["mode"] in ("paused", "running", "run-stopped")
    fresh = api_client(app)
    assert fresh.ok("ping")["pong"]


def test_flood_is_rate_limited_past_the_burst_and_others_keep_streaming(app, api_client, clocked_api):
    """On a clock that stands still the bucket never refills: exactly the burst gets through, every request
    after it is refused (``rate_limited``, in order); another client's stream goes on; one period's worth
    of time later, that many requests get through again. Nothing here depends on the machine's speed."""
    clock = FakeClock()
    url = clocked_api(app, clock)
    a, b = ApiClient(url), ApiClient(url)
    try:
        b.ok("subscribe", rate_hz=20)
        burst, extra = int(RATE_BURST), 50
        for i in range(burst + extra):
            a.send_raw(json.dumps({"id": i, "op": "ping"}))
        replies = [a.reply() for _ in range(burst + extra)]
        assert [r["id"] for r in replies] == list(range(burst + extra))
        assert [r["ok"] for r in replies] == [True] * burst + [False] * extra
        refused = {(r["error"]["kind"], r["error"]["message"]) for r in replies[burst:]}
        assert refused == {("rate_limited", RATE_MESSAGE)}
        seqs = []  # b's stream goes on after a's flood: telemetry keeps arriving, in order
        while len(seqs) < 5:
            m = b.recv(timeout=60)
            if m.get("type") == "telemetry":
                seqs.append(m["seq"])
        assert seqs == sorted(seqs) and len(set(seqs)) == 5
        assert a.call("ping")["error"]["kind"] == "rate_limited"  # still empty: no time has passed
        clock.advance(2.5 / RATE_PER_S)  # two and a half tokens
        assert [a.call("ping")["ok"] for _ in range(3)] == [True, True, False]
    finally:
        a.close()
        b.close()


# ---------------------------------------------------------------------------------------------- streaming


def test_subscribe_streams_in_order_while_paused_and_unsubscribe_stops(c):
    """A paused console still streams (the heartbeat at rate_hz); the rate itself is a bench figure."""
    assert c.ok("subscribe") == {"subscribed": True, "rate_hz": 20.0}
    got = []
    deadline = time.monotonic() + 60
    while len(got) < 20 and time.monotonic() < deadline:
        m = c.recv(timeout=60)
        if m.get("type") == "telemetry":
            got.append((time.monotonic(), m))
    assert len(got) == 20
    m = got[-1][1]
    for key in ("t", "state", "active", "warnings", "feedback", "console", "seq"):
        assert key in m
    assert [g[1]["seq"] for g in got] == list(range(got[0][1]["seq"], got[0][1]["seq"] + 20))
    r = c.ok("unsubscribe")
    assert r["was_subscribed"] is True
    while True:  # drain what was in flight (until a second of silence: a loaded machine delivers late)
        try:
            c.recv(timeout=1.0)
        except TimeoutError:
            break
    with pytest.raises(TimeoutError):  # and nothing more comes: the subscription is gone
        c.recv(timeout=1.0)


def test_clients_that_come_and_go_leak_nothing(app, api_client):
    """200 clients connect and leave (some mid-request, some subscribed): no connection, asyncio task or
    thread is left behind."""
    import asyncio

    def api_tasks() -> int:
        async def count():
            return len(asyncio.all_tasks())

        return asyncio.run_coroutine_threadsafe(count(), app.api._loop).result(5)

    def cycles(n: int) -> None:
        for i in range(n):
            cl = ApiClient(app.api_url)
            if i % 3 == 1:
                cl.ok("subscribe", rate_hz=60)
                cl.ok("state")
            elif i % 3 == 2:  # leave in the middle of a request
                cl.send_raw(json.dumps({"id": 1, "op": "step", "n": 5}))
            cl.close()

    def settle(base_conn: int, base_tasks: int | None = None) -> None:
        """Wait (generously: a loaded machine closes slowly) until the connections, and the API's tasks
        if given, are back to their base."""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if app.api.connections <= base_conn and (base_tasks is None or api_tasks() <= base_tasks):
                return
            time.sleep(0.05)

    def steady() -> int:  # connections of earlier tests may still be closing: wait for a stable count
        last, since = app.api.connections, time.monotonic()
        while time.monotonic() - since < 0.5:
            time.sleep(0.05)
            if app.api.connections != last:
                last, since = app.api.connections, time.monotonic()
        return last

    base_conn = steady()
    cycles(12)  # warm up: the API's worker pool starts its threads on first use
    settle(base_conn)
    base_threads = {t.name for t in threading.enumerate()}
    base_tasks = api_tasks()
    total0 = app.api.total_connections
    cycles(200)
    settle(base_conn, base_tasks)
    assert app.api.connections <= base_conn  # none left behind (fewer: an older one finished closing)
    assert app.api.total_connections - total0 == 200
    assert api_tasks() <= base_tasks
    names = {t.name for t in threading.enumerate()}
    pool = {n for n in names if re.fullmatch(r"retask-api_\d+", n)}
    assert len(pool) <= 4  # the API's bounded worker pool
    new = names - base_threads - pool
    assert not {n for n in new if n.startswith(("retask", "websockets", "ThreadPool", "asyncio"))}, new


# ---------------------------------------------------------------------------------------------- token


def test_token_is_required_for_mutating_ops_but_run_stop_and_never_logged(make_console, api_client, caplog):
    caplog.set_level(logging.DEBUG)
    app = make_console(LAB, token=TOKEN, viser=False)
    anon = api_client(app)  # no token
    assert anon.ok("ping")["pong"]
    assert anon.ok("state")["console"]["mode"] == "paused"
    assert anon.ok("subscribe")["subscribed"]
    for op, fields in [
        ("event", {"name": "pick"}),
        ("modify", {"spec": "& F[0,5](d_obj < 3)", "dry_run": True}),
        ("move", {"entity": "dep2", "x": 13.0, "y": 1.0}),
        ("pause", {}),
        ("resume", {}),
        ("step", {"n": 1}),
        ("reset", {}),
    ]:
        rep = anon.call(op, **fields)
        assert rep["ok"] is False and rep["error"]["kind"] == "unauthorized", (op, rep)
        rep = anon.raw(json.dumps({"id": "w", "op": op, "token": "wrong", **fields}))
        assert rep["ok"] is False and rep["error"]["kind"] == "unauthorized", (op, rep)
        assert TOKEN not in json.dumps(rep)
    assert app.loop.mode == "paused" and app.loop.steps == 0
    # stopping is the safe direction: any client may run_stop (named in the reason), only the token releases
    rep = anon.raw(json.dumps({"id": "s", "op": "run_stop", "token": "wrong"}))
    assert rep["ok"] is True and rep["result"]["mode"] == "run-stopped", rep
    assert rep["result"]["run_stop_reason"].endswith("(without the token)") and TOKEN not in json.dumps(rep)
    op = api_client(app, token=TOKEN)
    op.ok("resume")
    op.ok("pause")
    assert op.ok("step", n=3)["steps"] == 3
    assert op.ok("event", name="pick")["event"] == "pick"
    assert op.ok("modify", spec="& F[0,50](d_obj < 3)", dry_run=True)["dry_run"] is True
    # RUN-STOP is the safe-direction act every viewer may take (console.commands: Right.VIEWER); releasing
    # it is the operator's
    assert anon.ok("run_stop", reason="a viewer saw a person")["mode"] == "run-stopped"
    assert anon.call("resume")["error"]["kind"] == "unauthorized"
    assert app.loop.mode == "run-stopped"
    assert op.ok("resume")["mode"] == "running"
    console_logs = "\n".join(r.getMessage() for r in caplog.records if not r.name.startswith("websockets.client"))
    assert TOKEN not in console_logs
    assert "refused" in console_logs


# ---------------------------------------------------------------------------------------------- demos


def _run_until(c, t_end: float, chunk: int = 20, watch=None) -> dict:
    st = c.ok("state")
    while st["t"] < t_end - 1e-9:
        c.ok("step", n=chunk)
        st = c.ok("state")
        if watch is not None:
            watch(st)
    return st


def test_demo1_start_too_far_warning_then_timing_modification(make_console, api_client):
    """Issue 5, demo 1 (lab_far: the lab extended to the right): a pre-failure warning for Ψ_pick with a
    suggested bound, then F[0,30] -> F[0,45] through the API; the task is then satisfied."""
    app = make_console(LAB_FAR, viser=False)
    c = api_client(app)
    c.ok("event", name="pick")
    warn = []
    while not warn:  # the pre-failure warning comes well before the deadline
        c.ok("step", n=10)
        st = c.ok("state")
        assert st["t"] < 25.0, f"no pre-failure warning by t = {st['t']}: {st['warnings']}"
        warn = [w for w in st["warnings"] if w["kind"] in ("deadline", "what-if") and "d_obj < 1" in w["text"]]
    assert warn[0]["suggestion"], warn[0]
    assert "needs" in warn[0]["text"] and "suggest" in warn[0]["text"]
    assert not [w for w in st["warnings"] if w["kind"] == "violation"]
    new = re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,45](d_obj < 1)", st["spec"], count=1)
    assert new != st["spec"]
    dry = c.ok("modify", spec=new, dry_run=True)
    assert dry["kinds"] == ["timing"], dry
    r = c.ok("modify", spec=new)
    assert r["kinds"] == ["timing"] and r["ok"] is True
    assert 0 < r["ms"]["total"] < math.inf, r["ms"]  # reported; how fast a timing change is: bench/modify.py
    assert any(f["kind"] == "applied" for f in r["feedback"]), r["feedback"]
    c.ok("step", n=4)
    st = c.ok("state")
    assert not [w for w in st["warnings"] if w["kind"] == "deadline" and "d_obj < 1" in w["text"]], st["warnings"]
    violations = []
    st = _run_until(
        c,
        130.0,
        chunk=40,
        watch=lambda s: violations.extend(w for w in s["warnings"] if w["kind"] == "violation"),
    )
    assert not violations, violations
    assert st["satisfied_so_far"] is True
    assert st["entities"]["obj1"]["placed_on"] == "dep1", st["entities"]["obj1"]
    pick = _prop(st, "d_obj < 1")
    assert pick["met_at"] is not None and pick["met_at"] <= pick["armed_at"] + 45


def test_demo3_conjunction_with_avoid(make_console, api_client):
    """Issue 5, demo 3: cones on the straight path, & Ψ_avoid added while running; the robot keeps
    0.3 m from both cones, and Ψ_collect is still satisfied."""
    app = make_console(LAB, viser=False)
    c = api_client(app)
    avoid = (ROOT / "static" / "specs" / "avoid.stl").read_text()
    avoid = "\n".join(ln for ln in avoid.splitlines() if not ln.lstrip().startswith("#")).strip()
    # on the straight lines start -> obj1 and obj1 -> dep1 (a few cm off, so no exact symmetry)
    st = c.ok("state")
    r0, o, d = st["state"], st["entities"]["obj1"], st["entities"]["dep1"]
    c.ok(
        "move",
        entity="cone1",
        x=r0["x"] + 0.45 * (o["x"] - r0["x"]) + 0.03,
        y=r0["y"] + 0.45 * (o["y"] - r0["y"]),
    )
    c.ok("move", entity="cone2", x=o["x"] + 0.5 * (d["x"] - o["x"]), y=o["y"] + 0.5 * (d["y"] - o["y"]) + 0.03)
    c.ok("event", name="pick")
    c.ok("step", n=20)
    r = c.ok("modify", spec="& " + avoid)
    assert r["kinds"] == ["conjunction"], r
    assert [a["op"] for a in r["mods"]["additions"]] == ["&"]
    assert "cone1" in c.ok("state")["spec"]
    cones = {n: c.ok("state")["entities"][n] for n in ("cone1", "cone2")}
    min_d = [math.inf]
    violations = []

    def watch(s):
        x, y = s["state"]["x"], s["state"]["y"]
        for e in cones.values():
            min_d[0] = min(min_d[0], math.hypot(x - e["x"], y - e["y"]))
        violations.extend(w for w in s["warnings"] if w["kind"] == "violation")

    st = _run_until(c, 110.0, chunk=2, watch=watch)
    assert min_d[0] > 0.3, min_d[0]
    assert not violations, violations
    assert st["satisfied_so_far"] is True
    assert st["entities"]["obj1"]["placed_on"] == "dep1", st["entities"]["obj1"]


def test_feedback_no_longer_relevant_then_apply_suggestion(make_console, api_client):
    """The paper's §IV example: change an obligation that is already met -> 'no longer relevant, add
    via conjunction' with a suggestion; sending the suggestion back adds it by conjunction."""
    app = make_console(LAB, spec_text="F[0,60](d_obj < 1)", viser=False)
    c = api_client(app)
    st = _run_until(c, 40.0, chunk=40)
    p = _prop(st, "d_obj < 1")
    assert p is not None and p["met_at"] is not None, st["props"]
    r = c.ok("modify", spec="F[0,60](d_obj2 < 1)")
    fb = [f for f in r["feedback"] if f["kind"] == "no-longer-relevant"]
    assert fb, r["feedback"]
    assert "conjunction" in fb[0]["text"]
    sugg = fb[0]["suggestion"]
    assert sugg.lstrip().startswith("&") and "d_obj2" in sugg
    r2 = c.ok("modify", spec=sugg)
    assert "conjunction" in r2["kinds"], r2
    st = _run_until(c, 80.0, chunk=40)
    p2 = _prop(st, "d_obj2 < 1")
    assert p2 is not None and p2["met_at"] is not None, st["props"]


def test_a_failing_step_run_stops_with_the_reason(make_console, api_client):
    """A controller/simulator failure stops the robot with an explicit reason; the console stays up."""
    from core.errors import RetaskError

    app = make_console(LAB, viser=False)
    c = api_client(app)
    real_step = app.session.step

    def broken(n=1):
        raise RetaskError("runstop: state contains NaN (injected by the test)", kind="runstop")

    app.session.step = broken
    c.ok("resume")
    for _ in range(100):
        st = c.ok("state")
        if st["console"]["mode"] == "run-stopped":
            break
        time.sleep(0.02)
    assert st["console"]["mode"] == "run-stopped"
    assert "NaN (injected by the test)" in st["console"]["run_stop_reason"]
    assert st["console"]["errors"] >= 1
    rep = c.call("step", n=1)
    assert not rep["ok"] and rep["error"]["kind"] == "state"
    app.session.step = real_step
    assert c.ok("resume")["mode"] == "running"  # the operator releases it
    c.ok("pause")
    assert c.ok("ping")["pong"]


def test_a_disjunctions_dry_run_gives_spots_verdict_in_plain_words(c):
    """The API's modify dry run carries the same language verdict as the page: what the disjunction does to
    the accepted behaviours, with a run that shows it in the spec's own terms (no Spot syntax)."""
    c.ok("reset")
    r = c.ok("modify", spec="| G(pick -> F[0,60](d_obj2 < 1))", dry_run=True)
    lang = [f["text"] for f in r["feedback"] if f["kind"] == "language"]
    assert len(lang) == 1, r["feedback"]
    assert lang[0].startswith("Spot: the new task allows strictly more behaviours: it accepts everything the "
                              "running one did"), lang
    assert "F[0,60](d_obj2 < 1) (new alternative) met" in lang[0] and "cycle{" not in lang[0], lang
    r = c.ok("modify", spec="& G[0,100](dist(cone1) > 0.3)", dry_run=True)
    lang = [f["text"] for f in r["feedback"] if f["kind"] == "language"]
    assert lang[0].startswith("Spot: the new task is stricter: it rejects some behaviours"), lang
    assert "G[0,100](dist(cone1) > 0.3) broken" in lang[0], lang
    assert c.ok("state")["history"] == []  # dry runs changed nothing
