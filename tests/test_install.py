"""Issue 14 §8: a regular (non-editable) install runs the built-in lab with no checkout.

The wheel is built from a copy of the sources (the checkout is left clean) without build isolation, and
installed without dependencies into a fresh venv made outside the repo; the third-party dependencies
come from the project's environment through a .pth line (added to sys.path after the venv's own
site-packages, and a .pth line is not itself a site dir, so the editable install's finder there is never
loaded). Everything runs from an empty folder, so nothing can be found relative to the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest
from conftest import ApiClient, free_port

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("pyproject.toml", "README.md", "core", "sim2d", "console", "static")


def _run(args: list, cwd: Path, env: dict, timeout: float = 120.0) -> subprocess.CompletedProcess:
    out = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{args}: rc {out.returncode}\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}"
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    """``{"bin": venv/bin, "py": its python, "cwd": an empty folder, "env": a clean environment}``."""
    tmp = tmp_path_factory.mktemp("install")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "PIP_"))}
    src = tmp / "src"
    src.mkdir()
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "artifacts")
    for name in SOURCES:
        p = ROOT / name
        (shutil.copytree(p, src / name, ignore=skip) if p.is_dir() else shutil.copy2(p, src / name))
    dist = tmp / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    _run([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index", "-w", dist, src], tmp, env)
    (wheel,) = dist.glob("retask-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp, env)
    py = venv / "bin" / "python"
    _run([*pip, "--python", py, "install", "-q", "--no-deps", "--no-index", wheel], tmp, env)
    where = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    purelib = Path(_run([py, "-c", where], tmp, env).stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (purelib / "_retask_test_deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    shutil.rmtree(src)  # nothing of the sources is left to fall back on
    cwd = tmp / "elsewhere"
    cwd.mkdir()
    return {"bin": venv / "bin", "py": py, "cwd": cwd, "env": env, "purelib": purelib}


def test_the_installed_packages_are_the_wheels_not_the_checkout(installed):
    code = "import core, sim2d, console, retask_static; print(core.__file__, retask_static.root())"
    out = _run([installed["py"], "-c", code], installed["cwd"], installed["env"]).stdout.split()
    for path in out:
        assert Path(path).is_relative_to(installed["purelib"]), out
    assert (Path(out[1]) / "scenarios" / "lab.toml").is_file()
    # the page script is an asset of console.gui: the installed page has it
    code = "from console.gui.page import page_script; print('SEL' in page_script())"
    assert _run([installed["py"], "-c", code], installed["cwd"], installed["env"]).stdout.strip() == "True"


def test_installed_sim_runs_a_shipped_demo_by_name_and_by_repo_path(installed):
    retask = installed["bin"] / "retask"
    cwd, env = installed["cwd"], installed["env"]
    out = _run([retask, "sim", "lab", "--script", "demo0", "--json"], cwd, env)
    res = json.loads(out.stdout)
    assert res["ok"] is True and res["satisfied"] is True, res
    assert res["final"]["placed_on"] == {"obj1": "dep1"}, res["final"]
    # the README's command, typed from a folder that has no static/ in it
    args = ["sim", "static/scenarios/lab_far.toml", "--script", "static/scripts/demo1.toml", "--json"]
    res = json.loads(_run([retask, *args], cwd, env).stdout)
    assert res["ok"] is True and res["satisfied"] is True, res
    assert [m["kinds"] for m in res["modifications"] if m["ok"]] == [["timing"]], res["modifications"]
    # a name that ships nowhere is refused, naming what was typed and what is built in
    bad = subprocess.run([retask, "sim", "labb"], cwd=cwd, env=env, capture_output=True, text=True, timeout=60)
    want = "labb: no such scenario file (built-in: lab, lab_far, lab_fleet)"
    assert bad.returncode == 2 and want in bad.stderr, bad.stderr


def test_installed_check_finds_a_shipped_spec_and_its_declared_scenario(installed):
    out = _run([installed["bin"] / "retask", "check", "collect", "--json"], installed["cwd"], installed["env"])
    res = json.loads(out.stdout)
    # d_obj, d_dep and dep1 are names of the lab: the spec's "# scenario: ../scenarios/lab.toml" line was
    # followed inside the installed package (a point robot knows none of them)
    assert res["ok"] is True and len(res["automata"]) == 5, res
    assert res["propositions"][0]["text"] == "F[0,30](d_obj < 1)", res["propositions"]


def test_installed_console_serves_the_built_in_lab(installed):
    port, api_port = free_port(), free_port()
    args = [installed["bin"] / "retask", "console", "--port", port, "--api-port", api_port, "--paused", "--no-token"]
    proc = subprocess.Popen([str(a) for a in args], cwd=installed["cwd"], env=installed["env"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = None
    try:
        deadline = time.monotonic() + 90
        while client is None:
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, "the console's API did not answer within 90 s"
            try:
                client = ApiClient(f"ws://127.0.0.1:{api_port}")
            except OSError:
                time.sleep(0.2)
        assert client.ok("ping") == {"pong": True}
        state = client.ok("state")
        assert set(state["entities"]) == {"obj1", "obj2", "dep1", "dep2", "cone1", "cone2"}, state["entities"]
    finally:
        if client is not None:
            client.close()
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()


def test_resolve_prefers_an_existing_file_then_a_shipped_name(tmp_path, monkeypatch):
    import retask_static

    monkeypatch.chdir(tmp_path)  # no static/ here
    lab = retask_static.root() / "scenarios" / "lab.toml"
    for name in ("lab", "lab.toml", "static/scenarios/lab.toml", "some/checkout/static/scenarios/lab.toml"):
        assert retask_static.resolve("scenario", name) == str(lab), name
    assert retask_static.resolve("script", "demo3") == str(retask_static.root() / "scripts" / "demo3.toml")
    assert retask_static.resolve("spec", "collect") == str(retask_static.root() / "specs" / "collect.stl")
    # what ships nowhere, or is a path elsewhere, comes back as typed (the loader's error names it)
    for name in ("labb", "other/lab.toml", "../scenarios/lab.toml", "lab.stl", "-"):
        assert retask_static.resolve("scenario", name) == name
    assert retask_static.resolve("spec", "lab") == "lab"  # a scenario's name is not a spec's
    # a file of that name in the working folder wins over the built-in
    (tmp_path / "lab").write_text("name = 'mine'\n")
    assert retask_static.resolve("scenario", "lab") == "lab"
    assert retask_static.names("scenario") == ["lab", "lab_far", "lab_fleet"]
    assert retask_static.hint("script") == " (built-in: demo0, demo1, demo2, demo3, demo4)"
