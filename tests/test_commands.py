"""Issue 20 §1: every operator command is declared once (console.commands) and every front door — the JSON
API, the page, the Zenoh robot — decodes and dispatches through that declaration; docs/api.md's op table
says what the declaration says."""

from __future__ import annotations

import ast
import inspect
import json
import re
import textwrap

import pytest
from conftest import LAB, ROOT

from console import commands
from console.api import ApiServer
from console.app import ConsoleApp
from console.commands import API, DOOR, GUI, ZENOH, Right
from console.gui.consolegui import ConsoleGui
from console.robot import RobotNode
from console.robotdoor import RobotDoor
from console.wire import COORD_LIMIT, MAX_SPEC_CHARS, SPEED_PERCENT_MAX, SPEED_PERCENT_MIN
from core.errors import RetaskError
from sim2d.robot.scenario import load_scenario

TARGETS = {API: ConsoleApp, GUI: ConsoleApp, ZENOH: RobotNode}
"""Whose ``op_*`` methods a door's commands run."""


def _handlers(cls: type) -> set[str]:
    return {n for n, _ in inspect.getmembers(cls, inspect.isfunction) if n.startswith("op_")}


@pytest.mark.parametrize("door", sorted(TARGETS))
def test_every_declared_command_of_a_door_has_its_handler(door):
    cls = TARGETS[door]
    missing = [c.name for c in commands.COMMANDS.values()
               if door in c.doors and c.handler != DOOR and c.handler not in _handlers(cls)]
    assert missing == [], f"{cls.__name__} lacks handlers for {missing}"


@pytest.mark.parametrize("door", sorted(TARGETS))
def test_every_handler_takes_exactly_the_declared_fields(door):
    """A field declared for an op (e.g. modify.give_way) reaches its handler on every door that offers it."""
    for c in commands.COMMANDS.values():
        if door not in c.doors or c.handler == DOOR:
            continue
        params = inspect.signature(getattr(TARGETS[door], c.handler)).parameters
        assert tuple(params)[1:] == c.fields, (TARGETS[door].__name__, c.handler, tuple(params), c.fields)


@pytest.mark.parametrize("cls", [ConsoleApp, RobotNode])
def test_every_handler_is_a_declared_command(cls):
    """An ``op_*`` with no declaration would be an op some door handles outside the command layer."""
    declared = {c.handler for c in commands.COMMANDS.values()
                if any(TARGETS[d] is cls for d in c.doors)}
    assert _handlers(cls) - declared == set()


def _function_of(tree: ast.AST) -> dict[ast.AST, str]:
    """Each node's innermost enclosing function name."""
    out: dict[ast.AST, str] = {}

    def walk(node: ast.AST, fn: str) -> None:
        for child in ast.iter_child_nodes(node):
            here = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else fn
            out[child] = here
            walk(child, here)

    walk(tree, "")
    return out


