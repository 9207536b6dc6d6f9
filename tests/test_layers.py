"""Dependencies point one way, core <- sim2d.robot <- sim2d.task <- console (sim2d.robot: the robot interface and
the backends behind it; sim2d.task: session, runner, log and monitor above it): importing a layer never loads a
layer above it;
the project's modules import each other without a circle; and no function imports a project module to
get round one (the command line's per-command imports in console/cli.py are the one exception: they
choose what a command loads, see there)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ABOVE = {"core": ("sim2d", "console", "retask_static"), "sim2d.robot": ("sim2d.task", "console"),
         "sim2d": ("console",)}
PACKAGES = ("core", "sim2d", "console")
PROJECT = (*PACKAGES, "retask_static")
LAZY_OK = {"console/cli.py"}
"""Files whose functions may import project modules (the per-command dispatch)."""


def _loaded_above(package: str) -> list[str]:
    mods = sorted(m for m in _modules() if m == package or m.startswith(package + "."))  # sub-packages too
    above = ABOVE[package]
    code = (
        "import importlib, json, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if any(m == a or m.startswith(a + '.') for a in {above!r}))))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("package", sorted(ABOVE))
def test_a_layer_loads_nothing_above_it(package):
    assert _loaded_above(package) == []


# Inside core, the executor's modules import one way: taskstate <- prefailure <- modify <- runtime, and findMods
# (a pure AST diff) needs none of them. A module importing one to its right would load it here.
CORE_ORDER = {
    "core.findmods": ("core.taskstate", "core.prefailure", "core.modify", "core.runtime"),
    "core.taskstate": ("core.findmods", "core.prefailure", "core.modify", "core.runtime"),
    "core.prefailure": ("core.findmods", "core.modify", "core.runtime"),
    "core.modify": ("core.runtime",),
}


@pytest.mark.parametrize("module", sorted(CORE_ORDER))
def test_the_executor_modules_import_one_way(module):
    code = (f"import importlib, json, sys\nimportlib.import_module({module!r})\n"
            f"print(json.dumps(sorted(m for m in {CORE_ORDER[module]!r} if m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


# ---------------------------------------------------------------------------------------------- the import graph


def _modules() -> dict[str, Path]:
    """Every project module by dotted name (a package's ``__init__`` under the package's name)."""
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = f.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _imported(node: ast.Import | ast.ImportFrom, known: dict[str, Path], here: str) -> set[str]:
    """The project modules one import statement loads (``from core import ast`` loads core.ast)."""
    if isinstance(node, ast.Import):
        targets = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:  # relative (the project uses none): from the module's own package
            base = ".".join(filter(None, (here.split(".")[0], base)))
        targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
    out = set()
    for t in targets:
        while t and t not in known:
            t = t.rpartition(".")[0]
        if t:
            out.add(t)
    return out - {here}


def _imports(known: dict[str, Path]) -> tuple[dict[str, set[str]], list[str]]:
    """(module -> the project modules its module level imports, 'file:line imports X' inside functions)."""
    graph: dict[str, set[str]] = {}
    lazy: list[str] = []
    for name, path in known.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        graph[name] = set()
        rel = path.relative_to(ROOT).as_posix()
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            mods = _imported(node, known, name)
            if _at_module_level(tree, node):
                graph[name] |= mods
            elif mods and rel not in LAZY_OK:
                lazy.append(f"{rel}:{node.lineno} imports {', '.join(sorted(mods))}")
    return graph, lazy


def _at_module_level(tree: ast.Module, node: ast.AST) -> bool:
    """Is ``node`` run when the module is imported (top level, or inside a top-level if/try)?"""
    todo = list(tree.body)
    while todo:
        n = todo.pop()
        if n is node:
            return True
        if isinstance(n, (ast.If, ast.Try)):
            todo.extend([*n.body, *n.orelse, *getattr(n, "finalbody", []),
                         *(s for h in getattr(n, "handlers", []) for s in h.body)])
    return False


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_a_circle_and_only_one():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


def test_the_import_reader_sees_module_level_and_function_level_imports(tmp_path):
    (tmp_path / "core").mkdir()
    (tmp_path / "core" / "a.py").write_text("from core import b\n\ndef f():\n    from core.b import x\n")
    tree = ast.parse((tmp_path / "core" / "a.py").read_text())
    known = {"core.a": tmp_path / "core" / "a.py", "core.b": tmp_path / "core" / "b.py"}
    top, inner = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert _imported(top, known, "core.a") == _imported(inner, known, "core.a") == {"core.b"}
    assert _at_module_level(tree, top) and not _at_module_level(tree, inner)


def test_no_import_circle_between_project_modules():
    graph, _ = _imports(_modules())
    assert graph["console.app"] >= {"console.api", "console.gui", "console.taskops"}  # the graph is read
    assert _cycles(graph) == []


@pytest.mark.parametrize("package", PACKAGES)
def test_no_function_imports_a_project_module(package):
    _, lazy = _imports(_modules())
    assert [x for x in lazy if x.startswith(f"{package}/")] == []


# ---------------------------------------------------------------------------------------------- robot backends

BACKEND_MODULES = ("sim2d.robot.pymunk_lab", "sim2d.robot.mujoco_stretch")
"""The implementations of sim2d.robot.interface.RobotBackend (the things that move)."""
BACKEND_MAY_IMPORT = {"sim2d.robot.interface", "sim2d.robot.stretch"}
"""What a backend may import of the project besides core: the interface and the Stretch's names and limits."""


def test_backends_import_core_and_the_shared_value_modules_only():
    graph, _ = _imports(_modules())
    for b in BACKEND_MODULES:
        assert graph[b], f"{b}: the import graph was not read"
        assert {m for m in graph[b] if not m.startswith("core")} <= BACKEND_MAY_IMPORT, b
    # the interface itself and the value modules never import a backend, nor does anything in core
    for name, deps in graph.items():
        if name.startswith("core") or name in BACKEND_MAY_IMPORT:
            assert not deps & set(BACKEND_MODULES), f"{name} imports a backend"
