"""Operator console under load: scene update rate and console CPU with one headless browser attached, and
event-to-first-reaction latency through the websocket API.

Targets (issue 6): scene >= 30 Hz, console process < 25 % of one core, event latency <= 100 ms.

The console runs as a separate process (``run_console.py`` on the lab scenario, real time); one headless
Debian chromium opens the page (requestAnimationFrame throttled to 5 Hz unless ``--no-throttle``, so that
the software-WebGL browser does not starve the console on a 2-core machine — the server sends the same
updates either way). Measured:

- ``scene_update_hz``: the console's render-loop rate (frames it pushed per second);
- ``robot_update_hz``: robot joint updates per second (URDF or primitives; capped at 15 Hz);
- ``cpu_percent``: the console process's user+system CPU over the window, in % of one core (/proc);
- ``event_latency_ms``: from sending ``event pick`` to the first telemetry message in which the pick
  obligation is armed (median and max over ``--events`` trials, loop running at real time);
- ``event_ack_ms``: from sending the event to its reply.

- ``{full,light}_page_fps``: frames the page drew per second (requestAnimationFrame callbacks, not
  throttled by the benchmark) in the full render mode (``?render=full``) and in the light mode the page
  picks itself on a software renderer (issue 14 §6; goal >= 10 fps);
- ``{full,light}_click_update_ms``: from a click on the ``pick`` button to the page showing its
  acknowledgement (median over ``--clicks`` clicks; goal in light mode <= 300 ms).

- ``banner_ms``, ``first_paint_ms`` / ``panel_ready_ms``: from opening the page to the banner shown, to the
  banner and the RUN-STOP button both on screen / the editor's buttons there (issue 21 §3: banner and
  RUN-STOP <= 2 s, panel <= 5 s at low load);
- ``validate_{cold,warm}_ms`` (and ``_p95_ms``): from a click on Validate (feasibility included) to the
  verdict shown in the page; cold: a bound not validated before, warm: the same text again (``--validates``).

Usage: ``python bench/console.py [--json] [--seconds S] [--events N] [--clicks N] [--validates N] [--urdf]
[--no-throttle]``.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import subprocess
import sys
import time

from _common import _ROOT, cpu_seconds, emit, free_port, median  # _common also puts the repository on sys.path

from tests._browser import CHROMIUM_ARGS, RAF_THROTTLE


class Client:
    def __init__(self, url: str):
        from websockets.sync.client import connect

        self.ws = connect(url, max_size=None, compression=None)
        self._id = 0

    def call(self, op: str, **kw) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "op": op, **kw}))
        while True:
            m = json.loads(self.ws.recv(timeout=30))
            if "type" not in m and m.get("id") == self._id:
                if not m["ok"]:
                    raise RuntimeError(f"{op}: {m['error']}")
                return m["result"]


def _armed(msg: dict) -> bool:
    for p in msg.get("props") or []:
        if p.get("armed_at") is not None and "d_obj" in str(p.get("text")):
            return True
    return False


def event_latency(url: str, trials: int) -> tuple[list[float], list[float]]:
    """Reset, resume, wait, send ``pick``, time to the first telemetry with the pick obligation armed."""
    from websockets.sync.client import connect

    lat, ack = [], []
    ctl = Client(url)
    with connect(url, max_size=None, compression=None) as sub:
        sub.send(json.dumps({"id": "s", "op": "subscribe", "rate_hz": 60}))
        for _ in range(trials):
            ctl.call("reset")
            ctl.call("resume")
            time.sleep(random.uniform(0.25, 0.35))  # a random phase against the 50 ms control period
            while True:  # drain
                try:
                    sub.recv(timeout=0.0)
                except TimeoutError:
                    break
            t0 = time.perf_counter()
            ctl.call("event", name="pick")
            ack.append((time.perf_counter() - t0) * 1e3)
            while True:
                m = json.loads(sub.recv(timeout=5))
                if m.get("type") == "telemetry" and _armed(m):
                    lat.append((time.perf_counter() - t0) * 1e3)
                    break
    ctl.call("pause")
    ctl.ws.close()
    return lat, ack


FRAME_COUNTER = (
    "(() => { window.__frames = 0; const f = () => { window.__frames++; requestAnimationFrame(f); }; f(); })()"
)
CLICK_TO_ACK = """async (n) => {
  const find = () => Array.from(document.querySelectorAll('button')).find(b => b.textContent.trim() === 'pick');
  const acks = () => document.querySelector('[data-testid=retask-acks]');
  const out = [];
  for (let i = 0; i < n; i++) {
    const before = new Set(Array.from(document.querySelectorAll('[data-testid=retask-ack]')).map(e => e.dataset.seq));
    const t0 = performance.now();
    find().click();
    await new Promise((resolve) => {
      const check = () => Array.from(document.querySelectorAll('[data-testid=retask-ack][data-status=done]'))
        .some(e => !before.has(e.dataset.seq) && e.textContent.includes('event pick'));
      const obs = new MutationObserver(() => { if (check()) { obs.disconnect(); resolve(); } });
      obs.observe(document.body, {subtree: true, childList: true, characterData: true, attributes: true});
      setTimeout(() => { obs.disconnect(); resolve(); }, 10000);
    });
    out.push(performance.now() - t0);
    await new Promise(r => setTimeout(r, 300));
  }
  return out;
}"""


VALIDATE_TO_VERDICT = """async ([texts]) => {
  const box = document.querySelector('textarea');  // the Spec editor: the page's one textarea
  const setter = Object.getOwnPropertyDescriptor(HTMLTextAreaElement.prototype, 'value').set;
  const button = () => Array.from(document.querySelectorAll('button')).find(b => b.textContent.trim() === 'Validate');
  const seq = () => {
    const e = document.querySelector('[data-testid=retask-result-end]');
    return e ? e.dataset.seq : '';
  };
  const out = [];
  for (const text of texts) {
    setter.call(box, text);
    box.dispatchEvent(new Event('input', {bubbles: true}));
    await new Promise(r => setTimeout(r, 400));  // the edit reaches the server before the click
    const before = seq();
    const t0 = performance.now();
    button().click();
    await new Promise((resolve) => {
      const obs = new MutationObserver(() => { if (seq() !== before) { obs.disconnect(); resolve(); } });
      obs.observe(document.body, {subtree: true, childList: true, characterData: true, attributes: true});
      setTimeout(() => { obs.disconnect(); resolve(); }, 60000);
    });
    out.push(performance.now() - t0);
    await new Promise(r => setTimeout(r, 300));
  }
  return out;
}"""


def validate_latency(browser, port: int, spec: str, n: int) -> dict:
    """Validate (feasibility included), click -> verdict shown in the page (issue 21 §3): cold (a bound not
    validated before: the predictor runs on a new task) and warm (the same text again)."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    t0 = time.perf_counter()
    page.goto(f"http://127.0.0.1:{port}/")
    page.locator("[data-testid=retask-banner]").wait_for(timeout=120_000)
    banner = (time.perf_counter() - t0) * 1e3
    page.get_by_role("button", name=re.compile("RUN-STOP")).first.wait_for(state="visible", timeout=120_000)
    first_paint = (time.perf_counter() - t0) * 1e3  # the banner and RUN-STOP both on screen
    page.get_by_role("button", name="Load running spec").wait_for(timeout=120_000)
    ready = (time.perf_counter() - t0) * 1e3
    cold = [spec.replace("F[0,30](d_obj < 1)", f"F[0,{31 + i}](d_obj < 1)", 1) for i in range(n)]
    lat_cold = page.evaluate(VALIDATE_TO_VERDICT, [cold])
    lat_warm = page.evaluate(VALIDATE_TO_VERDICT, [[cold[-1]] * n])
    page.close()
    p95 = lambda xs: sorted(xs)[int(0.95 * (len(xs) - 1))]  # noqa: E731
    return {"banner_ms": banner, "first_paint_ms": first_paint, "panel_ready_ms": ready,
            "validate_cold_ms": median(lat_cold), "validate_cold_p95_ms": p95(lat_cold),
            "validate_warm_ms": median(lat_warm), "validate_warm_p95_ms": p95(lat_warm)}


