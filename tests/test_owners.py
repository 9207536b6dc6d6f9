"""Each thing has one owner, checked on the source's structure (Python's ast), beside tests/test_layers.py:

- **ops belong to the command layer** (issue 20 §1): outside console/commands.py no module of console/ handles an
  operator op by its name — no ``op_*`` handler but a declared one of a door's target, no handler name built
  or spelt as a string (``getattr(app, "op_" + op)``), no comparison of an op's name with a declared op
  (``if op == "pause":``, ``msg.get("op") in ("modify", "revert")``, ``commands.name_of(req) == "step"``), no
  ``match`` on op names, no table from op names to callables. A door decodes with ``commands.decode`` and
  runs ``commands.execute``; what it needs to know about an op (its right, its lane, whether it is a safety op)
  it reads from the op's declaration.
- **executor state belongs to core** (issue 20 §3): no module of sim2d/ or console/ writes an attribute of an
  ``Executor``, a ``TaskState`` or a ``PropState`` (assignment, augmented assignment, ``del``, ``setattr``,
  an item of one of their containers, or a mutating call such as ``.update``/``.clear`` on one): they ask
  the owner (``Executor.adopt_forecast``, ``set_speed_scale``, ...). Which expressions are such objects is
  inferred inside each module: the constructors, ``.executor``/``.tstate``/``.pstate`` attributes and what is
  taken from them (items, ``.get``, ``.values()``, ``.clone()``/``.copy()``), parameters and variables annotated
  with the class, names bound from such expressions (also through tuple unpacking of a same-module function
  whose ``return`` puts one at that position, and ``for`` targets).

Each check is proved to fail on a fixture tree written to tmp_path (the bad code a door or a session once
had, e.g. sim2d's ``ex.forecast = fc; ex.lost = dict(fc.lost)`` before ``adopt_forecast``), and to pass on
the project's source.
"""

from __future__ import annotations

import ast
import textwrap
from collections.abc import Iterable
from pathlib import Path

import pytest

from console import commands
from console.app import ConsoleApp
from console.robot import RobotNode

ROOT = Path(__file__).resolve().parent.parent
LAYER = "console/commands.py"
TARGETS = (ConsoleApp, RobotNode)
"""The classes whose ``op_*`` methods the doors' commands run (``commands.execute``'s targets)."""


def _sources(root: Path, packages: Iterable[str]) -> list[tuple[str, ast.Module]]:
    out = []
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            rel = f.relative_to(root).as_posix()
            out.append((rel, ast.parse(f.read_text(encoding="utf-8"), rel)))
    return out


def _module_of(rel: str) -> str:
    parts = rel[:-3].split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


# ---------------------------------------------------------------------------------------------- ops

def _op_names() -> frozenset[str]:
    return frozenset(commands.COMMANDS)


def _handler_classes() -> dict[tuple[str, str], frozenset[str]]:
    """(module, class) of each class a door's target is made of -> the handlers declared for that target."""
    out: dict[tuple[str, str], frozenset[str]] = {}
    for target in TARGETS:
        doors = {d for d, t in ((commands.API, ConsoleApp), (commands.GUI, ConsoleApp), (commands.ZENOH, RobotNode))
                 if t is target}
        declared = frozenset(c.handler for c in commands.COMMANDS.values() if c.doors & doors)
        for cls in target.__mro__:
            key = (cls.__module__, cls.__name__)
            out[key] = out.get(key, frozenset()) | declared
    return out


def _opish(e: ast.expr) -> bool:
    """Does ``e`` read an op's name: ``op``, ``x.op``, ``msg["op"]``, ``msg.get("op")``, ``cmd.name``,
    ``commands.name_of(req)``?"""
    if isinstance(e, ast.Name):
        return e.id == "op" or e.id.endswith("_op") or e.id in ("op_name", "opname")
    if isinstance(e, ast.Attribute):
        if e.attr == "op" or e.attr.endswith("_op"):
            return True
        return e.attr == "name" and isinstance(e.value, ast.Name) and e.value.id in ("cmd", "command", "c")
    if isinstance(e, ast.Subscript):
        return isinstance(e.slice, ast.Constant) and e.slice.value == "op"
    if isinstance(e, ast.Call):
        f = e.func
        if isinstance(f, ast.Attribute) and f.attr == "get" and e.args:
            return isinstance(e.args[0], ast.Constant) and e.args[0].value == "op"
        name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
        return name == "name_of"
    return False


