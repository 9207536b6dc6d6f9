"""Shared fixtures. Console section: free ports, a ConsoleApp factory on the real Session, an API client."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# ---------------------------------------------------------------------------------------------- console

LAB = ROOT / "static" / "scenarios" / "lab.toml"
ARTIFACTS = ROOT / "tests" / "artifacts"


def free_port() -> int:
    """A TCP port that was free on 127.0.0.1 a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ApiClient:
    """Synchronous client for the console's JSON websocket API (docs/api.md).

    ``call(op, **fields)`` sends one request and returns its reply; telemetry messages that arrive in
    between are kept in ``self.telemetry``.
    """

    def __init__(self, url: str, token: str | None = None, timeout: float = 30.0):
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

    Starts a ConsoleApp on free ports around the real ``sim2d.session.Session``, paused by default and
    drawn with primitives (no URDF) for speed. ``close()`` stops every app it started.
    """

    def __init__(self):
        self.apps = []

    def __call__(self, scenario=LAB, token=None, *, spec_text=None, session=None, **kw):
        from console.app import ConsoleApp
        from sim2d.scenario import load_scenario
        from sim2d.session import Session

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


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Expose each phase's report as ``item.rep_<phase>`` (browser tests screenshot on failure)."""
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)