def page_modes(browser, port: int, seconds: float, clicks: int) -> dict:
    """Page frame rate and click -> acknowledgement latency, full render mode and light mode."""
    out = {}
    for mode, query in (("full", "?render=full"), ("light", "")):
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.add_init_script(FRAME_COUNTER)
        page.goto(f"http://127.0.0.1:{port}/{query}")
        page.get_by_text("Connecting...").wait_for(state="hidden", timeout=60_000)
        page.locator("[data-testid=retask-acks]").wait_for(timeout=60_000)
        page.wait_for_function("() => Array.from(document.querySelectorAll('button'))"
                               ".some(b => b.textContent.trim() === 'pick')", timeout=60_000)
        time.sleep(3.0)  # the light mode box is ticked within a second of the panel appearing
        light = page.evaluate("() => !!window.__retaskLight")
        f0, w0 = page.evaluate("() => window.__frames"), time.monotonic()
        time.sleep(seconds)
        f1, w1 = page.evaluate("() => window.__frames"), time.monotonic()
        lat = page.evaluate(CLICK_TO_ACK, clicks)
        out[f"{mode}_page_fps"] = (f1 - f0) / (w1 - w0)
        out[f"{mode}_click_update_ms"] = median(lat)
        out[f"{mode}_click_update_max_ms"] = max(lat)
        out[f"{mode}_page_light_mode"] = light
        out["renderer"] = page.evaluate("() => window.__retaskRenderer || ''")
        page.close()
        time.sleep(1.0)
    return out