def _literals(e: ast.expr) -> list[object]:
    if isinstance(e, ast.Constant):
        return [e.value]
    if isinstance(e, (ast.Tuple, ast.List, ast.Set)):
        return [x.value for x in e.elts if isinstance(x, ast.Constant)]
    return []


def _class_of(tree: ast.Module) -> dict[ast.AST, str]:
    """Each function definition's directly enclosing class name ('' at module level or nested in a function)."""
    out: dict[ast.AST, str] = {}
    for node in ast.walk(tree):
        body = node.body if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) else []
        for child in body:
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out[child] = node.name if isinstance(node, ast.ClassDef) else ""
    return out


def ops_outside_the_layer(root: Path) -> list[str]:
    """Where a module of console/ (but the command layer) handles an op by its name itself."""
    ops, classes = _op_names(), _handler_classes()
    bad: list[str] = []
    for rel, tree in _sources(root, ("console",)):
        if rel == LAYER:
            continue
        mod, owner = _module_of(rel), _class_of(tree)
        for node in ast.walk(tree):
            where = f"{rel}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith("op_"):
                if node.name not in classes.get((mod, owner.get(node, "")), frozenset()):
                    bad.append(f"{where} defines {node.name}, not a declared handler of a door's target")
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("op_"):
                bad.append(f"{where} names a handler {node.value!r}")
            elif isinstance(node, ast.JoinedStr) and node.values and _literals(node.values[0]) and \
                    str(_literals(node.values[0])[0]).startswith("op_"):
                bad.append(f"{where} builds a handler name {ast.unparse(node)}")
            elif isinstance(node, ast.Compare):
                sides = [node.left, *node.comparators]
                named = [v for s in sides for v in _literals(s) if v in ops]
                if named and any(_opish(s) for s in sides):
                    bad.append(f"{where} dispatches on op {named[0]!r}: {ast.unparse(node)[:80]}")
            elif isinstance(node, ast.match_case):
                named = [v for p in ast.walk(node.pattern) if isinstance(p, ast.MatchValue)
                         for v in _literals(p.value) if v in ops]
                if named:
                    bad.append(f"{rel}:{node.pattern.lineno} matches op {named[0]!r}")
            elif isinstance(node, ast.Dict):
                table = [k.value for k, v in zip(node.keys, node.values, strict=True)
                         if isinstance(k, ast.Constant) and k.value in ops
                         and isinstance(v, (ast.Lambda, ast.Attribute, ast.Name))]
                if len(table) >= 2:
                    bad.append(f"{where} maps ops {table[:3]} to callables")
    return bad


def test_no_op_is_handled_outside_the_command_layer():
    bad = ops_outside_the_layer(ROOT)
    assert bad == []


def test_the_handlers_are_read_from_the_source():
    """The check sees the real handlers where they are (ConsoleApp's mixins, RobotNode), so it is not vacuous."""
    classes = _handler_classes()
    found = {(_module_of(rel), n.name) for rel, tree in _sources(ROOT, ("console",))
             for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name.startswith("op_")}
    assert ("console.taskops", "op_modify") in found and ("console.robot", "op_modify") in found
    assert "op_modify" in classes[("console.taskops", "TaskOps")]
    assert "op_info" not in classes[("console.taskops", "TaskOps")]  # a Zenoh-only op: not the console's


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        f = tmp_path / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(textwrap.dedent(text))
    return tmp_path


