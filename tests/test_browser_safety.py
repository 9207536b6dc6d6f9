"""The safety state always in view and true (issue 21 §1), in a real headless browser at 1280×800.

One console with a token and one page for the module: the page stays locked (a viewer), the API holds the
operator's token. Stopping is the safe direction: the viewer's Esc stops the robot, only the operator
releases it. Every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import shutil

import pytest
from _browser import open_pages, screenshot_failed, wait_ready
from _viser_probe import wait_until
from conftest import LAB, ApiClient

pytestmark = pytest.mark.browser

WAIT = 90.0
TOKEN = "safety-token-5"
SCROLLER = ".mantine-ScrollArea-viewport"


@pytest.fixture(scope="module")
def console(make_console_module):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    return make_console_module(LAB, token=TOKEN, paused=True, urdf=False)


@pytest.fixture(scope="module")
def api(console):
    c = ApiClient(console.api_url, token=TOKEN)
    yield c
    c.close()


@pytest.fixture(scope="module")
def page(console):
    with open_pages(console.url, name="safety-setup") as (pg,):
        pg.set_viewport_size({"width": 1280, "height": 800})
        yield pg


@pytest.fixture(autouse=True)
def _screenshot_on_failure(request):
    yield
    screenshot_failed(request, "page")


def banner_box(page) -> dict:
    return page.locator("[data-testid=retask-banner]").first.bounding_box()


def in_view(page) -> bool:
    """The banner wholly inside the panel's visible part (and the window)."""
    box = banner_box(page)
    area = page.locator(SCROLLER).first.bounding_box()
    return box is not None and box["y"] >= area["y"] - 1 and box["y"] + box["height"] <= min(
        area["y"] + area["height"], 800) + 1


def scroll_panel(page, where: str) -> int:
    """Scroll the control panel to its end ('end') or top ('top'); its scrollTop after."""
    return page.locator(SCROLLER).first.evaluate(
        f"v => {{ v.scrollTop = {'v.scrollHeight' if where == 'end' else '0'}; return v.scrollTop; }}")


def stop_button_text(page) -> str:
    return page.locator("button:has-text('RUN-STOP'), button:has-text('STOPPED')").first.inner_text()


def test_the_banner_stays_in_view_and_a_viewers_esc_stops_the_robot(page, api, console):
    api.ok("reset")
    assert scroll_panel(page, "end") > 200  # the panel is longer than the window: it did scroll
    wait_until(lambda: in_view(page), WAIT, "the banner pinned in view after scrolling to the end")
    assert "RUN-STOP: off" in page.locator("[data-testid=retask-runstop-state]").first.inner_text()
    state = page.locator("[data-testid=retask-banner-state]").first.inner_text()
    assert state.startswith("paused · t = 0.00 s"), state
    # a locked viewer's Esc stops the robot (the safe direction); the pinned button and banner say so
    page.mouse.click(300, 300)  # focus the scene, not a text box
    page.keyboard.press("Escape")
    wait_until(lambda: api.ok("state")["console"]["mode"] == "run-stopped", WAIT, "the viewer's Esc engaged")
    wait_until(lambda: "STOPPED — release" in stop_button_text(page), WAIT, "the pinned button shows STOPPED")
    wait_until(lambda: "RUN-STOP ENGAGED" in page.locator("[data-testid=retask-banner]").first.inner_text(), WAIT,
               "the banner says RUN-STOP ENGAGED")
    assert in_view(page)
    reason = api.ok("state")["console"]["run_stop_reason"]
    assert "by browser" in reason and "(locked)" in reason, reason
    # only the operator's right releases it: the viewer's Release is refused, the robot stays stopped
    page.get_by_role("button", name="Release run-stop and resume").click()
    page.locator("[data-testid=retask-ack][data-status=refused]", has_text="Resume").first.wait_for(timeout=WAIT * 1e3)
    assert api.ok("state")["console"]["mode"] == "run-stopped"
    api.ok("resume")
    api.ok("pause")
    wait_until(lambda: "RUN-STOP" in stop_button_text(page), WAIT, "the pinned button back to RUN-STOP")
    scroll_panel(page, "top")


