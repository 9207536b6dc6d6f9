"""Issue 7, security: no eval/exec/unpickling of outside data, loopback binds by default, and the operator
token never printed or logged (the API's own logging is covered by tests/test_api.py; here: the CLI)."""

from __future__ import annotations

import ast
import inspect
import json
import os
import re
from pathlib import Path

import pytest
from conftest import ApiClient, console_process, free_port

from core.errors import RetaskError

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_FILES = sorted(
    [p for d in ("core", "sim2d", "console") for p in (ROOT / d).rglob("*.py")] + [ROOT / "run_console.py"]
)

FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__", "execfile"}
"""Builtins that run or load code (``re.compile`` etc. are attribute calls and not matched)."""
FORBIDDEN_MODULES = {"pickle", "cPickle", "_pickle", "marshal", "shelve", "dill", "cloudpickle", "joblib",
                     "jsonpickle", "yaml", "code", "codeop"}
FORBIDDEN_ATTRS = {
    ("builtins", "eval"), ("builtins", "exec"), ("builtins", "compile"), ("builtins", "__import__"),
    ("importlib", "import_module"), ("importlib", "__import__"), ("os", "system"), ("os", "popen"),
    ("numpy", "load"), ("np", "load"), ("pd", "read_pickle"), ("torch", "load"),
}
ALLOWED: dict[tuple[str, str], str] = {}
"""(file, what) -> why it is safe. Empty: there is no justified exception."""


