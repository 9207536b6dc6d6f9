"""RUN-STOP preempts everything (issue 10 §1): it is answered and in effect whatever else is queued or running.

Each case holds the console busy in a way it cannot finish on its own — modifications blocked inside the
worker pool, a `step` batch of 5000, a control step blocked in the controller — and checks that `run_stop`
is answered meanwhile (a generous reply timeout: today's console answers only after the work is done, or
never while it is held) and that the robot is then commanded still: mode run-stopped, u = 0, base v = 0,
its pose unchanged and no further step. The 100 ms figure is bench/runstop.py's; no wall-clock thresholds here.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from conftest import LAB

from core.errors import RetaskError
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

REPLY_TIMEOUT = 20.0  # s: a run-stop reply that has not come by then is waiting behind the held work
HOLD = 60.0  # s: the longest any held work waits for the test to release it


def wait_for(fn, timeout: float = 90.0, what: str = "condition"):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = fn()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def still(st: dict) -> bool:
    """The snapshot shows the robot run-stopped and commanded still (a full snapshot, not just the mode)."""
    return (
        st["console"]["mode"] == "run-stopped"
        and st["base"]["v"] == 0.0
        and st["base"]["w"] == 0.0
        and all(v == 0.0 for v in st["u"].values())
    )


def pose(app) -> np.ndarray:
    with app.session.lock:
        return app.session.world.state()


def start_moving(app) -> None:
    """Send the pick event (the robot then drives to obj1) and wait until it moves."""
    app.op_event("pick")
    wait_for(lambda: moving(app), what="the robot to move")


def moving(app) -> bool:
    st = app.loop.snapshot()
    return st.get("t", 0) > 0.5 and abs(st["base"]["v"]) > 1e-3


# ---------------------------------------------------------------------------------------------- the Session


def test_session_batch_ends_at_the_step_boundary_after_a_run_stop():
    """The latch, engaged while step 10 of a 100-step batch is being computed: step 10 applies u = 0 (the
    pose does not change although the controller asked to move), the batch ends there, and no step starts
    until the latch is released."""
    s = Session(load_scenario(LAB))
    s.event("pick")  # arms F[0,30](d_obj < 1): the robot drives to obj1
    real = s.executor.step
    seen: dict = {}

    def step(t, x, env, events=()):
        r = real(t, x, env, events)
        if s.steps == 9:  # computing step 10: the operator presses RUN-STOP (another thread in real life)
            seen["x"], seen["u"] = x.copy(), r.u.copy()
            assert s.run_stop.engage("test: stop during step 10")
        return r

    s.executor.step = step
    s.step(100)
    assert s.steps == 10 and s.t == pytest.approx(10 * s.dt)
    assert np.linalg.norm(seen["u"][:3]) > 1e-3  # the controller wanted to move ...
    np.testing.assert_array_equal(s.world.state(), seen["x"])  # ... the world applied u = 0
    tel = s.telemetry()
    assert tel["run_stop"] == "test: stop during step 10"
    assert tel["base"]["v"] == 0 and tel["base"]["w"] == 0 and not any(tel["u"].values())
    with pytest.raises(RetaskError) as e:
        s.step(1)
    assert e.value.kind == "state" and "run-stop" in e.value.message
    assert s.steps == 10
    assert s.run_stop.release()
    s.step(5)
    assert s.steps == 15 and np.linalg.norm(s.world.state()[:2] - seen["x"][:2]) > 1e-4


def test_world_halt_applies_zero_inside_a_step_in_progress():
    """Engaged between two physics substeps of a world step: the rest of that step applies u = 0."""
    sc = load_scenario(LAB)
    halt = threading.Event()
    w = sc.world(0.05, halt=halt)
    real = w.space.step
    calls = []

    def space_step(h):
        calls.append(w.body.position)
        if len(calls) == 3:
            halt.set()
        real(h)

    w.space.step = space_step
    w.step(np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]))
    after = w.body.position
    assert calls[2] != calls[1]  # moving before the halt
    assert after == calls[3]  # not after it
    assert w.commanded().tolist() == [0.0] * 6 and w.unicycle() == (0.0, 0.0)


# ---------------------------------------------------------------------------------------------- the API


@pytest.fixture
def blocked_step(make_console):
    """A running console whose control step, once the robot moves, blocks inside the controller until
    released (a spec whose step is slow, made slow on purpose)."""
    app = make_console(LAB, viser=False, paused=False)
    start_moving(app)
    real = app.session.executor.step
    inside, release = threading.Event(), threading.Event()
    held: dict = {}

    def step(t, x, env, events=()):
        r = real(t, x, env, events)
        if not held:
            held.update(x=x.copy(), u=r.u.copy(), steps=app.session.steps)
            inside.set()
            release.wait(HOLD)
        return r

    app.session.executor.step = step
    assert inside.wait(30), "the loop did not step"
    yield app, held, release
    release.set()


def test_run_stop_does_not_wait_for_a_slow_control_step(blocked_step, api_client):
    app, held, release = blocked_step
    c = api_client(app)
    c.timeout = REPLY_TIMEOUT
    try:
        r = c.ok("run_stop", reason="test: person in the lab")  # answered while the step is still held
        assert r["mode"] == "run-stopped" and "person" in r["run_stop_reason"]
        assert not release.is_set() and app.session.steps == held["steps"]
    finally:
        release.set()
    st = wait_for(lambda: (s := c.ok("state")) and still(s) and s["steps"] > held["steps"] and s, what="still")
    assert np.linalg.norm(held["u"][:3]) > 1e-3  # the step in progress wanted to move the base ...
    np.testing.assert_array_equal(pose(app), held["x"])  # ... the world applied u = 0 instead
    assert st["steps"] == held["steps"] + 1 and st["console"]["mode"] == "run-stopped"
    c.ok("subscribe", rate_hz=20)
    for _ in range(10):  # half a second of telemetry: no further step
        c.recv()
    assert app.session.steps == held["steps"] + 1 and c.ok("state")["steps"] == held["steps"] + 1


def test_pause_does_not_wait_for_a_slow_control_step(blocked_step, api_client):
    app, held, release = blocked_step
    c = api_client(app)
    c.timeout = REPLY_TIMEOUT
    try:
        assert c.ok("pause")["mode"] == "paused"
        assert not release.is_set()
    finally:
        release.set()
    wait_for(lambda: c.ok("state")["steps"] == held["steps"] + 1, what="the held step to be published")


def test_run_stop_is_answered_and_in_effect_while_slow_modifications_are_queued(make_console, api_client):
    """8 modifications that cannot finish (each holds a worker of the API pool, the rest wait for one)."""
    app = make_console(LAB, viser=False, paused=False)
    start_moving(app)
    real, release, entered = app.op_modify, threading.Event(), []

    def slow_modify(spec, dry_run=False, give_way=()):  # op_modify's signature (give_way: the API passes it)
        entered.append(spec)
        release.wait(HOLD)
        return real(spec, dry_run, give_way)

    app.op_modify = slow_modify
    editors = [api_client(app) for _ in range(8)]
    for i, e in enumerate(editors):
        e.send_raw(json.dumps({"id": i, "op": "modify", "spec": "& F[0,90](d_dep2 < 1)", "dry_run": True}))
    stopper = api_client(app)
    stopper.timeout = REPLY_TIMEOUT
    try:
        wait_for(lambda: len(entered) >= 4, what="the worker pool to be busy")
        r = stopper.ok("run_stop", reason="test: under load")
        assert r["mode"] == "run-stopped" and not release.is_set()
        wait_for(lambda: still(stopper.ok("state")), what="the robot commanded still")
        steps, x = app.session.steps, pose(app)
    finally:
        release.set()
    for e in editors:  # the modifications complete after the run-stop; the robot has not moved meanwhile
        rep = e.reply()
        assert rep["ok"] is True, rep
    assert app.session.steps == steps
    np.testing.assert_array_equal(pose(app), x)
    assert still(stopper.ok("state"))


def test_run_stop_ends_a_long_step_batch_early(make_console, api_client):
    app = make_console(LAB, viser=False)  # paused: step n is allowed
    batch, stopper = api_client(app), api_client(app)
    stopper.timeout = REPLY_TIMEOUT
    batch.send_raw(json.dumps({"id": 1, "op": "step", "n": 5000}))
    wait_for(lambda: app.session.steps >= 5, what="the batch to start")
    r = stopper.ok("run_stop", reason="test: stop the batch")
    assert r["mode"] == "run-stopped"
    rep = batch.reply(timeout=120)
    assert rep["ok"] is True, rep
    res = rep["result"]
    # 5000 steps are 250 s of simulated time; the batch stopped at the step boundary after the run-stop
    assert res["steps"] < 2500 and res["t"] < 125.0, res
    assert res["mode"] == "run-stopped" and res["run_stop_reason"].startswith("test: stop the batch — by API ")
    assert app.session.steps == res["steps"]
    assert res["t"] == pytest.approx(app.session.t)
    wait_for(lambda: still(stopper.ok("state")), what="still")
    rep = stopper.call("step", n=1)
    assert rep["ok"] is False and rep["error"]["kind"] == "state"


def test_run_stop_overtakes_the_same_connections_queued_requests(make_console, api_client):
    """One script sends a 5000-step batch and then RUN-STOP on the same connection: the run-stop is
    answered first (replies otherwise keep request order) and ends the batch."""
    app = make_console(LAB, viser=False)
    c = api_client(app)
    c.send_raw(json.dumps({"id": "batch", "op": "step", "n": 5000}))
    wait_for(lambda: app.session.steps >= 5, what="the batch to start")
    c.send_raw(json.dumps({"id": "stop", "op": "run_stop"}))
    first = c.reply(timeout=REPLY_TIMEOUT)
    assert first["id"] == "stop" and first["ok"] is True and first["result"]["mode"] == "run-stopped"
    second = c.reply(timeout=120)
    assert second["id"] == "batch" and second["ok"] is True
    assert second["result"]["steps"] < 2500 and second["result"]["t"] < 125.0


def test_run_stop_is_never_rate_limited(make_console, api_client):
    """A client that has spent its request budget still gets its RUN-STOP through."""
    from console import api

    app = make_console(LAB, viser=False)
    c = api_client(app)
    n = int(2 * api.RATE_BURST)
    for i in range(n):
        c.send_raw(json.dumps({"id": i, "op": "ping"}))
    c.send_raw(json.dumps({"id": "stop", "op": "run_stop", "reason": "test: after a flood"}))
    for _ in range(n + 1):
        rep = c.reply()
        if rep["id"] == "stop":
            break
    assert rep["id"] == "stop" and rep["ok"] is True, rep
    assert rep["result"]["mode"] == "run-stopped"


def test_resume_releases_the_run_stop_and_the_robot_moves_again(make_console, api_client):
    app = make_console(LAB, viser=False, paused=False)
    c = api_client(app)
    start_moving(app)
    c.ok("run_stop")
    wait_for(lambda: still(c.ok("state")), what="still")
    steps = app.session.steps
    assert c.ok("resume")["mode"] == "running"
    wait_for(lambda: app.session.steps > steps + 5 and moving(app), what="moving again")
    assert c.ok("state")["run_stop"] is None


def test_a_running_console_keeps_its_start_up_objects_out_of_full_collections(make_console):
    """A full GC pass stops every thread, RUN-STOP's too; one over the ~125 k objects a console makes at
    start-up took 80-110 ms. While the loop runs they are frozen (not scanned); after it stops they can be
    collected again. The switch interval is 1 ms (RUN-STOP's thread takes the GIL sooner)."""
    import gc
    import sys

    from console.loop import SWITCH_INTERVAL_S

    gc.unfreeze()
    app = make_console(LAB, paused=True, urdf=False)
    frozen = gc.get_freeze_count()
    assert frozen > 10_000 and sys.getswitchinterval() <= SWITCH_INTERVAL_S
    gc.collect()
    assert gc.get_freeze_count() > 0.99 * frozen  # a full collection leaves them alone (a few die by refcount)
    app.stop()
    assert gc.get_freeze_count() == 0
