"""Shared fixtures. Console section: free ports, a ConsoleApp factory on the real Session, an API client."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

# Why: with PYTHONDONTWRITEBYTECODE set (this machine sets it) every run re-compiled the project and
# re-ran pytest's assertion rewriting over all of tests/ (~14 k lines): most of a 30-50 s collection at
# load 10+. The caches go to __pycache__ (git-ignored), written atomically, so parallel runs are safe.
sys.dont_write_bytecode = False

ROOT = Path(__file__).resolve().parent.parent

# ---------------------------------------------------------------------------------------------- console

LAB = ROOT / "static" / "scenarios" / "lab.toml"
ARTIFACTS = ROOT / "tests" / "artifacts"


def free_port() -> int:
    """A TCP port that was free on 127.0.0.1 a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


WAIT_S = 90.0
"""How long a test waits for a condition before it fails: generous, since a wait ends as soon as its
condition holds (a loaded 2-core CI machine is slow, never wrong)."""


class ApiClient:
    """Synchronous client for the console's JSON websocket API (docs/api.md).

    ``call(op, **fields)`` sends one request and returns its reply; telemetry messages that arrive in
    between are kept in ``self.telemetry``. A reply is waited for up to ``timeout`` (WAIT_S): at load 30 a
    dry run queued behind four others took over 30 s (tests/test_runstop.py failed on it).
    """

    def __init__(self, url: str, token: str | None = None, timeout: float = WAIT_S):
        from websockets.sync.client import connect

        self.ws = connect(url, max_size=None, open_timeout=10, compression=None)
        self.token = token
        self.timeout = timeout
        self.telemetry: list[dict] = []
        self._id = 0

    def send_raw(self, text: str | bytes) -> None:
        self.ws.send(text)

    def recv(self, timeout: float | None = None) -> dict:
        return json.loads(self.ws.recv(timeout=self.timeout if timeout is None else timeout))

    def reply(self, timeout: float | None = None) -> dict:
        """The next message that is a reply (not telemetry)."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            msg = self.recv(max(0.01, deadline - time.monotonic()))
            if "type" in msg:
                self.telemetry.append(msg)
                if len(self.telemetry) > 2000:
                    del self.telemetry[:1000]
                continue
            return msg

    def raw(self, text: str | bytes) -> dict:
        self.send_raw(text)
        return self.reply()

    def call(self, op: str, *, token: bool = True, **fields) -> dict:
        self._id += 1
        req = {"id": self._id, "op": op, **fields}
        if token and self.token is not None:
            req["token"] = self.token
        self.ws.send(json.dumps(req))
        rep = self.reply()
        assert rep.get("id") == self._id, rep
        return rep

    def ok(self, op: str, **fields) -> dict:
        """``call`` that must succeed; returns ``result``."""
        rep = self.call(op, **fields)
        assert rep["ok"] is True, rep
        return rep["result"]

    def close(self) -> None:
        self.ws.close()


class _ConsoleFactory:
    """``factory(scenario=LAB, token=None, *, spec_text=None, session=None, **ConsoleApp kwargs) -> app``.

    Starts a ConsoleApp on free ports around the real ``sim2d.task.session.Session``, paused by default and
    drawn with primitives (no URDF) for speed. ``close()`` stops every app it started.
    """

    def __init__(self):
        self.apps = []

    def __call__(self, scenario=LAB, token=None, *, spec_text=None, session=None, **kw):
        from console.app import ConsoleApp
        from sim2d.robot.scenario import load_scenario
        from sim2d.task.session import Session

        if session is None:
            sc = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
            session = Session(sc, spec_text)
        kw.setdefault("paused", True)
        kw.setdefault("urdf", False)
        app = ConsoleApp(session, port=free_port(), api_port=free_port(), token=token, **kw)
        app.start()
        self.apps.append(app)
        return app

    def close(self) -> None:
        for app in self.apps:
            app.stop()
        self.apps.clear()


@pytest.fixture
def make_console():
    """A console factory whose apps live for one test (see ``_ConsoleFactory``)."""
    f = _ConsoleFactory()
    yield f
    f.close()


@pytest.fixture(scope="module")
def make_console_module():
    """A console factory whose apps live for the whole test module."""
    f = _ConsoleFactory()
    yield f
    f.close()


@pytest.fixture(scope="module")
def api(console):
    """An API client (no token) of the module's own ``console`` fixture: each browser test module defines
    its console; a module whose console needs a token defines its own ``api``."""
    c = ApiClient(console.api_url)
    yield c
    c.close()


@pytest.fixture
def api_client():
    """Factory: ``api_client(app, token=...) -> ApiClient``; all closed at teardown."""
    clients = []

    def connect(app, token=None):
        c = ApiClient(app.api_url, token)
        clients.append(c)
        return c

    yield connect
    for c in clients:
        try:
            c.close()
        except Exception:
            pass


def wait_until(fn, what: str = "condition", timeout: float = WAIT_S):
    """Poll ``fn()`` until it returns something true and return that; AssertionError naming ``what``
    after ``timeout`` seconds. Why: a test that sleeps a fixed time, or counts another thread's work,
    fails on a loaded machine; one that waits for the condition it needs does not."""
    deadline = time.monotonic() + timeout
    while True:
        v = fn()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.02)


class FakeClock:
    """A clock that stands still until a test moves it: ``clock()`` is ``clock.t``; ``advance(dt)``."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


@pytest.fixture
def clocked_api():
    """Factory: ``clocked_api(app, clock) -> ws URL`` of a second ApiServer around ``app`` whose rate limits
    run on ``clock`` (a ``FakeClock``): a flood's outcome is then exact, whatever the machine's speed."""
    from console.api import ApiServer

    servers = []

    def start(app, clock) -> str:
        srv = ApiServer(app, host="127.0.0.1", port=free_port(), clock=clock)
        srv.start()
        servers.append(srv)
        return f"ws://127.0.0.1:{srv.port}"

    yield start
    for srv in servers:
        srv.stop()


# ---------------------------------------------------------------------------------------------- a console process

STARTED = "Ctrl-C to quit"
"""The console's last start-up line: page, API and log are up once it is printed."""


class ConsoleProcess:
    """``retask console`` (run_console.py) as a child process; everything it printed is in ``lines``."""

    def __init__(self, args: list[str], *, cwd: Path = ROOT, env: dict | None = None):
        env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        if not {"--token", "--token-file", "--no-token"} & set(args) and env.get("RETASK_TOKEN") is None:
            args = [*args, "--no-token"]  # a console with no token must say so (issue 19 §4)
        self.proc = subprocess.Popen([sys.executable, str(ROOT / "run_console.py"), *args], cwd=cwd, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_started(self, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not any(STARTED in ln for ln in self.lines):
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line)
        assert any(STARTED in ln for ln in self.lines), self.output

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> str:
        """Send ``sig`` (Ctrl-C), wait for the process to end (killed after ``timeout``); all of its output."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rest, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rest, _ = self.proc.communicate()
        self.lines.append(rest or "")
        return self.output


@contextlib.contextmanager
def console_process(args: list[str], *, cwd: Path = ROOT, env: dict | None = None, stop: int = signal.SIGINT):
    """A started console process for the block, stopped with ``stop`` after it (even when the block fails)."""
    p = ConsoleProcess(args, cwd=cwd, env=env)
    try:
        p.wait_started()
        yield p
    finally:
        p.stop(stop)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Expose each phase's report as ``item.rep_<phase>`` (browser tests screenshot on failure)."""
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)
