"""The operator's page in a real headless browser (Debian chromium through Playwright), on the real Session.

One console and two pages for the whole module (software WebGL is slow; requestAnimationFrame is throttled
to 5 Hz, as NOTES says). The loop is paused so every check is deterministic: the API steps the robot.
A failing test saves a screenshot of each page under tests/artifacts/.
"""

from __future__ import annotations

import re
import shutil
import time

import pytest
from conftest import ARTIFACTS, LAB, ApiClient

pytestmark = pytest.mark.browser

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
RAF_THROTTLE = (
    "(() => { const raf = window.requestAnimationFrame.bind(window);"
    " window.requestAnimationFrame = cb => setTimeout(() => raf(cb), 200); })()"
)
SPEC_BOX = 'div.mantine-Flex-root:has(label:text-is("Spec")) textarea'


@pytest.fixture(scope="module")
def console(make_console_module):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    return make_console_module(LAB, paused=True, urdf=False)


@pytest.fixture(scope="module")
def api(console):
    c = ApiClient(console.api_url)
    yield c
    c.close()


@pytest.fixture(scope="module")
def pages(console):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
        out = []
        for _ in range(2):
            ctx = browser.new_context(viewport={"width": 1400, "height": 900})
            ctx.set_default_timeout(20_000)
            page = ctx.new_page()
            page.add_init_script(RAF_THROTTLE)
            page.goto(console.url)
            out.append(page)
        for page in out:
            page.get_by_text("Connecting...").wait_for(state="hidden", timeout=60_000)
            page.locator("canvas").first.wait_for(state="visible")
            page.locator("[data-testid=retask-running-spec]").wait_for()
        yield out
        browser.close()


@pytest.fixture(autouse=True)
def _screenshot_on_failure(request):
    yield
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed and "pages" in request.fixturenames:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        for i, page in enumerate(request.getfixturevalue("pages")):
            try:
                page.screenshot(path=str(ARTIFACTS / f"{request.node.name}-page{i}.png"), full_page=True)
            except Exception:
                pass


def running_spec(page) -> str:
    return page.locator("[data-testid=retask-running-spec]").inner_text()


def wait_text(page, text: str, timeout: float = 15.0) -> None:
    page.get_by_text(text).first.wait_for(timeout=timeout * 1000)


def wait_until(fn, timeout: float = 15.0, what: str = "condition") -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if fn():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_page_loads_with_scene_status_and_spec(pages, api):
    page = pages[0]
    st = api.ok("state")
    assert st["console"]["mode"] == "paused"
    assert running_spec(page).strip() == st["spec"].strip()
    assert page.locator("[data-testid=retask-banner]").first.is_visible()
    assert page.get_by_role("button", name="Validate").is_visible()
    assert page.get_by_role("button", name="RUN-STOP").is_visible()
    wait_text(page, "Paused at t = 0.0 s")


def test_timing_modification_validate_then_apply_seen_by_both_pages(pages, api):
    page, other = pages
    spec0 = api.ok("state")["spec"]
    new = re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,45](d_obj < 1)", spec0, count=1)
    assert new != spec0
    page.locator(SPEC_BOX).fill(new)
    page.get_by_role("button", name="Validate").click()
    wait_text(page, "Valid — nothing changed yet")
    wait_text(page, "timing")
    assert api.ok("state")["spec"] == spec0  # a dry run changes nothing
    assert "F[0,45]" not in running_spec(page)
    page.get_by_role("button", name="Apply", exact=True).click()
    wait_text(page, "Applied")
    wait_text(page, "applied: timing")  # the core's feedback
    wait_until(lambda: "F[0,45](d_obj < 1)" in running_spec(page), what="new spec on page 1")
    assert "F[0,45](d_obj < 1)" in api.ok("state")["spec"]
    # the second browser sees the same running spec, and the history entry
    wait_until(lambda: "F[0,45](d_obj < 1)" in running_spec(other), what="new spec on page 2")


def test_invalid_edit_shows_located_error_and_keeps_the_spec(pages, api):
    page = pages[0]
    spec0 = api.ok("state")["spec"]
    page.locator(SPEC_BOX).fill("G(pick -> F[0,30](d_obj < ))")
    page.get_by_role("button", name="Apply", exact=True).click()
    wait_text(page, "Error at line 1, column")
    wait_text(page, "The running task is unchanged.")
    caret = page.locator("pre:has-text('^')")
    assert caret.count() >= 1
    assert api.ok("state")["spec"] == spec0
    assert running_spec(page).strip() == spec0.strip()


def test_event_button_changes_the_robot_state(pages, api):
    page = pages[1]
    st0 = api.ok("state")
    assert st0["console"]["mode"] == "paused"
    page.get_by_role("button", name="pick", exact=True).click()
    wait_until(lambda: "pick" in api.ok("state")["events"]["pending"], what="pick pending")
    api.ok("step", n=30)
    st = api.ok("state")
    armed = [p for p in st["props"] if "d_obj < 1" in p["text"] and p["armed_at"] is not None]
    assert armed, st["props"]
    moved = abs(st["state"]["x"] - st0["state"]["x"]) + abs(st["state"]["y"] - st0["state"]["y"])
    assert moved > 0.05, (st0["state"], st["state"])
    wait_text(page, "active obligation")  # the banner and the obligations table follow
