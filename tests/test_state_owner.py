"""Control state only through its owner (issue: the session wrote ``ex.lost`` and ``ex.forecast``, and the
runtime wrote ``PropState.schedules``, behind core.taskstate's back): the executor's views are read-only
(writing through one raises), the predictor's results go in through ``Executor.adopt_forecast``, and no
module outside ``core`` assigns to, deletes or mutates executor state (read from the modules' ASTs)."""

from __future__ import annotations

import ast

import numpy as np
import pytest

from core.model import PointRobot
from core.parse import parse
from core.runtime import Executor
from core.vocabulary import POINT_ROBOT
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session
from tests.test_layers import ROOT

LAB = ROOT / "static" / "scenarios" / "lab.toml"
STATE = frozenset({"task", "pstate", "tstate", "schedules", "lost", "forecast", "obs_truth", "committed", "props",
                   "triggers", "observations", "runs", "_lost", "_blocked", "_given_way", "_impossible",
                   "_forecast", "guard"})
"""Attribute names of the executor's and its TaskState's control state."""
MUTATORS = frozenset({"update", "clear", "pop", "popitem", "setdefault", "append", "extend", "insert", "remove",
                      "discard", "add", "__setitem__", "__delitem__"})


@pytest.fixture(scope="module")
def ex() -> Executor:
    e = Executor(parse("F[0,10](x > 1) & G[0,20](y < 5)", POINT_ROBOT), POINT_ROBOT, PointRobot(1.0))
    e.step(0.0, np.zeros(2), np.zeros(0))
    return e


def test_the_executors_views_cannot_be_written_through(ex):
    name = next(iter(ex.props))
    with pytest.raises(TypeError):
        ex.props[name] = None  # type: ignore[index]
    with pytest.raises(AttributeError):
        ex.pstate[name].met_at = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        ex.pstate[name].schedules["k"] = "s"  # type: ignore[index]
    with pytest.raises(TypeError):
        ex.lost[name] = ex.task.props[name]  # type: ignore[index]
    with pytest.raises(AttributeError):
        ex.lost = {}  # type: ignore[misc]
    with pytest.raises(AttributeError):
        ex.forecast = None  # type: ignore[misc]
    with pytest.raises(TypeError):
        ex.tstate["t"] = None  # type: ignore[index]
    with pytest.raises(TypeError):
        ex.obs_truth["o"] = True  # type: ignore[index]
    runs = ex.runs
    assert isinstance(runs, tuple) and isinstance(runs[0].states, tuple)
    with pytest.raises(AttributeError):
        runs[0].states = ()  # type: ignore[misc]
    # reading still works, and sees the live state
    assert ex.pstate[name].armed_at == 0.0 and len(ex.pstate) == len(ex.props)


def test_the_session_hands_the_forecast_to_its_owner():
    s = Session(load_scenario(LAB), "F[0,20](d > 1.5) & F[0,30](d_obj < 1)", predict="sync")
    s.step(2)
    ex = s.executor
    bad = next(n for n, p in ex.props.items() if p.text == "F[0,20](d > 1.5)")
    assert ex.forecast is s.forecast_ and bad in ex.lost  # through adopt_forecast
    assert "beyond" in ex.lost_reason(bad)
    s.close()


# ---------------------------------------------------------------- no writer outside core (static)


def _chain(node: ast.AST) -> tuple[str | None, list[str]]:
    """(root name, attribute names from the root outwards) of ``a.b[c].d``: ('a', ['b', 'd'])."""
    names: list[str] = []
    while isinstance(node, (ast.Attribute, ast.Subscript)):
        if isinstance(node, ast.Attribute):
            names.append(node.attr)
        node = node.value
    return (node.id if isinstance(node, ast.Name) else None), names[::-1]


def _writes_state(target: ast.AST) -> bool:
    root, names = _chain(target)
    if not any(n in STATE for n in names):
        return False
    return not (root == "self" and len(names) == 1)  # the object's own attribute (or an item of it)


def state_writes(source: str, filename: str = "<src>") -> list[str]:
    """'line: text' of every assignment, augmented assignment, deletion or mutating call on executor state."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source, filename)):
        targets: list[ast.AST] = []
        if isinstance(node, ast.Assign):
            targets = list(node.targets)
        elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
            targets = [node.target]
        elif isinstance(node, ast.Delete):
            targets = list(node.targets)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in MUTATORS:
            targets = [node.func.value]
        flat = [e for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t])]
        if any(isinstance(t, (ast.Attribute, ast.Subscript)) and _writes_state(t) for t in flat):
            out.append((node.lineno, f"{node.lineno}: {ast.unparse(node)[:80]}"))
    return [w for _n, w in sorted(out)]


def test_the_checker_sees_writes_and_lets_reads_and_own_attributes_be():
    src = ("ex.lost = {}\n"
           "s.executor.forecast = fc\n"
           "ex.task.pstate[n].schedules[k] = v\n"
           "ex.lost.update(x)\n"
           "del ex.pstate[n]\n"
           "ex.pstate[n].met_at += 1\n"
           "self.executor.task.committed = True\n"
           "self.props = {}\n"             # a console object's own attribute: allowed
           "self.props[k] = v\n"
           "self.runs = 0\n"
           "y = ex.lost.get(n)\n"          # reads: allowed
           "ex.adopt_forecast(fc)\n")
    lines = [w.split(":")[0] for w in state_writes(src)]
    assert lines == ["1", "2", "3", "4", "5", "6", "7"]


@pytest.mark.parametrize("package", ["sim2d", "console"])
def test_no_module_outside_core_writes_executor_state(package):
    found = []
    for f in sorted((ROOT / package).rglob("*.py")):
        found += [f"{f.relative_to(ROOT).as_posix()}:{w}" for w in state_writes(f.read_text(encoding="utf-8"), str(f))]
    assert found == []


def test_the_checker_would_have_caught_the_sessions_old_writes():
    snippet = "with self._lock:\n    ex.forecast = fc\n    ex.lost = dict(fc.lost)\n    self.forecast_ = fc\n"
    assert [w.split(":")[0] for w in state_writes(snippet)] == ["2", "3"]
