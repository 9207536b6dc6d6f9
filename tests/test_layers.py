"""Dependencies point one way, core <- sim2d <- console: importing a layer never loads a layer above it."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ABOVE = {"core": ("sim2d", "console", "retask_static"), "sim2d": ("console",)}


def _loaded_above(package: str) -> list[str]:
    mods = [f"{package}.{m.name}" for m in pkgutil.iter_modules([str(ROOT / package)])]
    code = (
        "import importlib, json, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {ABOVE[package]!r})))"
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
