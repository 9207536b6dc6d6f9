"""Issue 19 §4, the smaller edges: token sources, log file modes, connection bounds, located log errors."""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
import time

import pytest

from console.startup import build_parser, main
from console.wire import MAX_TOKEN_FILE_BYTES, TOKEN_ENV, resolve_token
from sim2d.task.mcap_log import McapLog


def _args(*argv):
    return build_parser().parse_args(list(argv))


# ---------------------------------------------------------------------------------------------- the token


@pytest.mark.parametrize("value", ["", "   ", "\t \t"])
def test_an_empty_or_blank_token_in_the_environment_is_refused(value):
    with pytest.raises(ValueError, match=rf"\${TOKEN_ENV} is set but (empty|only white space).*--no-token"):
        resolve_token(_args(), {TOKEN_ENV: value})


def test_a_blank_token_flag_is_refused_and_no_token_cannot_hide_a_set_token():
    with pytest.raises(ValueError, match="only white space"):
        resolve_token(_args("--token", "  "), {})
    with pytest.raises(ValueError, match="--no-token asks for open access"):
        resolve_token(_args("--no-token"), {TOKEN_ENV: "tok"})
    assert resolve_token(_args("--no-token"), {}) == (None, [])
    with pytest.raises(SystemExit):
        _args("--no-token", "--token", "x")


def test_console_without_a_token_refuses_to_start_unless_no_token(capsys, monkeypatch):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert main(["--port", "1", "--no-urdf"]) == 2  # refused before anything binds
    err = capsys.readouterr().err
    assert "no operator token" in err and "--no-token" in err
    monkeypatch.setenv(TOKEN_ENV, "")
    assert main(["--port", "1", "--no-urdf"]) == 2
    assert "is set but empty" in capsys.readouterr().err


def _resolve_within(args, timeout=60.0):
    """resolve_token in a thread: a hang (the bug) fails the test instead of blocking the suite."""
    out: dict = {}

    def run():
        try:
            out["value"] = resolve_token(args, {})
        except BaseException as e:  # noqa: BLE001 - handed to the test
            out["error"] = e

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(timeout)
    assert not th.is_alive(), "resolve_token did not return"
    return out


def test_token_file_must_be_a_small_regular_file(tmp_path):
    out = _resolve_within(_args("--token-file", "/dev/zero"))
    assert isinstance(out.get("error"), ValueError) and "not a regular file" in str(out["error"])
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)  # opening it blocking would wait for a writer forever
    out = _resolve_within(_args("--token-file", str(fifo)))
    assert isinstance(out.get("error"), ValueError) and "not a regular file" in str(out["error"])
    out = _resolve_within(_args("--token-file", str(tmp_path)))
    assert isinstance(out.get("error"), ValueError)
    big = tmp_path / "big"
    big.write_text("x" * (MAX_TOKEN_FILE_BYTES + 1))
    out = _resolve_within(_args("--token-file", str(big)))
    assert isinstance(out.get("error"), ValueError) and f"longer than {MAX_TOKEN_FILE_BYTES}" in str(out["error"])
    ok = tmp_path / "tok"
    ok.write_text("  secret-tok \n")
    ok.chmod(0o600)
    assert _resolve_within(_args("--token-file", str(ok)))["value"] == ("secret-tok", [])


# ---------------------------------------------------------------------------------------------- log files


@pytest.mark.parametrize("exclusive", [True, False])
def test_logs_and_their_rotated_parts_are_created_0600(tmp_path, exclusive):
    path = tmp_path / "run.mcap"
    if not exclusive:
        path.write_bytes(b"")
        path.chmod(0o644)  # an older file the log overwrites is narrowed too
    old = os.umask(0o022)
    try:
        log = McapLog(path, max_bytes=2000, exclusive=exclusive, chunk_size=256)
        for i in range(200):
            log.write("/event", i * 0.05, {"name": "e", "value": None, "pad": "x" * 50})
        log.close()
    finally:
        os.umask(old)
    assert len(log.paths) > 1
    for p in log.paths:
        assert stat.S_IMODE(os.stat(p).st_mode) == 0o600, p


# ---------------------------------------------------------------------------------------------- connections