OP_FIXTURES = {
    "a handler on a class no door runs": """
        class FleetConsole:
            def op_pause(self):
                return {}
        """,
    "an undeclared handler on a door's target": """
        class TaskOps:
            def op_teleport(self, x):
                return {}
        """,
    "a handler looked up by its name": """
        def handle(app, op, fields):
            return getattr(app, "op_" + op)(**fields)
        """,
    "a handler name built in an f-string": """
        def handle(app, op, fields):
            return getattr(app, f"op_{op}")(**fields)
        """,
    "a Zenoh door comparing the op": """
        def serve(node, msg):
            op = msg.get("op")
            if op == "pause":
                node.loop.pause()
        """,
    "an API door testing the op in a tuple": """
        def lane(msg):
            return "slow" if msg["op"] in ("modify", "revert") else "now"
        """,
    "a door reading the op's name from a request": """
        from console import commands
        def serve(req):
            return commands.name_of(req) != "step"
        """,
    "a door matching op names": """
        def serve(loop, op):
            match op:
                case "pause":
                    loop.pause()
                case _:
                    pass
        """,
    "a dispatch table": """
        def table(loop):
            return {"pause": loop.pause, "resume": loop.resume, "run_stop": lambda: loop.run_stop("x")}
        """,
}


@pytest.mark.parametrize("case", sorted(OP_FIXTURES))
def test_the_op_check_fails_on_a_door_that_handles_an_op_itself(tmp_path, case):
    root = _tree(tmp_path, {"console/taskops.py": OP_FIXTURES[case] if "TaskOps" in OP_FIXTURES[case] else "",
                            "console/door.py": "" if "TaskOps" in OP_FIXTURES[case] else OP_FIXTURES[case]})
    bad = ops_outside_the_layer(root)
    assert len(bad) >= 1, case


def test_the_op_check_passes_a_door_that_goes_through_the_layer(tmp_path):
    """What the doors do: decode, read the declaration, execute; results and errors may name an op."""
    root = _tree(tmp_path, {
        "console/door.py": """
            from console import commands
            def serve(target, msg):
                cmd = commands.command(msg.get("op"), commands.ZENOH)
                if cmd.via is commands.Via.SLOW:
                    return None
                req = commands.decode(cmd.name, {k: v for k, v in msg.items() if k != "op"}, commands.ZENOH)
                return {"event": "x", "state": 1}, commands.execute(target, req)
            def reply_kind(kind):
                return kind == "state"  # an error kind, not an op
            """,
        "console/taskops.py": """
            class TaskOps:
                def op_modify(self, spec, dry_run=False, give_way=()):
                    return {}
            """,
        # the command layer itself may build handler names
        LAYER: """
            def execute(target, name):
                return getattr(target, f"op_{name}")()
            """,
    })
    assert ops_outside_the_layer(root) == []


# ---------------------------------------------------------------------------------------------- executor state

STATE_CLASSES = frozenset({"Executor", "TaskState", "PropState"})
HOLDERS = frozenset({"executor", "tstate", "pstate"})
"""Attributes that hold one of those objects (a Session's ``executor``; an Executor's ``tstate``/``pstate``)."""
TAKE = frozenset({"get", "values", "items", "clone", "copy", "dry_copy"})
"""Calls on one of those objects (or their containers) whose result is (or holds) the same kind of state."""
MUTATE = frozenset({"update", "clear", "pop", "popitem", "setdefault", "append", "extend", "insert", "remove",
                    "discard", "add", "__setitem__", "__delitem__", "__setattr__"})


def _mentions_state_class(ann: ast.expr | None) -> bool:
    if ann is None:
        return False
    if isinstance(ann, ast.Constant) and isinstance(ann.value, str):
        return any(c in ann.value for c in STATE_CLASSES)
    return any((isinstance(n, ast.Name) and n.id in STATE_CLASSES) or
               (isinstance(n, ast.Attribute) and n.attr in STATE_CLASSES) for n in ast.walk(ann))


