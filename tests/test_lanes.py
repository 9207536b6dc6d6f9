"""Issue 20 §1: how an op leaves the caller's thread is its declaration's ``via`` (console.commands), for the
doors that run it: ``commands.submit`` picks the door's lane for that ``via`` — the JSON API (``NOW`` on its
loop, ``CONTROL`` on the control pool, the rest on its pool) and the Zenoh robot (``SLOW`` on its
modification worker, the rest on the query's thread)."""

from __future__ import annotations

import concurrent.futures
import json
import threading

import pytest
from conftest import WAIT_S

from console import commands
from console.commands import Via
from console.robotdoor import RobotDoor

SAMPLE = {
    "detail": {"what": "history"}, "event": {"name": "alarm"}, "move": {"entity": "cone1", "x": 1, "y": 1},
    "modify": {"spec": "F[0,5] at(dep1)"}, "revert": {"index": 1}, "speed": {"percent": 50}, "seek": {"t": 1},
    "replay_speed": {"speed": 2}, "open_replay": {"path": "x.mcap"}, "open_log": {"path": "x.mcap"},
}
"""The required fields of the ops that have some (the rest decode from no fields)."""


def _request(c: commands.Command) -> commands._Req:
    return commands.decode(c.name, SAMPLE.get(c.name, {}), sorted(c.doors)[0])


class _Recorder:
    """A handler target: every ``op_*`` records (op, thread) and answers ``{}``."""

    def __init__(self):
        self.ran: list[tuple[str, str]] = []

    def __getattr__(self, name: str):
        if not name.startswith("op_"):
            raise AttributeError(name)

        def handler(**fields):
            self.ran.append((name[3:], threading.current_thread().name))
            return {"op": name[3:]}

        return handler


class _Lane:
    """A lane that records what it was given, then runs it (inline)."""

    def __init__(self, name: str):
        self.name, self.got = name, 0

    def submit(self, fn):
        self.got += 1
        return commands.INLINE.submit(fn)


def test_submit_runs_every_op_on_the_lane_its_via_names():
    lanes = commands.Lanes(control=_Lane("control"), brief=_Lane("brief"), slow=_Lane("slow"))
    target = _Recorder()
    for c in commands.COMMANDS.values():
        if c.handler == commands.DOOR:
            continue
        before = {v: getattr(lanes.of(v), "got", None) for v in Via}
        fut = commands.submit(target, _request(c), lanes)
        assert fut.result(0) == {"op": c.name}
        after = {v: getattr(lanes.of(v), "got", None) for v in Via}
        changed = {v for v in Via if before[v] != after[v] and v is not Via.NOW}
        if c.via is Via.NOW:  # on the caller's own thread, through no lane
            assert changed == set() and target.ran[-1] == (c.name, threading.current_thread().name), c.name
        else:
            assert changed == {c.via}, (c.name, changed)


def test_a_now_lane_is_the_callers_thread_and_carries_the_error():
    assert commands.Lanes(control=_Lane("c"), brief=_Lane("b"), slow=_Lane("s")).of(Via.NOW) is commands.INLINE
    fut = commands.INLINE.submit(lambda: 1 / 0)
    assert fut.done() and isinstance(fut.exception(), ZeroDivisionError)
    seen = []
    fut = commands.submit(_Recorder(), commands.RunStop(), commands.Lanes(_Lane("c"), _Lane("b"), _Lane("s")),
                          around=lambda call: (seen.append("around"), call())[1])
    assert fut.result(0) == {"op": "run_stop"} and seen == ["around"]


# ---------------------------------------------------------------------------------------------- the Zenoh robot


class _Node(_Recorder):
    robot, fleet, token = "r1", "tl", None
    loop = None


class _Query:
    def __init__(self, msg: dict):
        self.payload = json.dumps(msg).encode()
        self.replies: list[tuple[bool, dict, str]] = []
        self.answered = threading.Event()

    def reply(self, key: str, body: bytes) -> None:
        self.replies.append((True, json.loads(body), threading.current_thread().name))

    def reply_err(self, body: bytes) -> None:
        self.replies.append((False, json.loads(body), threading.current_thread().name))

    def drop(self) -> None:
        self.answered.set()


def test_the_robot_runs_slow_ops_on_its_worker_and_the_rest_on_the_query_thread():
    node = _Node()
    door = RobotDoor(node)
    here = threading.current_thread().name
    try:
        for c in commands.COMMANDS.values():
            if commands.ZENOH not in c.doors:
                continue
            q = _Query({"op": c.name, **SAMPLE.get(c.name, {})})
            (door.serve_stop if c.safety and c.via is Via.NOW else door.serve_cmd)(q)
            assert q.answered.wait(WAIT_S), c.name
            ((ok, body, _),) = q.replies
            assert ok and body["op"] == c.name, body
            op, thread = node.ran[-1]
            assert op == c.name
            if c.via is Via.SLOW:
                assert thread.startswith("retask-robot-modify"), (c.name, thread)
            else:
                assert thread == here, (c.name, thread)
    finally:
        door.close()


def test_a_closed_robot_door_refuses_a_slow_op_with_a_reply():
    door = RobotDoor(_Node())
    door.close()
    q = _Query({"op": "modify", "spec": "F[0,5] at(dep1)"})
    door.serve_cmd(q)
    assert q.answered.wait(WAIT_S)
    ((ok, body, _),) = q.replies
    assert not ok and body["op"] == "modify"


# ---------------------------------------------------------------------------------------------- the JSON API


@pytest.mark.parametrize("op", ["resume", "pause", "event", "modify"])
def test_the_api_runs_an_op_on_the_lane_its_via_names(make_console, api_client, monkeypatch, op):
    app = make_console()
    ran: list[str] = []

    def handler(**fields):
        ran.append(threading.current_thread().name)
        return {"op": op}

    monkeypatch.setattr(app, f"op_{op}", handler)
    assert api_client(app).ok(op, **SAMPLE.get(op, {})) == {"op": op}
    (thread,) = ran
    via = commands.COMMANDS[op].via
    if via is Via.NOW:
        assert thread == "retask-api", thread  # the API's event loop itself
    elif via is Via.CONTROL:
        assert thread.startswith("retask-api-control_"), thread
    else:
        assert thread.startswith("retask-api_"), thread


def test_the_lanes_are_executors():
    """A door's lane is any ``concurrent.futures`` executor: a pool, one worker, or the caller's thread."""
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="lane-test") as pool:
        lanes = commands.Lanes(control=pool, brief=commands.INLINE, slow=pool)
        target = _Recorder()
        assert commands.submit(target, commands.Pause(), lanes).result(WAIT_S) == {"op": "pause"}
        assert target.ran[-1][1].startswith("lane-test")
