"""Issue 10 §2, only the right people act: Origin on both websockets, every GUI input gated like the buttons
(per-client drafts, a size cap, no shared-prop rewrites, drags put back, no share tunnel), the token from
the environment or a file, and a bounded cost per viser client that stops reading.

viser is driven from Python with its own wire protocol (tests/_viser_probe.py), as a page or an attacker
would; the consoles are real (Session, viser, the JSON API) on free ports."""

from __future__ import annotations

import gc
import os
import re
import signal
import time
import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest
import viser
from _viser_probe import ViserProbe, stalled_socket, wait_until
from conftest import LAB, ApiClient, console_process, free_port
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from console.guard import (
    WINDOW_BYTES,
    OriginPolicy,
    inbound_refusal,
    normalise_origin,
    own_origins,
    payload_bytes,
    traced_send_path_bytes,
    viser_connections,
)

TOKEN = "access-token-5150"
FOREIGN = "http://evil.example"


def _open(url: str, origin: str | None, viser_proto: bool) -> bool:
    """True when the websocket upgrade is accepted, False when refused with HTTP 403."""
    sub = [f"viser-v{viser.__version__}"] if viser_proto else None
    try:
        ws = connect(url, additional_headers={"Origin": origin} if origin else None, subprotocols=sub,
                     open_timeout=20)
    except InvalidStatus as e:
        assert e.response.status_code == 403, e.response.status_code
        return False
    ws.close()
    return True


@pytest.fixture(scope="module")
def locked(make_console_module):
    """One console with a token for the GUI tests (paused, primitives)."""
    return make_console_module(LAB, token=TOKEN, paused=True, urdf=False)


@pytest.fixture
def probes(locked):
    made = []

    def make(origin=None, *, camera=True):
        p = ViserProbe(locked.url, origin)
        made.append(p)
        if camera:
            # a new client id, not a larger count: the previous test's probes may leave meanwhile
            before = set(locked.server.get_clients())
            p.camera()
            wait_until(lambda: set(locked.server.get_clients()) - before, what="the probe registered by viser")
        return p

    yield make
    for p in made:
        p.close()


def _newest_client(app, before: set[int]) -> int:
    wait_until(lambda: set(app.gui._drafts) - before, what="a draft for the new client")
    return max(set(app.gui._drafts) - before)


def _probe_with_id(app, probes, origin=None):
    before = set(app.gui._drafts)
    p = probes(origin)
    return p, _newest_client(app, before)


def _unlock(app, probe, cid) -> None:
    box, btn = app.gui._access[cid]
    probe.gui(box._impl.uuid, value=TOKEN)
    wait_until(lambda: box.value == TOKEN, what="token typed")
    probe.click(btn._impl.uuid)
    wait_until(lambda: cid in app.gui._unlocked, what="unlocked")


# ---------------------------------------------------------------------------------------------- origin


def test_foreign_origin_is_refused_on_both_ports_and_own_page_and_scripts_are_not(make_console):
    app = make_console(LAB, paused=True, urdf=False)  # the default: no token
    page_ws = app.url.replace("http://", "ws://")
    for url, vp in ((app.api_url, False), (page_ws, True)):
        assert not _open(url, FOREIGN, vp), url
        assert not _open(url, f"http://127.0.0.1:{app.port + 1}", vp), url  # another local port is foreign too
        assert not _open(url, "null", vp), url  # sandboxed iframes / file:// pages
        assert _open(url, f"http://127.0.0.1:{app.port}", vp), url
        assert _open(url, f"http://localhost:{app.port}", vp), url
        assert _open(url, None, vp), url  # scripts send no Origin
    # nothing a refused client could have sent reached the console
    c = ApiClient(app.api_url)
    assert c.ok("state")["console"]["mode"] == "paused"
    c.close()


def test_allow_origin_admits_exactly_the_named_origin(make_console):
    app = make_console(LAB, paused=True, urdf=False, allow_origins=["http://Lab-PC.local:9000/"])
    page_ws = app.url.replace("http://", "ws://")
    for url, vp in ((app.api_url, False), (page_ws, True)):
        assert _open(url, "http://lab-pc.local:9000", vp)
        assert not _open(url, "http://lab-pc.local:9001", vp)
        assert not _open(url, "https://lab-pc.local:9000", vp)