class _StateScope:
    """Which expressions of one module are executor state (see the module docstring)."""

    def __init__(self, tree: ast.Module):
        self.names: dict[ast.AST, set[str]] = {}  # function (or module) -> its state-valued names
        self.returns: dict[str, set[int | None]] = {}  # function name -> positions of its return that are state
        self.scope_of: dict[ast.AST, ast.AST] = {}
        self._index(tree, tree)
        for _ in range(3):  # returns feed names feed returns: a few rounds reach the fixpoint in practice
            for scope in [tree, *[n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]]:
                self._bind(scope)

    def _index(self, node: ast.AST, scope: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            self.scope_of[child] = scope
            inner = child if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) else scope
            self._index(child, inner)

    def is_state(self, e: ast.expr | None, scope: ast.AST) -> bool:
        if e is None:
            return False
        if isinstance(e, ast.Name):
            return e.id in self.names.get(scope, set())
        if isinstance(e, ast.Attribute):
            return e.attr in HOLDERS or self.is_state(e.value, scope)
        if isinstance(e, ast.Subscript):
            return self.is_state(e.value, scope)
        if isinstance(e, ast.IfExp):
            return self.is_state(e.body, scope) or self.is_state(e.orelse, scope)
        if isinstance(e, ast.Call):
            f = e.func
            if isinstance(f, ast.Name):
                return f.id in STATE_CLASSES or None in self.returns.get(f.id, set())
            if isinstance(f, ast.Attribute):
                if f.attr in STATE_CLASSES:
                    return True
                if f.attr in TAKE:
                    return self.is_state(f.value, scope)
                return None in self.returns.get(f.attr, set())
        return False

    def _position_is_state(self, call: ast.expr, i: int) -> bool:
        f = call.func if isinstance(call, ast.Call) else None
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
        return name is not None and i in self.returns.get(name, set())

    def _bind(self, scope: ast.AST) -> None:
        names = self.names.setdefault(scope, set())
        if isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = scope.args
            for arg in [*a.posonlyargs, *a.args, *a.kwonlyargs]:
                if _mentions_state_class(arg.annotation):
                    names.add(arg.arg)
        for node in ast.walk(scope):
            if self.scope_of.get(node) is not scope:
                continue
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                if _mentions_state_class(node.annotation) or self.is_state(node.value, scope):
                    names.add(node.target.id)
            elif isinstance(node, (ast.Assign, ast.NamedExpr)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    self._bind_target(t, node.value, scope, names)
            elif isinstance(node, (ast.For, ast.AsyncFor, ast.comprehension)):
                if self.is_state(node.iter, scope):
                    names |= {n.id for n in ast.walk(node.target) if isinstance(n, ast.Name)}
            elif isinstance(node, ast.withitem) and isinstance(node.optional_vars, ast.Name):
                if self.is_state(node.context_expr, scope):
                    names.add(node.optional_vars.id)
            elif isinstance(node, ast.Return) and isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef)):
                got = self.returns.setdefault(scope.name, set())
                if isinstance(node.value, ast.Tuple):
                    got |= {i for i, x in enumerate(node.value.elts) if self.is_state(x, scope)}
                elif self.is_state(node.value, scope):
                    got.add(None)

    def _bind_target(self, t: ast.expr, value: ast.expr, scope: ast.AST, names: set[str]) -> None:
        if isinstance(t, ast.Name) and self.is_state(value, scope):
            names.add(t.id)
        elif isinstance(t, (ast.Tuple, ast.List)):
            for i, x in enumerate(t.elts):
                if not isinstance(x, ast.Name):
                    continue
                if isinstance(value, (ast.Tuple, ast.List)) and i < len(value.elts):
                    hit = self.is_state(value.elts[i], scope)
                else:
                    hit = self._position_is_state(value, i)
                if hit:
                    names.add(x.id)


