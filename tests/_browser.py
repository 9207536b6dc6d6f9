"""Headless chromium on the console's page, shared by the browser tests and bench/console.py.

Software WebGL is slow and headless chromium draws at whatever rate the page asks: ``RAF_THROTTLE``
slows requestAnimationFrame to 5 Hz so a page on a 2-core machine does not starve the console it
watches (the server sends the same updates either way). ``open_pages`` opens pages in one browser and
waits until each answers input; a page that does not is screenshotted under tests/artifacts/.
"""

from __future__ import annotations

import contextlib
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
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
TOKEN_BOX = 'div.mantine-Flex-root:has(label:text-is("Token")) input'


def wait_ready(page) -> None:
    """Connected, scene canvas up, panel built, and the page answering input (software WebGL can keep a
    fresh page busy for several seconds: a trial click waits that out once, with a generous timeout)."""
    page.get_by_text("Connecting...").wait_for(state="hidden", timeout=60_000)
    page.locator("canvas").first.wait_for(state="visible", timeout=60_000)
    page.locator("[data-testid=retask-running-spec]").wait_for(timeout=60_000)
    # visible and enabled, not a trial click: that also waits for the button to stop moving, which a
    # panel whose status lines rewrap as the clock runs may not do for a long time on a starved page
    button = page.get_by_role("button", name="Load running spec")
    button.wait_for(state="visible", timeout=60_000)
    deadline = time.monotonic() + 60
    while not button.is_enabled() and time.monotonic() < deadline:
        time.sleep(0.1)


@contextlib.contextmanager
def open_pages(url: str, n: int = 1, *, name: str = "setup", timeout_ms: int = 30_000, ready=wait_ready,
               throttle: bool = True) -> Iterator[list]:
    """``n`` pages of ``url`` in one headless chromium, each ready (``ready(page)``) before the block runs;
    each page's console messages are kept in ``page.console_lines`` (type, text)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
        try:
            pages = [_new_page(browser, url, timeout_ms, throttle) for _ in range(n)]
            for i, page in enumerate(pages):
                try:
                    ready(page)
                except Exception:
                    screenshot(page, f"{name}-page{i}" if n > 1 else name)
                    raise
            yield pages
        finally:
            browser.close()


def _new_page(browser, url: str, timeout_ms: int, throttle: bool):
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    ctx.set_default_timeout(timeout_ms)
    page = ctx.new_page()
    page.console_lines = []  # every console message, for the clean-console checks
    page.on("console", lambda m, page=page: page.console_lines.append((m.type, m.text)))
    if throttle:
        page.add_init_script(RAF_THROTTLE)
    page.goto(url)
    return page


def screenshot(page, name: str) -> None:
    """Save the page under tests/artifacts/NAME.png (never raises: it is for a failure report)."""
    try:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)
    except Exception:  # noqa: BLE001 - the page may be gone with the failure being reported
        pass


def screenshot_failed(request, fixture: str) -> None:
    """After a test: if it failed, screenshot the page(s) of ``fixture`` (a page or a list of pages)."""
    rep = getattr(request.node, "rep_call", None)
    if rep is None or not rep.failed or fixture not in request.fixturenames:
        return
    got = request.getfixturevalue(fixture)
    pages = got if isinstance(got, list) else [got]
    for i, page in enumerate(pages):
        screenshot(page, f"{request.node.name}-page{i}" if len(pages) > 1 else request.node.name)