@pytest.mark.parametrize("given,want", [
    ("http://Lab-PC.local:9000/", "http://lab-pc.local:9000"),
    ("https://example.org:443", "https://example.org"),
    ("http://[::1]:8080", "http://[::1]:8080"),
    ("http://10.0.0.5", "http://10.0.0.5"),
])
def test_origins_are_normalised_as_browsers_send_them(given, want):
    assert normalise_origin(given) == want


@pytest.mark.parametrize("bad", ["ftp://x", "lab-pc:9000", "http://x/path", "http://u:p@x", "", "http://x?q=1"])
def test_a_malformed_allow_origin_is_refused_with_its_text(bad, capsys, tmp_path):
    with pytest.raises(ValueError):
        OriginPolicy([bad])
    from console.startup import main

    assert main(["--allow-origin", bad, "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert "origin" in capsys.readouterr().err


def test_own_origins_name_loopback_and_the_bound_host():
    assert own_origins("127.0.0.1", 8080) == ("http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080")
    assert "http://192.168.1.5:8080" in own_origins("192.168.1.5", 8080)
    assert not any("0.0.0.0" in o for o in own_origins("0.0.0.0", 8080))


# ---------------------------------------------------------------------------------------------- GUI gating


def test_each_client_has_its_own_draft_and_a_locked_one_cannot_touch_anothers(locked, probes):
    app = locked
    api = ApiClient(app.api_url, token=TOKEN)
    api.ok("reset")
    spec0 = api.ok("state")["spec"]
    a, a_id = _probe_with_id(app, probes)
    b, b_id = _probe_with_id(app, probes)
    _unlock(app, b, b_id)
    da, db = app.gui._drafts[a_id], app.gui._drafts[b_id]
    assert da.editor._impl.uuid != db.editor._impl.uuid
    assert da.editor.value == db.editor.value == spec0  # each starts from the running spec
    good = re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,45](d_obj < 1)", spec0, count=1)
    assert good != spec0
    b.gui(db.editor._impl.uuid, value=good)
    wait_until(lambda: db.editor.value == good, what="B's draft")
    # A (locked) writes into B's editor and into its own; presses B's Apply and its own
    a.gui(db.editor._impl.uuid, value="G(dist(cone1) > 100)")
    a.gui(da.editor._impl.uuid, value="G(dist(cone1) > 100)")
    wait_until(lambda: da.editor.value == "G(dist(cone1) > 100)", what="A's own draft")
    a.click(db.b_apply._impl.uuid)
    a.click(da.b_apply._impl.uuid)
    a.wait_for(lambda m: m.get("type") == "NotificationShowMessage" and "Locked" in str(m), what="'Locked' to A")
    assert db.editor.value == good  # A could not reach B's draft
    assert api.ok("state")["spec"] == spec0  # nor apply anything
    b.click(db.b_apply._impl.uuid)
    wait_until(lambda: "F[0,45](d_obj < 1)" in api.ok("state")["spec"], what="B's edit applied")
    assert "dist(cone1) > 100" not in api.ok("state")["spec"]
    wait_until(lambda: "Applied" in db.result.content, what="B's result shown (after the apply, on the GUI's queue)")
    assert da.result.content != db.result.content
    api.ok("reset")
    api.close()


def test_too_large_gui_text_is_refused_with_a_message_and_oversized_frames_close_only_that_client(locked, probes):
    """The cap is the API's: core.parse.MAX_BYTES of UTF-8 (a multi-byte text is measured in bytes too)."""
    from core.parse import MAX_BYTES

    app = locked
    a, a_id = _probe_with_id(app, probes)
    b, b_id = _probe_with_id(app, probes)
    da, db = app.gui._drafts[a_id], app.gui._drafts[b_id]
    before_b = db.editor.value
    a.gui(da.editor._impl.uuid, value="& F[0,5](x > 1)")
    wait_until(lambda: da.editor.value == "& F[0,5](x > 1)", what="a small draft")
    a.gui(da.editor._impl.uuid, value="x" * (MAX_BYTES + 1))
    a.wait_for(lambda m: m.get("type") == "NotificationShowMessage" and "too large" in str(m).lower(),
               what="the refusal notification")
    assert da.editor.value == "& F[0,5](x > 1)"  # the draft keeps its previous text
    assert "Refused" in da.result.content and f"{MAX_BYTES + 1:,}" in da.result.content
    assert db.editor.value == before_b
    n = len(a.seen("NotificationShowMessage"))
    a.gui(da.editor._impl.uuid, value="é" * (MAX_BYTES // 2 + 1))  # fewer characters than the cap, more bytes
    wait_until(lambda: len(a.seen("NotificationShowMessage")) > n, what="the second refusal")
    assert da.editor.value == "& F[0,5](x > 1)"
    # a frame above the viser inbound cap (4 MiB) closes that connection only
    a.gui(da.editor._impl.uuid, value="y" * (5 << 20))
    wait_until(lambda: a_id not in viser_connections(app.server), what="the oversized client dropped")
    assert b_id in viser_connections(app.server)
    b.gui(db.editor._impl.uuid, value="& F[0,6](y > 1)")
    wait_until(lambda: db.editor.value == "& F[0,6](y > 1)", what="B still served")


def test_no_client_can_change_a_shared_controls_props(locked, probes):
    """The page only ever sends a value; visible/disabled/label of a shared button would be broadcast
    to every browser by viser (RUN-STOP hidden for everyone). They are dropped before viser sees them."""
    app = locked
    a, a_id = _probe_with_id(app, probes)
    _unlock(app, a, a_id)  # even an unlocked client
    stop = app.gui.b_stop
    label = stop.label
    conn = viser_connections(app.server)[a_id]
    dropped = conn.dropped_inbound
    a.gui(stop._impl.uuid, visible=False)
    a.gui(stop._impl.uuid, disabled=True)
    a.gui(stop._impl.uuid, value=True, label="pwned")
    wait_until(lambda: conn.dropped_inbound == dropped + 3, what="three updates dropped")
    assert stop.visible is True and stop.disabled is False and stop.label == label
    assert app.loop.mode == "paused"  # the click riding with the label change was dropped with it


def test_share_request_never_opens_the_tunnel(locked, probes):
    from viser import _messages

    app = locked
    calls = []
    original = app.server.request_share_url
    app.server.request_share_url = lambda *a, **k: calls.append(a)  # what viser's handler would call
    try:
        a, a_id = _probe_with_id(app, probes)
        _unlock(app, a, a_id)
        conn = viser_connections(app.server)[a_id]
        dropped = conn.dropped_inbound
        a.send("ShareUrlRequest")
        a.send("ShareUrlDisconnect")
        wait_until(lambda: conn.dropped_inbound == dropped + 2, what="share messages dropped")
        ws = app.server._websock_server
        assert _messages.ShareUrlRequest not in ws._incoming_handlers
        assert calls == [] and app.server._share_tunnel is None
    finally:
        app.server.request_share_url = original
    assert app.server.request_share_url() is None and app.server._share_tunnel is None


@pytest.mark.parametrize("raw,why", [
    (b"\x81\xa4type\xafShareUrlRequest", "not accepted"),
    (b"\x81\xa4type\xb7FileTransferStartUpload", "not accepted"),
    (b"\xc1", "not msgpack"),
    ("text", "not a binary frame"),
])
def test_inbound_allowlist(raw, why):
    assert why in inbound_refusal(raw)


def test_unauthorised_drag_is_put_back_for_every_viewer_and_an_unlocked_one_moves(locked, probes):
    app = locked
    api = ApiClient(app.api_url, token=TOKEN)
    api.ok("reset")
    e0 = api.ok("state")["entities"]["dep2"]
    x0, y0 = e0["x"], e0["y"]
    fake = (x0 - 0.7, y0 + 0.4)
    a, a_id = _probe_with_id(app, probes)
    viewer, _ = _probe_with_id(app, probes)
    ctrl = app.scene.entities["dep2"]["ctrl"]
    refused = app.scene.refused_drags
    a.drag("/entities/dep2", *fake)
    wait_until(lambda: app.scene.refused_drags >= refused + 1, what="the drag refused")
    a.wait_for(lambda m: m.get("type") == "NotificationShowMessage" and "Locked" in str(m), what="'Locked' to A")
    assert tuple(np.round(ctrl.position[:2], 6)) == (round(x0, 6), round(y0, 6))
    st = api.ok("state")["entities"]["dep2"]
    assert (st["x"], st["y"]) == (x0, y0)

    def poses():
        msgs = viewer.seen("SetPositionMessage")
        return [tuple(m["position"][:2]) for m in msgs if m.get("name") == "/entities/dep2"]

    wait_until(lambda: any(np.allclose(p, (x0, y0)) for p in poses()), what="the viewer told the true pose")
    assert not any(np.allclose(p, fake, atol=1e-3) for p in poses()), poses()
    # a late joiner replays the broadcast buffer: it carries the true pose too
    late = ViserProbe(app.url)
    try:
        late.camera()
        late.wait_for(lambda m: m.get("type") == "ReplayDoneMessage", what="the replay")
        replayed = [tuple(m["position"][:2]) for m in late.seen("SetPositionMessage")
                    if m.get("name") == "/entities/dep2"]
        assert replayed and np.allclose(replayed[-1], (x0, y0), atol=1e-6), replayed
    finally:
        late.close()
    # the same drag from an unlocked client moves the entity in the Session
    _unlock(app, a, a_id)
    a.drag("/entities/dep2", *fake)
    wait_until(lambda: abs(api.ok("state")["entities"]["dep2"]["x"] - fake[0]) < 1e-6, what="the unlocked drag")
    api.ok("reset")
    api.close()


# ---------------------------------------------------------------------------------------------- stalled clients


def test_a_silent_viser_client_never_reaches_viser_and_is_let_go(make_console):
    """Connects and says nothing: viser never hears of it (no scene replay is built for it, the one big
    cost of a client) and the console closes it after ``client_hello_s``."""
    app = make_console(LAB, paused=True, urdf=False, client_hello_s=2.0)
    ws = app.server._websock_server
    states = len(ws._client_state_from_id)
    s = stalled_socket(app.port, hello=False)
    s.settimeout(0.1)
    got, closed = b"", False
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and not closed:
            assert len(ws._client_state_from_id) == states  # nothing of viser's exists for it
            try:
                chunk = s.recv(1 << 16)
                closed, got = chunk == b"", got + chunk
            except TimeoutError:
                pass
            except ConnectionResetError:
                closed = True
        assert closed, "the silent client was never disconnected"
        assert got.startswith(b"HTTP/1.1 101")  # it was a real, accepted upgrade
        assert len(ws._client_state_from_id) == states
    finally:
        s.close()


def test_a_viser_client_that_stops_reading_is_disconnected_and_freed(make_console):
    app = make_console(LAB, paused=True, urdf=False, client_stall_s=3.0)
    ws = app.server._websock_server
    reader = ViserProbe(app.url)
    reader.camera()
    wait_until(lambda: len(viser_connections(app.server)) == 1, what="the reading client accepted")
    before = set(viser_connections(app.server))
    s = stalled_socket(app.port)
    try:
        wait_until(lambda: set(viser_connections(app.server)) - before, what="the stalled client accepted")
        cid = max(set(viser_connections(app.server)) - before)
        conn = viser_connections(app.server)[cid]
        # 12 MB for everyone: more than the stalled client's kernel buffers can take
        pts = np.random.default_rng(0).random((1_000_000, 3), dtype=np.float32)
        app.server.scene.add_point_cloud("/bulk", points=pts, colors=(200, 0, 0), point_size=0.01)
        peak = 0
        deadline = time.monotonic() + 60
        while cid in viser_connections(app.server) and time.monotonic() < deadline:
            peak = max(peak, conn.queued_bytes())
            time.sleep(0.01)
        assert cid not in viser_connections(app.server), "the stalled client was never dropped"
        assert conn.stalled
        # at most the frames in flight (one per viser producer) plus websockets' write buffer
        assert peak <= 2 * (pts.nbytes + (1 << 20)), peak
        # everything of it is gone: its queue, its broadcast cursor, its transport buffer
        wait_until(lambda: cid not in ws._client_state_from_id, what="client state freed")
        assert cid not in ws._broadcast_buffer.generator_cursors
        assert conn.transport.get_write_buffer_size() == 0 and conn.inflight_bytes == 0
        # the reading client got the whole thing and stays
        reader.wait_for(lambda m: m.get("type") == "PointCloudMessage", what="the point cloud at the reader")
        assert set(viser_connections(app.server)) == before
    finally:
        s.close()
        reader.close()
        app.server.scene.remove_by_name("/bulk")


def test_stalled_clients_hold_under_2_mb_each_and_nothing_once_dropped(make_console):
    """Three clients stop reading while the URDF scene and 8 MB more (more than their kernel buffers take)
    wait for them: each holds <= 2 MB in the console until it is dropped, then (next to) nothing. viser
    alone batches all 40 clouds into one 8 MB window, and each stalled client held 3.8 MB of its copies."""
    app = make_console(LAB, paused=True, urdf=True, client_stall_s=2.0)
    ws = app.server._websock_server
    assert max(payload_bytes(m) for m in ws._broadcast_buffer.message_from_id.values()) <= WINDOW_BYTES / 2
    rng = np.random.default_rng(1)
    for i in range(40):
        app.server.scene.add_point_cloud(f"/bulk/{i}", points=rng.random((14_000, 3), dtype=np.float32),
                                         colors=(200, 0, 0), point_size=0.01)
    before = set(viser_connections(app.server))
    gc.disable()  # freed means freed on disconnect, not by a collection pass that may come minutes later
    tracemalloc.start()
    socks: list = []
    try:
        time.sleep(3.0)  # not a wait for a condition: what the console replaces anyway is traced by then
        base = traced_send_path_bytes()
        socks = [stalled_socket(app.port) for _ in range(3)]
        wait_until(lambda: len(set(viser_connections(app.server)) - before) == 3, 60, "three stalled clients")
        conns = {c: viser_connections(app.server)[c] for c in set(viser_connections(app.server)) - before}
        wait_until(lambda: all(c.inflight_bytes and c.transport.get_write_buffer_size() for c in conns.values()),
                   60, "each stalled client blocked on a send its socket does not take")
        held = traced_send_path_bytes() - base
        assert held <= 3 * (2 << 20), f"{held / 3 / 2**20:.2f} MB per stalled client"
        wait_until(lambda: not set(ws._client_state_from_id) & set(conns), 90, "the stalled clients dropped")
        assert all(c.stalled for c in conns.values())
        conns.clear()  # this test's own references would keep the connections alive
        # with the GC off: a window's copies left in a reference cycle would stay (~0.5 MB a client). The
        # bound leaves room for what the loop and viser's buffer allocate meanwhile for everyone else (at
        # load 12-20 that alone came to 143-146 KB, against the 147 KB this allowed before: a flake)
        wait_until(lambda: traced_send_path_bytes() - base <= 3 * (128 << 10), 60, "their send-path memory freed")
    finally:
        tracemalloc.stop()
        gc.enable()
        for s in socks:
            s.close()
        app.server.scene.remove_by_name("/bulk")


# ---------------------------------------------------------------------------------------------- token


def _args(*argv):
    from console.startup import build_parser

    return build_parser().parse_args(list(argv))


def test_token_from_environment_file_or_flag(tmp_path):
    from console.wire import TOKEN_ENV, resolve_token

    assert resolve_token(_args(), {}) == (None, [])
    assert resolve_token(_args(), {TOKEN_ENV: "env-tok"}) == ("env-tok", [])
    with pytest.raises(ValueError, match="empty"):  # issue 19 §4: it silently started an open console
        resolve_token(_args(), {TOKEN_ENV: ""})
    f = tmp_path / "tok"
    f.write_text("file-tok\n")
    f.chmod(0o600)
    assert resolve_token(_args("--token-file", str(f)), {TOKEN_ENV: "env-tok"}) == ("file-tok", [])
    f.chmod(0o644)
    tok, notes = resolve_token(_args("--token-file", str(f)), {})
    assert tok == "file-tok" and "readable by other users" in notes[0]
    tok, notes = resolve_token(_args("--token", "flag-tok"), {TOKEN_ENV: "env-tok"})
    assert tok == "flag-tok" and "/proc/PID/cmdline" in notes[0] and "flag-tok" not in notes[0]
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="empty"):
        resolve_token(_args("--token-file", str(tmp_path / "empty")), {})
    with pytest.raises(ValueError, match="cannot read"):
        resolve_token(_args("--token-file", str(tmp_path / "missing")), {})
    (tmp_path / "two").write_text("a\nb\n")
    with pytest.raises(ValueError, match="one line"):
        resolve_token(_args("--token-file", str(tmp_path / "two")), {})
    with pytest.raises(SystemExit):
        _args("--token", "x", "--token-file", str(f))


@pytest.mark.parametrize("how", ["env", "file"])
def test_console_process_takes_the_token_off_the_command_line(tmp_path, how):
    token = "tok-" + os.urandom(8).hex()
    port, api_port = free_port(), free_port()
    env = dict(os.environ)
    args = ["--port", str(port), "--api-port", str(api_port), "--no-urdf", "--paused"]
    if how == "env":
        env["RETASK_TOKEN"] = token
    else:
        f = tmp_path / "token"
        f.write_text(token + "\n")
        f.chmod(0o600)
        args += ["--token-file", str(f)]
    with console_process(args, env=env, stop=signal.SIGTERM) as proc:
        cmdline = open(f"/proc/{proc.proc.pid}/cmdline", "rb").read().decode()
        assert token not in cmdline
        c = ApiClient(f"ws://127.0.0.1:{api_port}", token=token)
        assert c.call("step", token=False, n=1)["error"]["kind"] == "unauthorized"
        assert c.ok("step", n=1)["steps"] == 1
        c.close()
    out = proc.output
    assert token not in out and "WARNING: --token" not in out


def test_gui_unlock_takes_the_token_and_caps_its_box(locked, probes):
    app = locked
    a, a_id = _probe_with_id(app, probes)
    box, btn = app.gui._access[a_id]
    a.gui(box._impl.uuid, value="z" * 5000)
    a.wait_for(lambda m: "Too long" in str(m), what="'Too long'")  # the box was "" before it, too
    wait_until(lambda: box.value == "", what="the over-long token cleared")
    a.click(btn._impl.uuid)
    a.gui(box._impl.uuid, value="wrong")
    wait_until(lambda: box.value == "wrong", what="typed")
    a.click(btn._impl.uuid)
    a.wait_for(lambda m: "Wrong token" in str(m), what="'Wrong token'")
    assert a_id not in app.gui._unlocked
    _unlock(app, a, a_id)
    assert box.value == ""  # cleared after unlocking


def test_drag_gate_without_a_client_is_refused(locked):
    """A drag event viser could not attribute to a client never moves anything."""
    app = locked
    ent = app.scene.entities["dep1"]
    target = SimpleNamespace(position=np.array([ent["x"] + 1.0, ent["y"], 0.0]))
    n = app.scene.refused_drags
    app.scene.entity_layer.gate_drag("dep1", SimpleNamespace(client=None, target=target, phase="end"))
    assert app.scene.refused_drags == n + 1
    assert tuple(target.position) == (ent["x"], ent["y"], 0.0)


def test_the_fleet_console_page_is_guarded_the_same_way():
    """`retask console --fleet` serves its own viser page: the same Origin check and inbound allowlist."""
    from console.fleetpage import FleetConsole

    port = free_port()
    con = FleetConsole(SimpleNamespace(token=None), port=port, allow_origins=["http://10.0.0.7:8090"])  # not started
    try:
        url = con.server.get_port()
        page_ws = f"ws://127.0.0.1:{url}"
        assert not _open(page_ws, FOREIGN, True)
        assert _open(page_ws, f"http://127.0.0.1:{url}", True) and _open(page_ws, "http://10.0.0.7:8090", True)
        assert _open(page_ws, None, True)
        assert inbound_refusal(b"\x81\xa4type\xafShareUrlRequest") is not None
        assert con.server.request_share_url() is None and con.server._share_tunnel is None
    finally:
        con.server.stop()


def test_a_locked_client_cannot_mark_an_obligation_for_every_viewer(locked, probes):
    """The obligation highlight is shared scene state: a row hovered or clicked, a ring clicked or the
    dropdown chosen in a locked browser changes nothing; an unlocked one's click selects."""
    app = locked
    api = ApiClient(app.api_url, token=TOKEN)
    api.ok("reset")
    api.ok("event", name="pick")
    api.ok("step", n=2)  # an armed obligation, recorded by the console's loop
    wait_until(lambda: app.loop.prop_text, what="the task's propositions known to the console")
    name = sorted(app.loop.prop_text)[0]
    app.gui.select(None)
    a, a_id = _probe_with_id(app, probes)
    b, b_id = _probe_with_id(app, probes)
    _unlock(app, b, b_id)
    box = app.gui.pick_box._impl.uuid
    a.gui(box, value=f"hover:{name}#1")
    a.gui(box, value=f"click:{name}#2")
    a.wait_for(lambda m: m.get("type") == "NotificationShowMessage" and "Locked" in str(m), what="'Locked' to A")
    assert app.gui.hovered is None and app.gui.selected is None and app.scene.highlight is None
    app.gui._on_scene_pick(None, name, app.server.get_clients()[a_id])  # A clicks the ring in the scene
    assert app.gui.selected is None and app.scene.highlight is None
    b.gui(box, value=f"click:{name}#3")
    wait_until(lambda: app.gui.selected == name, what="B's click selects the obligation")
    assert app.scene.highlight == name
    app.gui.select(None)
    api.close()
