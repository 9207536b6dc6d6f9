"""Make docs/console.png: the console mid-task (phase view, timeline) in headless Debian chromium.

The lab scenario, paused and stepped through the API so the picture is the same every time: ``pick``, a
timing modification, 12 s of the task; the modification picked in the timeline (its diff, Revert).
Usage: ``python docs/make_screenshot.py [OUT.png]``.
"""

from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from console.app import ConsoleApp  # noqa: E402
from console.startup import make_session  # noqa: E402
from retask_static import resolve  # noqa: E402

_MARK_DRAWN = """t => Object.values((window.__viserTestpoints || {}).uplots || {}).some(({chart}) => {
  const i = chart.series.findIndex(s => s.label === 'modification');
  const k = chart.data[0].findIndex(x => Math.abs(x - t) < 1e-6);
  return i > 0 && k >= 0 && Number.isFinite(chart.data[i][k]);
})"""
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]


def call(ws, op: str, **kw) -> dict:
    ws.send(json.dumps({"id": 1, "op": op, **kw}))
    while True:
        m = json.loads(ws.recv(timeout=60))
        if m.get("id") == 1:
            if not m["ok"]:
                raise RuntimeError(f"{op}: {m['error']}")
            return m["result"]


def main(out: str) -> int:
    from playwright.sync_api import sync_playwright
    from websockets.sync.client import connect

    app = ConsoleApp(make_session(resolve("scenario", "lab")), port=18777, paused=True, urdf=True).start()
    try:
        with connect(app.api_url) as ws, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 1250})
            page.goto(app.url)
            page.get_by_text("Connecting...").wait_for(state="hidden", timeout=120_000)
            page.locator("[data-testid=retask-phases]").wait_for(timeout=120_000)
            spec = call(ws, "state")["spec"]
            call(ws, "event", name="pick")
            call(ws, "step", n=100)
            call(ws, "modify", spec=re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,45](d_obj < 1)", spec, count=1))
            call(ws, "step", n=140)
            t_mod = call(ws, "state")["history"][-1]["t"]
            # the page has caught up (software WebGL) once the plot draws the modification's mark
            page.wait_for_function(_MARK_DRAWN, arg=t_mod, timeout=120_000, polling=200)
            for close in page.locator("button.mantine-Notification-closeButton").all():
                close.click()  # the "software WebGL" notice
            for folder in ("Change the task", "Entities", "Obligations"):  # the phase view and the timeline in view
                page.get_by_text(folder, exact=True).first.click()
            # this browser's pick of the modification: its diff and Revert under the plot
            page.locator("div.mantine-Flex-root:has(label:text-is('Modification')) input").first.click()
            page.get_by_role("option", name=re.compile(r"#1 t = .*timing")).click()
            page.get_by_text("The running spec (- before, + after):").wait_for(timeout=120_000)
            page.locator("[data-testid=retask-phases]").evaluate("e => e.scrollIntoView({block: 'start'})")
            # the banner is pinned over the top of the scrolled panel: the phase view just below it
            page.evaluate("() => { const b = document.querySelector('[data-testid=retask-banner]');"
                          " document.querySelector('.mantine-ScrollArea-viewport')"
                          ".scrollBy(0, -b.getBoundingClientRect().height - 12); }")
            page.wait_for_timeout(1000)  # the scroll's last frame
            page.screenshot(path=out)
            browser.close()
    finally:
        app.stop()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "docs" / "console.png")))