def test_no_module_reaches_a_handler_but_through_the_command_layer():
    """Outside console/commands.py nothing names an ``op_*`` handler (a call, or a handler passed as a
    callback) — except a handler built on another one (``op_revert`` is a modification). A front door
    that called ``app.op_move(...)`` itself would skip the declaration's limits and rights."""
    bad = []
    for f in sorted((ROOT / "console").rglob("*.py")):
        if f.name == "commands.py" and f.parent.name == "console":
            continue
        tree = ast.parse(f.read_text(encoding="utf-8"))
        owner = _function_of(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("op_"):
                if not owner.get(node, "").startswith("op_"):
                    bad.append(f"{f.relative_to(ROOT)}:{node.lineno} .{node.attr}")
    assert bad == []


def _calls(fn) -> set[str]:
    """Dotted names a function calls (``commands.decode``)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    out = set()
    for node in ast.walk(tree):
        func = node.func if isinstance(node, ast.Call) else None
        if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
            out.add(f"{func.value.id}.{func.attr}")
    return out


@pytest.mark.parametrize("door", [ApiServer._handle_raw, RobotDoor.serve_cmd, RobotDoor.serve_stop, ConsoleGui.call,
                                  ConsoleApp._drag_move])
def test_every_front_door_decodes_through_the_layer(door):
    assert "commands.decode" in _calls(door), door.__qualname__


# ---------------------------------------------------------------------------------------------- decoding


def test_the_declared_limits_are_the_edges():
    with pytest.raises(RetaskError) as e:
        commands.decode("move", {"entity": "dep2", "x": COORD_LIMIT, "y": 0}, API)
    assert e.value.kind == "bad_request" and e.value.field == "x" and e.value.message.startswith("move.x ")
    assert commands.decode("move", {"entity": "dep2", "x": 3, "y": -1}, ZENOH) == commands.Move("dep2", 3.0, -1.0)
    for bad in (SPEED_PERCENT_MIN - 1, SPEED_PERCENT_MAX + 1, True, float("nan")):
        with pytest.raises(RetaskError, match=r"^speed\.percent must be a finite number between 10 and 100"):
            commands.decode("speed", {"percent": bad}, GUI)
    with pytest.raises(RetaskError) as e:
        commands.decode("modify", {"spec": "é" * (MAX_SPEC_CHARS // 2 + 1)}, ZENOH)
    assert e.value.kind == "too_large" and e.value.field == "spec"
    with pytest.raises(RetaskError) as e:
        commands.decode("move", {"entity": "dep2", "x": 1, "y": 1, "z": 2}, GUI)
    assert e.value.field == "z" and "unexpected field" in e.value.message
    with pytest.raises(RetaskError) as e:
        commands.decode("move", {"entity": "dep2", "x": 1}, GUI)
    assert e.value.field == "y" and 'move needs "y"' in e.value.message


def test_a_door_offers_only_its_ops():
    with pytest.raises(RetaskError) as e:
        commands.decode("step", {"n": 1}, ZENOH)  # the robot is stepped by its own loop only
    assert e.value.kind == "unknown_op" and e.value.field == "op"
    assert "info" not in commands.ops(API) and "info" in commands.ops(ZENOH)


def test_rights_and_lanes():
    """RUN-STOP is every viewer's; releasing it (resume) and everything else that acts is the operator's;
    the safety ops (RUN-STOP, pause and a hold for an edit) never queue and run_stop waits on nothing."""
    c = commands.COMMANDS
    assert c["run_stop"].right is Right.VIEWER and c["resume"].right is Right.OPERATOR
    assert {n for n, x in c.items() if x.safety} == {"run_stop", "pause", "hold"}
    assert c["hold"].via is c["pause"].via and c["hold"].right is Right.OPERATOR
    assert c["run_stop"].via is commands.Via.NOW
    assert {n for n, x in c.items() if x.right is Right.VIEWER} == {"run_stop"}


class _Query:
    """A Zenoh query as RobotDoor.serve_* use it: a payload, then one reply or error."""

    def __init__(self, msg: dict):
        self.payload = json.dumps(msg).encode()
        self.replies: list[tuple[bool, dict]] = []

    def reply(self, key: str, body: bytes) -> None:
        self.replies.append((True, json.loads(body)))

    def reply_err(self, body: bytes) -> None:
        self.replies.append((False, json.loads(body)))

    def drop(self) -> None:
        pass


@pytest.fixture(scope="module")
def node():
    n = RobotNode(load_scenario(ROOT / "static" / "scenarios" / "lab_fleet.toml"), "r1", "tcmd", paused=True)
    yield n
    n.close()


@pytest.mark.parametrize("msg,field,kind", [
    ({"op": "move", "entity": "cone1", "x": COORD_LIMIT * 10, "y": 1}, "x", "bad_request"),  # had no limit
    ({"op": "modify", "spec": "x" * (MAX_SPEC_CHARS + 1)}, "spec", "too_large"),  # allowed 100 000 before
    ({"op": "event", "name": "alarm", "value": 1}, "value", "bad_request"),
    ({"op": "run_stop"}, "op", "bad_request"),  # RUN-STOP has its own key
])
def test_the_robot_refuses_what_the_declaration_refuses(node, msg, field, kind):
    q = _Query(msg)
    node.door.serve_cmd(q)
    ((ok, body),) = q.replies
    assert not ok and body["error"]["field"] == field and body["error"]["kind"] == kind, body
    assert node.loop.mode == "paused"


def test_the_robot_runs_a_declared_op_through_its_handler(node):
    q = _Query({"op": "event", "name": "alarm"})
    node.door.serve_cmd(q)
    ((ok, body),) = q.replies
    assert ok and body["result"]["event"] == "alarm" and body["op"] == "event"


class _Click:
    """A GUI event from a browser that has not unlocked (no ``client``: no notification to show)."""

    client_id = 12345
    client = None


def test_a_locked_browser_may_stop_but_not_release_or_pause(make_console):
    """The page's rights are the declaration's: RUN-STOP is every viewer's, pause and resume the operator's
    (before, the page refused a locked browser's RUN-STOP that the fleet's stop key accepted)."""
    app = make_console(LAB, token="tok-commands")
    gui = app.gui
    assert not gui.can_edit_client(_Click())
    assert gui.run(_Click(), "Pause", "pause") is None and app.loop.mode == "paused"
    r = gui.run(_Click(), "Run-stop", "run_stop", reason="a viewer saw a person")
    assert r["mode"] == "run-stopped" and app.loop.run_stop_reason.startswith("a viewer saw a person")
    with pytest.raises(RetaskError):  # not a safety op: it would overtake the queued clicks
        gui.run(_Click(), "Resume", "resume")
    gui.submit(_Click(), "Resume", lambda: gui.call("resume"))
    assert gui.actions.recent(1)[0].status == "refused" and app.loop.mode == "run-stopped"


# ---------------------------------------------------------------------------------------------- the doc


def _doc_ops() -> dict[str, tuple[str, str]]:
    """docs/api.md's op table: op -> (fields column, right column)."""
    lines = (ROOT / "docs" / "api.md").read_text(encoding="utf-8").splitlines()
    start = lines.index("| op | fields | right | result |")
    out = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        out[cells[0].strip("`")] = (cells[1], cells[2])
    return out


def test_the_api_docs_op_table_is_the_declared_ops():
    doc = _doc_ops()
    assert sorted(doc) == sorted(commands.ops(API))
    for name, (fields, right) in doc.items():
        c = commands.COMMANDS[name]
        assert right == c.right.value, name
        named = set(re.findall(r"`([a-z_]+)`", fields))
        assert set(c.fields) <= named, (name, c.fields, fields)
        assert (fields == "–") == (not c.fields), name