def state_writes_outside_core(root: Path) -> list[str]:
    """Where a module of sim2d/ or console/ writes an Executor's, TaskState's or PropState's state."""
    bad: list[str] = []
    for rel, tree in _sources(root, ("sim2d", "console")):
        scope = _StateScope(tree)
        for node in ast.walk(tree):
            here = scope.scope_of.get(node, tree)
            if isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Delete)):
                targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
                for t in targets:
                    for x in (t.elts if isinstance(t, (ast.Tuple, ast.List)) else [t]):
                        if isinstance(x, (ast.Attribute, ast.Subscript)) and scope.is_state(x.value, here):
                            bad.append(f"{rel}:{node.lineno} writes {ast.unparse(x)}")
            elif isinstance(node, ast.Call):
                f = node.func
                if isinstance(f, ast.Name) and f.id in ("setattr", "delattr") and node.args and \
                        scope.is_state(node.args[0], here):
                    bad.append(f"{rel}:{node.lineno} {f.id} on {ast.unparse(node.args[0])}")
                elif isinstance(f, ast.Attribute) and f.attr in MUTATE and \
                        isinstance(f.value, (ast.Attribute, ast.Subscript, ast.Name)) and scope.is_state(f.value, here):
                    bad.append(f"{rel}:{node.lineno} mutates {ast.unparse(f.value)} ({f.attr})")
    return bad


def test_no_module_outside_core_writes_executor_state():
    assert state_writes_outside_core(ROOT) == []


def test_the_state_check_sees_the_real_executors():
    """Not vacuous: the session's executors are recognised where it uses them (calls, not writes)."""
    tree = ast.parse((ROOT / "sim2d" / "task" / "session.py").read_text(encoding="utf-8"))
    scope = _StateScope(tree)
    fns = {n.name: n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert {"ex", "c"} <= scope.names[fns["refresh_forecast"]]  # unpacked from _predict_inputs()
    assert "ex" in scope.names[fns["task_view"]]  # a parameter annotated Executor


STATE_FIXTURES = {
    # sim2d/session.py before Executor.adopt_forecast (issue 20 §3): the predictor's result written into the executor
    "the forecast and the lost set written by the session": """
        from core.runtime import Executor
        class Session:
            def _predict_inputs(self, ex: Executor | None = None) -> tuple:
                ex = self.executor if ex is None else ex
                return (ex, ex.clone(), self.world.t)
            def refresh_forecast(self):
                ex, c, t = self._predict_inputs()
                fc = self.predictor.forecast(c, t)
                if self.executor is not ex:
                    return None
                ex.forecast = fc
                ex.lost = dict(fc.lost)
        """,
    "an attribute of session.executor": """
        def f(session):
            session.executor.speed_scale = 0.5
        """,
    "an augmented assignment through a local name": """
        def f(self):
            ex = self.executor
            ex.version += 1
        """,
    "a PropState's schedules by item": """
        def f(ex):
            for ps in ex.pstate.values():
                ps.schedules[1] = None
        """,
    "a TaskState built here and written": """
        from core.taskstate import TaskState
        def f():
            ts = TaskState()
            ts.violations = []
        """,
    "setattr on an annotated parameter": """
        from core import runtime
        def f(ex: runtime.Executor):
            setattr(ex, "lost", {})
        """,
    "a container of the executor cleared": """
        def f(self):
            self.executor.tstate.history.clear()
        """,
    "del of an executor attribute": """
        def f(self):
            del self.executor.forecast
        """,
}


@pytest.mark.parametrize("case", sorted(STATE_FIXTURES))
def test_the_state_check_fails_on_a_write_outside_core(tmp_path, case):
    root = _tree(tmp_path, {"sim2d/task/session.py": STATE_FIXTURES[case], "console/__init__.py": ""})
    assert len(state_writes_outside_core(root)) >= 1, case


def test_the_state_check_passes_calls_to_the_owner_and_writes_of_ones_own(tmp_path):
    root = _tree(tmp_path, {"sim2d/task/session.py": """
        from core.runtime import Executor
        class Session:
            def __init__(self, spec):
                ex = Executor(spec)
                self.executor = ex  # the session's own attribute
                self.task = ex.spec_text
            def refresh(self):
                ex = self.executor
                ex.adopt_forecast(self.predictor.forecast(ex.clone()))  # the owner writes
                snap = ex.snapshot()
                snap["t"] = 1.0  # a snapshot is a copy, not the executor's state
                self.options = ex.options
        """, "console/__init__.py": ""})
    assert state_writes_outside_core(root) == []