def main(argv: list[str]) -> int:
    seconds = float(argv[argv.index("--seconds") + 1]) if "--seconds" in argv else 10.0
    trials = int(argv[argv.index("--events") + 1]) if "--events" in argv else 10
    clicks = int(argv[argv.index("--clicks") + 1]) if "--clicks" in argv else 5
    validates = int(argv[argv.index("--validates") + 1]) if "--validates" in argv else 5
    port, api_port = free_port(), free_port()
    cmd = [
        sys.executable,
        os.path.join(_ROOT, "run_console.py"),
        "--port",
        str(port),
        "--api-port",
        str(api_port),
    ]
    if "--urdf" not in argv:
        cmd.append("--no-urdf")
    if not os.environ.get("RETASK_TOKEN"):
        cmd.append("--no-token")  # loopback only, for the measurement
    proc = subprocess.Popen(cmd, cwd=_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t_start = time.monotonic()
        for line in proc.stdout:  # wait for the banner
            if "websocket API" in line:
                break
            if time.monotonic() - t_start > 60:
                raise RuntimeError("console did not start")
        url = f"ws://127.0.0.1:{api_port}"
        ctl = Client(url)
        ctl.call("event", name="pick")  # something moving in the scene

        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            if "--no-throttle" not in argv:
                page.add_init_script(RAF_THROTTLE)
            page.goto(f"http://127.0.0.1:{port}")
            page.get_by_text("Connecting...").wait_for(state="hidden", timeout=60_000)
            time.sleep(2.0)
            def sample() -> tuple:
                """(state, scene frames, robot updates, console CPU s, wall s) now."""
                st = ctl.call("state")
                r = st["render"]
                return st, r["scene_frames"], r["robot_updates"], cpu_seconds(proc.pid), time.monotonic()

            _, f0, b0, c0, w0 = sample()
            time.sleep(seconds)
            st1, f1, b1, c1, w1 = sample()
            clients = st1["render"]["clients"]
            robot_model = st1["render"]["robot_model"]
            lat, ack = event_latency(url, trials)
            page.close()
            modes = page_modes(browser, port, min(seconds, 5.0), clicks)
            modes.update(validate_latency(browser, port, st1["spec"], validates))
            browser.close()
        span = w1 - w0
        figures = {
            "scene_update_hz": (f1 - f0) / span,
            "robot_update_hz": (b1 - b0) / span,
            "cpu_percent": 100.0 * (c1 - c0) / span,
            "event_latency_ms": median(lat),
            "event_latency_p95_ms": sorted(lat)[int(0.95 * (len(lat) - 1))],
            "event_latency_max_ms": max(lat),
            "event_ack_ms": median(ack),
            "step_ms_median": (st1.get("step_ms") or {}).get("median"),
            "window_s": span,
            "browser_clients": clients,
            "robot_model": robot_model,
            "raf_throttled": "--no-throttle" not in argv,
            "load_1min": os.getloadavg()[0],
            **modes,
        }
        figures["rows"] = [
            {
                "figure": "scene update rate",
                "value": f"{figures['scene_update_hz']:.1f} Hz",
                "target": ">= 30 Hz",
            },
            {"figure": "robot joint updates", "value": f"{figures['robot_update_hz']:.1f} Hz", "target": "<= 15 Hz"},
            {
                "figure": "console CPU",
                "value": f"{figures['cpu_percent']:.1f} %",
                "target": "< 25 % of a core",
            },
            {
                "figure": "event latency (median)",
                "value": f"{figures['event_latency_ms']:.1f} ms",
                "target": "<= 100 ms",
            },
            {
                "figure": "event latency (max)",
                "value": f"{figures['event_latency_max_ms']:.1f} ms",
                "target": "",
            },
            {"figure": "event ack", "value": f"{figures['event_ack_ms']:.1f} ms", "target": ""},
            *(
                row
                for mode in ("full", "light")
                for row in (
                    {"figure": f"page frame rate ({mode} mode)", "value": f"{figures[mode + '_page_fps']:.1f} fps",
                     "target": ">= 10 fps" if mode == "light" else ""},
                    {"figure": f"click -> page update ({mode}, median)",
                     "value": f"{figures[mode + '_click_update_ms']:.0f} ms",
                     "target": "<= 300 ms" if mode == "light" else ""},
                )
            ),
            {"figure": "first paint (banner and RUN-STOP shown)", "value": f"{figures['first_paint_ms']:.0f} ms",
             "target": "<= 2000 ms"},
            {"figure": "panel ready", "value": f"{figures['panel_ready_ms']:.0f} ms", "target": "<= 5000 ms"},
            {"figure": "Validate click -> verdict (cold, median / p95)",
             "value": f"{figures['validate_cold_ms']:.0f} / {figures['validate_cold_p95_ms']:.0f} ms",
             "target": "p95 <= 300 ms (low load)"},
            {"figure": "Validate click -> verdict (warm, median / p95)",
             "value": f"{figures['validate_warm_ms']:.0f} / {figures['validate_warm_p95_ms']:.0f} ms",
             "target": "p95 <= 300 ms (low load)"},
        ]
        if "--json" in argv:
            figures.pop("rows")
        emit(figures, argv, cols=["figure", "value", "target"], title="console benchmark (lab scenario)")
        return 0
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