def _hold(port: int, source: str = "127.0.0.1") -> socket.socket:
    """A slowloris socket: connected, half an HTTP request, never the rest."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind((source, 0))
    s.settimeout(30)
    s.connect(("127.0.0.1", port))
    s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
    return s


def _closed_by_server(s: socket.socket, timeout: float = 90.0) -> bool:
    s.settimeout(timeout)
    try:
        return s.recv(1024) == b""
    except (ConnectionResetError, BrokenPipeError):
        return True
    except TimeoutError:
        return False


def _run_stop_from(api_port: int, source: str) -> dict:
    from websockets.sync.client import connect

    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind((source, 0))
    s.settimeout(30)
    s.connect(("127.0.0.1", api_port))
    with connect(f"ws://127.0.0.1:{api_port}", sock=s, open_timeout=30) as ws:
        ws.send(json.dumps({"op": "run_stop", "id": 1, "reason": "test"}))
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            msg = json.loads(ws.recv(timeout=90))
            if msg.get("id") == 1:
                return msg
    raise AssertionError("no reply to run_stop")


@pytest.mark.parametrize("which", ["page", "api"])
def test_one_address_holds_at_most_its_cap_and_run_stop_still_gets_a_socket(make_console, which):
    # three unfinished upgrades per address at most; headers never time out within the test
    app = make_console(max_pending_per_address=3, header_s=600.0)
    port = app.port if which == "page" else app.api_port
    held = [_hold(port) for _ in range(3)]
    try:
        extra = _hold(port)
        assert _closed_by_server(extra), "a 4th connection from the same address was kept"
        extra.close()
        for s in held:  # the three within the cap are still open
            s.settimeout(0.2)
            with pytest.raises(TimeoutError):
                s.recv(1)
        # another address is not affected by the first one's flood: RUN-STOP goes through
        assert _run_stop_from(app.api_port, "127.0.0.2")["ok"] is True
    finally:
        for s in held:
            s.close()
    # the cap is given back as they close: the flooded address connects again
    deadline = time.monotonic() + 90
    while True:
        try:
            assert _run_stop_from(app.api_port, "127.0.0.1")["ok"] is True
            break
        except (OSError, AssertionError, ConnectionError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_one_address_holds_at_most_its_cap_of_open_api_connections(make_console):
    from conftest import ApiClient
    from websockets.exceptions import ConnectionClosed, InvalidHandshake

    app = make_console(max_per_address=3)
    clients = [ApiClient(app.api_url) for _ in range(3)]
    try:
        with pytest.raises((InvalidHandshake, ConnectionClosed, OSError, EOFError)):
            ApiClient(app.api_url).ok("state")
        assert _run_stop_from(app.api_port, "127.0.0.2")["ok"] is True  # another address is not affected
        assert all(c.ok("state")["console"]["mode"] for c in clients)  # the three within the cap carry on
    finally:
        for c in clients:
            c.close()


@pytest.mark.parametrize("which", ["page", "api"])
def test_a_connection_without_its_headers_is_closed_after_the_header_timeout(make_console, which):
    # the viser hello wait (300 s) made websockets' open_timeout 310 s: the header bound is separate now
    app = make_console(max_pending_per_address=8, header_s=1.0, client_hello_s=300.0)
    port = app.port if which == "page" else app.api_port
    held = [_hold(port) for _ in range(3)]
    try:
        for s in held:
            assert _closed_by_server(s, timeout=60.0), "a connection that never sent its headers was kept"
    finally:
        for s in held:
            s.close()
    assert _run_stop_from(app.api_port, "127.0.0.1")["ok"] is True


# ---------------------------------------------------------------------------------------------- replay dialog


def test_the_replay_dialogs_path_box_is_each_browsers_own_and_a_locked_one_changes_nothing(make_console, tmp_path,
                                                                                          monkeypatch):
    from _viser_probe import ViserProbe, wait_until
    from conftest import LAB

    from sim2d.robot.scenario import load_scenario
    from sim2d.task.session import Session

    token = "dialog-token"
    runs = tmp_path / "runs"
    runs.mkdir()
    for name in ("a.mcap", "b.mcap"):
        McapLog(runs / name).close()
    session = Session(load_scenario(LAB), log=McapLog(runs / "live.mcap"))
    app = make_console(LAB, token=token, session=session, urdf=False)
    opened: list[str] = []
    monkeypatch.setattr(app, "op_open_replay", lambda path: opened.append(path) or {"path": path, "url": "-"})
    gui = app.gui
    probes = []
    try:
        ids = []
        for _ in range(2):
            before = set(gui._log_paths)
            p = ViserProbe(app.url)
            probes.append(p)
            p.camera()
            wait_until(lambda b=before: set(gui._log_paths) - b, 90, "the browser's own path box")
            ids.append(max(set(gui._log_paths) - before))
        (a, b), (a_id, b_id) = probes, ids
        box, btn = gui._access[b_id]
        b.gui(box._impl.uuid, value=token)
        wait_until(lambda: box.value == token, 90, "token typed")
        b.click(btn._impl.uuid)
        wait_until(lambda: b_id in gui._unlocked, 90, "B unlocked")
        pa, pb = gui._log_paths[a_id], gui._log_paths[b_id]
        assert pa._impl.uuid != pb._impl.uuid
        # locked A types a path into its box and into B's, and picks another log in the shared dropdown
        a.gui(pa._impl.uuid, value="/etc/a-locked-path.mcap")
        a.gui(pb._impl.uuid, value="/etc/a-locked-path.mcap")
        wait_until(lambda: pa.value == "/etc/a-locked-path.mcap", 90, "A's own box")
        picked = gui.log_pick.value
        other = next(o for o in gui._log_opts if o != picked)
        a.gui(gui.log_pick._impl.uuid, value=other)
        a.wait_for(lambda m: m.get("type") == "NotificationShowMessage" and "Locked" in str(m), 90, "'Locked' to A")
        wait_until(lambda: gui.log_pick.value == picked, 90, "the locked choice put back")
        assert pb.value == ""  # A's text never reached B
        # B opens a replay: the picked log, not A's text
        b.click(gui.b_open_replay._impl.uuid)
        wait_until(lambda: opened, 90, "B's open replay")
        assert opened == [picked]
        # A's click is refused at the door
        a.click(gui.b_open_replay._impl.uuid)
        wait_until(lambda: any(r.client_id == a_id and r.label == "Open replay" and "locked" in r.detail
                               for r in gui.actions.recent(20)), 90, "A's click refused")
        assert opened == [picked]
        b.gui(pb._impl.uuid, value=str(runs / "b.mcap"))
        wait_until(lambda: pb.value == str(runs / "b.mcap"), 90, "B's own path")
        b.click(gui.b_open_replay._impl.uuid)
        wait_until(lambda: len(opened) == 2, 90, "B's second open")
        assert opened[1] == str(runs / "b.mcap")
    finally:
        for p in probes:
            p.close()
