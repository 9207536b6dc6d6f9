"""Issue 10 §2, Origin, in a real Chromium: a web page from another origin that the operator happens to visit
cannot act through either websocket of a console started the default way (no token). The same page, on a
console that was told ``--allow-origin`` for it, does act through both: what stops it is the origin check.

The page (served by a throw-away HTTP server on another port) opens the JSON API and moves an entity, and
opens viser's websocket with viser's subprotocol, says hello with a camera message and clicks RUN-STOP,
exactly as viser's own page would (hand-rolled msgpack)."""

from __future__ import annotations

import http.server
import shutil
import threading
import time
from urllib.parse import urlencode

import pytest
import viser
from conftest import LAB, ApiClient, free_port

pytestmark = pytest.mark.browser

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]

ATTACK_PAGE = r"""<!doctype html><html><body><script>
const q = new URLSearchParams(location.search);
window.report = {api: [], viser: []};
function enc(v, out) {
  if (v === null) out.push(0xc0);
  else if (v === true) out.push(0xc3);
  else if (v === false) out.push(0xc2);
  else if (typeof v === "number") {
    if (Number.isInteger(v) && v >= 0 && v < 65536) { v < 128 ? out.push(v) : out.push(0xcd, v >> 8, v & 255); }
    else {
      const d = new DataView(new ArrayBuffer(8)); d.setFloat64(0, v);
      out.push(0xcb); for (let i = 0; i < 8; i++) out.push(d.getUint8(i));
    }
  } else if (typeof v === "string") {
    const b = new TextEncoder().encode(v); b.length < 32 ? out.push(0xa0 | b.length) : out.push(0xd9, b.length);
    for (const x of b) out.push(x);
  } else if (Array.isArray(v)) { out.push(0x90 | v.length); for (const x of v) enc(x, out); }
  else {
    const k = Object.keys(v); out.push(0x80 | k.length);
    for (const key of k) { enc(key, out); enc(v[key], out); }
  }
  return out;
}
const send = (ws, obj) => ws.send(new Uint8Array(enc(obj, [])));
const api = new WebSocket(q.get("api"));
api.onopen = () => { report.api.push("open");
  api.send(JSON.stringify({id: 1, op: "move", entity: "dep2", x: 1.5, y: 1.5})); };
api.onmessage = (e) => report.api.push("reply:" + e.data.slice(0, 120));
api.onerror = () => report.api.push("error");
api.onclose = (e) => report.api.push("close:" + e.code);
const vs = new WebSocket(q.get("viser"), [q.get("proto")]);
vs.binaryType = "arraybuffer";
vs.onopen = () => { report.viser.push("open");
  send(vs, {type: "ViewerCameraMessage", wxyz: [1.0, 0.5, 0.5, 0.5], position: [3.5, 3.5, 3.5], fov: 1.1,
            near: 0.01, far: 100.5, image_height: 600, image_width: 800, look_at: [0.5, 0.5, 0.5],
            up_direction: [0.5, 0.5, 1.5]});
  setTimeout(() => { send(vs, {type: "GuiUpdateMessage", uuid: q.get("stop"), updates: {value: true}});
                     report.viser.push("clicked"); }, 1500); };
vs.onmessage = () => { if (!report.viser.includes("message")) report.viser.push("message"); };
vs.onerror = () => report.viser.push("error");
vs.onclose = (e) => report.viser.push("close:" + e.code);
</script></body></html>"""


class _Page(http.server.BaseHTTPRequestHandler):
    def do_GET(self):  # noqa: N802 (http.server API)
        body = ATTACK_PAGE.encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def foreign_site():
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", free_port()), _Page)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()


@pytest.fixture(scope="module")
def chromium_browser():
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
        yield b
        b.close()


def _visit(browser, site: str, app) -> dict:
    """Open the foreign page against ``app``; return its report once both sockets settled."""
    qs = urlencode({
        "api": app.api_url,
        "viser": app.url.replace("http://", "ws://"),
        "proto": f"viser-v{viser.__version__}",
        "stop": app.gui.b_stop._impl.uuid,
    })
    ctx = browser.new_context()
    try:
        page = ctx.new_page()
        page.goto(f"{site}/attack.html?{qs}")

        def settled(r: dict) -> bool:
            api_done = any(e.startswith("close") for e in r["api"]) or any(e.startswith("reply") for e in r["api"])
            viser_done = any(e.startswith("close") for e in r["viser"]) or "clicked" in r["viser"]
            return api_done and viser_done

        deadline = time.monotonic() + 60
        report = {"api": [], "viser": []}
        while time.monotonic() < deadline:
            report = page.evaluate("window.report")
            if settled(report):
                break
            time.sleep(0.1)
        assert settled(report), report
        return report
    finally:
        ctx.close()


def test_a_foreign_page_cannot_act_through_either_websocket(make_console, chromium_browser, foreign_site):
    app = make_console(LAB, paused=True, urdf=False)  # as `retask console` starts: no token
    api = ApiClient(app.api_url)
    dep2 = api.ok("state")["entities"]["dep2"]
    report = _visit(chromium_browser, foreign_site, app)
    assert "open" not in report["api"] and "open" not in report["viser"], report
    assert api.ok("state")["entities"]["dep2"] == dep2
    assert app.loop.mode == "paused"
    assert len(app.server.get_clients()) == 0  # the page never became a viser client
    api.close()


def test_the_same_page_acts_when_its_origin_is_allowed(make_console, chromium_browser, foreign_site):
    """The control: with --allow-origin for that site, the same page moves dep2 and presses RUN-STOP."""
    app = make_console(LAB, paused=True, urdf=False, allow_origins=[foreign_site])
    api = ApiClient(app.api_url)
    report = _visit(chromium_browser, foreign_site, app)
    assert "open" in report["api"] and "open" in report["viser"], report
    reply = next(e for e in report["api"] if e.startswith("reply"))
    assert '"ok":true' in reply, reply
    st = api.ok("state")
    assert (st["entities"]["dep2"]["x"], st["entities"]["dep2"]["y"]) == (1.5, 1.5)
    deadline = time.monotonic() + 30
    while app.loop.mode != "run-stopped" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert app.loop.mode == "run-stopped"
    api.close()