def _violations(path: Path, root: Path = ROOT) -> list[tuple[str, int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    rel = str(path.relative_to(root))
    called = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    out = []
    for node in ast.walk(tree):
        what = None
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FORBIDDEN_CALLS:
                what = f"{f.id}()"
            elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and (f.value.id, f.attr) in \
                    FORBIDDEN_ATTRS:
                what = f"{f.value.id}.{f.attr}()"
            elif isinstance(f, ast.Attribute) and f.attr == "request_share_url":
                what = "request_share_url() (viser's share tunnel)"
            for kw in node.keywords:
                if kw.arg in ("shell", "allow_pickle") and not (isinstance(kw.value, ast.Constant)
                                                                and kw.value.value is False):
                    what = f"{kw.arg}=..."
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in FORBIDDEN_MODULES:
                    what = f"import {a.name}"
        elif isinstance(node, ast.ImportFrom):
            if node.module and node.module.split(".")[0] in FORBIDDEN_MODULES:
                what = f"from {node.module} import ..."
            elif node.module == "builtins" and {a.name for a in node.names} & FORBIDDEN_CALLS:
                what = "from builtins import eval/exec"
        elif isinstance(node, ast.Name) and node.id in FORBIDDEN_CALLS and id(node) not in called:
            what = f"reference to {node.id}"  # e.g. f = eval; f(text)
        if what is not None and (rel, what) not in ALLOWED:
            out.append((rel, node.lineno, what))
    return out


def test_the_scan_sees_every_package_file_and_would_catch_each_pattern(tmp_path):
    assert len(PACKAGE_FILES) > 20 and all(p.exists() for p in PACKAGE_FILES)
    assert {"core/parse.py", "sim2d/task/session.py", "console/api.py", "run_console.py"} <= {
        str(p.relative_to(ROOT)) for p in PACKAGE_FILES}
    bad = tmp_path / "bad.py"
    bad.write_text("import pickle\nfrom marshal import loads\nimport yaml\nimport builtins\nimport importlib\n"
                   "eval(x)\nexec(x)\ncompile(x, 'f', 'exec')\n__import__(x)\nbuiltins.eval(x)\n"
                   "importlib.import_module(x)\nf = eval\nsubprocess.run(x, shell=True)\n"
                   "np.load(p, allow_pickle=True)\nserver.request_share_url()\nre.compile(x)\n"
                   "subprocess.run(x, shell=False)\nobj.eval()\n")
    found = [w for _f, _l, w in _violations(bad, tmp_path)]
    assert found == ["import pickle", "from marshal import ...", "import yaml", "eval()", "exec()", "compile()",
                     "__import__()", "builtins.eval()", "importlib.import_module()", "reference to eval",
                     "shell=...", "allow_pickle=...", "request_share_url() (viser's share tunnel)"], found
    # (not re.compile, shell=False, nor a method that happens to be called eval)


def test_no_eval_exec_pickle_or_dynamic_import_in_the_package():
    found = [v for p in PACKAGE_FILES for v in _violations(p)]
    assert found == [], "\n".join(f"{f}:{ln}: {w}" for f, ln, w in found)


def test_text_grep_agrees_with_the_ast_scan():
    """A plain grep as a second opinion (comments and strings included): the only hits are re.compile and
    the like, i.e. a dotted call, never the bare builtin."""
    pat = re.compile(r"(?<![\w.])(eval|exec|compile|__import__)\s*\(|\b(pickle|marshal)\b")
    hits = []
    for p in PACKAGE_FILES:
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            if pat.search(line):
                hits.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()}")
    assert hits == [], "\n".join(hits)


def test_the_spot_helper_treats_a_formula_as_data(tmp_path):
    """Python in a formula sent to the Spot helper is refused as a bad formula and never runs."""
    from core.automata import translate_with_budget

    marker = tmp_path / "ran"
    for text in (f"__import__('pathlib').Path({str(marker)!r}).touch()",
                 f"F a & exec(\"open({str(marker)!r}, 'w')\")"):
        with pytest.raises(RetaskError):
            translate_with_budget(text, timeout_s=30.0)
    assert not marker.exists()


# ---------------------------------------------------------------- binds


def test_default_binds_are_loopback():
    from console.api import ApiServer
    from console.app import ConsoleApp
    from console.startup import build_parser
    from console.wire import is_loopback

    assert inspect.signature(ConsoleApp.__init__).parameters["host"].default == "127.0.0.1"
    assert inspect.signature(ApiServer.__init__).parameters["host"].default == "127.0.0.1"
    assert build_parser().parse_args([]).host == "127.0.0.1"
    assert build_parser().parse_args([]).token is None
    # that viser and the API bind the console's host only: test_console_process_binds_loopback_only_...;
    # that no share tunnel opens: tests/test_access.py::test_share_request_never_opens_the_tunnel
    for h in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        assert is_loopback(h), h
    for h in ("0.0.0.0", "::", "", "192.168.1.2", "example.org", "10.0.0.1"):
        assert not is_loopback(h), h


@pytest.mark.parametrize("args,warned", [
    (["--host", "0.0.0.0"], True),
    (["--host", "::"], True),
    (["--host", "192.168.1.20"], True),
    (["--host", "0.0.0.0", "--token", "s3cret-tok3n"], False),
    ([], False),
    (["--host", "localhost"], False),
])
def test_non_loopback_bind_without_token_warns(capsys, tmp_path, args, warned):
    from console.startup import main

    # a missing scenario makes main() return right after the checks, before anything binds
    open_access = [] if "--token" in args else ["--no-token"]  # no token at all must be asked for (issue 19)
    assert main([*args, *open_access, "--scenario", str(tmp_path / "missing.toml")]) == 2
    out = capsys.readouterr()
    assert ("WARNING" in out.err and "(not loopback) without a token" in out.err) == warned, out.err
    assert "s3cret-tok3n" not in out.out + out.err


def _listening(ports: set[int]) -> dict[int, set[str]]:
    """{port: {local address}} of LISTEN sockets on these ports, from /proc/net/tcp{,6}."""
    out: dict[int, set[str]] = {}
    for name, v6 in (("tcp", False), ("tcp6", True)):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            local, state = f[1], f[3]
            if state != "0A":  # LISTEN
                continue
            addr_hex, port_hex = local.split(":")
            port = int(port_hex, 16)
            if port not in ports:
                continue
            raw = bytes.fromhex(addr_hex)
            if v6:
                words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]
                b = b"".join(words)
                addr = ":".join(b[i:i + 2].hex() for i in range(0, 16, 2))
            else:
                addr = ".".join(str(x) for x in raw[::-1])
            out.setdefault(port, set()).add(addr)
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_console_process_binds_loopback_only_and_never_prints_the_token(tmp_path):
    """The real CLI, as an operator starts it: page and API listen on 127.0.0.1 only; the token appears
    nowhere in its output (stdout goes to journals and CI logs)."""
    token = "tok-" + os.urandom(8).hex()
    port, api_port = free_port(), free_port()
    args = ["--port", str(port), "--api-port", str(api_port), "--token", token, "--no-urdf", "--paused", "--no-log",
            "-v"]
    with console_process(args) as proc:
        listening = _listening({port, api_port})
        assert set(listening) == {port, api_port}, listening
        for p, addrs in listening.items():
            assert addrs == {"127.0.0.1"}, (p, addrs)
        # one unauthorized request so that the refusal path logs too
        c = ApiClient(f"ws://127.0.0.1:{api_port}")
        rep = c.call("step", n=1)
        assert rep["ok"] is False and rep["error"]["kind"] == "unauthorized"
        rep = c.raw(json.dumps({"id": 1, "op": "step", "n": 1, "token": token + "-wrong"}))
        assert rep["ok"] is False and token not in str(rep)
        c.close()
    output = proc.output
    assert "refused" in output  # the refusal was logged ...
    assert token not in output, [ln for ln in output.splitlines() if token in ln]  # ... without the token