def test_a_browser_run_stop_is_credited_to_the_browser_on_the_timeline(page, api, console):
    api.ok("reset")
    page.locator("button:has-text('RUN-STOP')").first.click()
    wait_until(lambda: api.ok("state")["console"]["mode"] == "run-stopped", WAIT, "the click engaged")
    marks = [m for m in console.timeline.marks() if m.kind == "run-stop"]
    assert marks and marks[-1].who.startswith("browser "), marks  # it said "(API)"
    api.ok("resume")
    api.ok("pause")


def test_the_api_lets_any_client_stop_and_only_the_token_release(console, api):
    api.ok("reset")
    viewer = ApiClient(console.api_url)  # no token: a viewer
    try:
        assert viewer.ok("run_stop", reason="viewer stops")["mode"] == "run-stopped"
        assert "viewer stops — by API " in api.ok("state")["console"]["run_stop_reason"]
        assert "(without the token)" in api.ok("state")["console"]["run_stop_reason"]
        rep = viewer.call("resume")
        assert rep["ok"] is False and rep["error"]["kind"] == "unauthorized", rep
        assert api.ok("state")["console"]["mode"] == "run-stopped"
        rep = viewer.call("modify", spec="F[0,9](x > 1)")
        assert rep["ok"] is False and rep["error"]["kind"] == "unauthorized", rep  # stopping only
    finally:
        viewer.close()
    api.ok("resume")
    api.ok("pause")


def test_a_page_that_loses_its_console_says_so(page, make_console):
    app = make_console(LAB, paused=True, urdf=False)
    ctx = page.context.browser.new_context(viewport={"width": 1280, "height": 800})  # the module's browser
    try:
        pg = ctx.new_page()
        pg.goto(app.url)
        wait_ready(pg)
        lost = pg.locator("[data-testid=retask-disconnected]")
        assert not lost.is_visible()
        app.stop()  # the console is gone (its process would be too): the page must not look live
        lost.wait_for(state="visible", timeout=WAIT * 1e3)
        assert "DISCONNECTED — robot state unknown" in lost.inner_text()
        assert pg.get_by_text("this button cannot stop the robot").is_visible()
    finally:
        ctx.close()


def test_wording_and_layout_legend_notifications_and_light_mode(page, console):
    """Issue 21 §6: no unnamed "–" legend entries; notifications not over the scene's top-left (where the
    "Software WebGL" toast and every other one covered it); unticking light mode turns it off in the page."""
    legend = page.locator(".u-legend .u-series")
    legend.first.wait_for(timeout=WAIT * 1e3)
    wait_until(lambda: all(t.strip() not in ("", "–") for t in page.locator(".u-legend .u-series:visible .u-label")
                           .all_inner_texts()), WAIT, "no blank or '–' entry shown in the plot's legend")
    # a notification (a locked viewer's click is told off) lands beside the panel, low in the scene
    page.get_by_role("button", name="pick", exact=True).click()
    note = page.locator(".mantine-Notification-root", has_text="Locked").first
    note.wait_for(timeout=WAIT * 1e3)
    area = page.locator(SCROLLER).first.bounding_box()
    wait_until(lambda: note.bounding_box()["y"] > 400 and note.bounding_box()["x"] + note.bounding_box()["width"]
               <= area["x"] + 1, WAIT, "the notification at the scene's bottom-right")
    # light mode: the page ticks it for software WebGL; unticking it must turn it off in this page too
    box = page.locator("div.mantine-Flex-root:has(label:text-is('Light render mode')) input[type=checkbox]").first
    if not box.is_checked():
        box.check()
    wait_until(lambda: page.evaluate("() => window.__retaskLight") is True, WAIT, "light mode on")
    box.uncheck()
    wait_until(lambda: page.evaluate("() => window.__retaskLight") is False, WAIT, "light mode off in the page")
    wait_until(lambda: not console.light, WAIT, "the scene back to full mode")
