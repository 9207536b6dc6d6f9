"""Wording and layout (issue 21 §6) in a real headless browser: one wording for a verdict and for the
run-stop's release, a timeline over the whole run with its lanes named, the drag handles explained, the
software-WebGL toast closed once light mode is chosen, the panel and its text scaled with the window, and
light mode's frame cap never slower than full mode.

One console (no token, paused) and one page for the module, at 1280×800 unless a test says otherwise. Every
wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import re
import shutil

import pytest
from _browser import SPEC_BOX, open_pages, screenshot_failed
from _viser_probe import wait_until
from conftest import LAB

from console.gui.page import LIGHT_FRAME_MS, page_html
from console.gui.text import HANDLE_X, HANDLE_XY, HANDLE_Y, RELEASE_LABEL
from console.timeline import MARK_KINDS, lane

pytestmark = pytest.mark.browser

WAIT = 90.0
SCROLLER = ".mantine-ScrollArea-viewport"


@pytest.fixture(scope="module")
def console(make_console_module):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    return make_console_module(LAB, paused=True, urdf=False)


@pytest.fixture(scope="module")
def page(console):
    with open_pages(console.url, name="wording-setup") as (pg,):
        pg.set_viewport_size({"width": 1280, "height": 800})
        yield pg


@pytest.fixture(autouse=True)
def _screenshot_on_failure(request):
    yield
    screenshot_failed(request, "page")


def _notes(page, title: str) -> list[str]:
    return [t for t in page.locator(".mantine-Notification-root:visible").all_inner_texts() if title in t]


def test_an_infeasible_validate_says_so_once_in_the_result_and_its_toast(page, console, api):
    """It read "infeasible: infeasible: …" under the editor and the toast said "valid — nothing changed yet"."""
    api.ok("reset")
    api.ok("event", name="pick")
    api.ok("step", n=4)
    spec = api.ok("state")["spec"]
    tight = re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,2](d_obj < 1)", spec, count=1)
    assert tight != spec
    page.locator(SPEC_BOX).fill(tight)
    page.get_by_role("button", name="Validate", exact=True).click()
    wait_until(lambda: _notes(page, "predicted infeasible"), WAIT, "the toast saying the verdict is infeasible")
    title = _notes(page, "predicted infeasible")[0].splitlines()[0]
    assert title == "Validate: valid but predicted infeasible — nothing changed yet (timing)", title
    assert not _notes(page, "Validate: valid — nothing changed yet")
    result = page.get_by_text(re.compile(r"infeasible:")).first
    result.wait_for(timeout=WAIT * 1e3)
    text = page.locator(SCROLLER).first.inner_text()
    assert "infeasible: F[0,2](d_obj < 1) predicted to miss" in text, text
    assert "infeasible: infeasible" not in text.lower() and "feasible: feasible" not in text.lower(), text


def test_the_banner_names_the_release_button_by_the_label_it_has(page, console, api):
    """The banner said "Resume releases it" while the button read "Release run-stop and resume"."""
    api.ok("reset")
    api.ok("run_stop")
    try:
        state = page.locator("[data-testid=retask-runstop-state]").first
        wait_until(lambda: "ENGAGED" in state.inner_text(), WAIT, "the banner showing the run-stop")
        named = set(re.findall(r"'([^']+)'", page.locator("[data-testid=retask-banner]").first.inner_text()))
        assert named == {RELEASE_LABEL}, named
        button = page.get_by_role("button", name=RELEASE_LABEL, exact=True)
        wait_until(lambda: button.count() == 1 and button.is_visible(), WAIT, "a button with the banner's words")
        assert page.get_by_role("button", name="Resume", exact=True).count() == 0
    finally:
        api.ok("resume")
        api.ok("pause")


_PLOT = """() => {
  const c = Object.values((window.__viserTestpoints || {}).uplots || {}).map(v => v.chart)
    .find(c => c.series.some(s => s.label === 'run-stop'));
  if (!c) return null;
  const a = c.axes.find(a => a.scale === 'marks');
  return {x: [c.scales.x.min, c.scales.x.max], t0: c.data[0][0],
          lanes: a && a._splits ? a._splits.map((s, i) => [s, a._values[i]]) : null};
}"""


def test_the_timeline_covers_the_whole_run_and_names_its_lanes(page, console, api):
    """It showed only the last ~60 s, and its marks were dots in unnamed lanes."""
    api.ok("reset")
    api.ok("event", name="pick")
    n = int(round(90.0 / console.session.dt))  # half a minute longer than the history kept before
    api.ok("step", n=n)
    t_end = api.ok("state")["t"]
    assert t_end >= 89.0
    got: dict = {}

    def whole_run() -> bool:
        got.clear()
        got.update(page.evaluate(_PLOT) or {})
        return bool(got) and got["x"][0] == 0 and got["x"][1] >= t_end and got["t0"] <= 1.0

    wait_until(whole_run, WAIT, "the plot's x axis from the run's start to now")
    assert got["lanes"] is not None, got
    assert {k: y for y, k in got["lanes"]} == {k: lane(k) for k in MARK_KINDS}, got["lanes"]
    assert "since the run's start" in page.locator(".u-title").first.inner_text()


def test_the_scene_legend_explains_the_drag_handles(page, console):
    """The red and green arrows and the blue square on every entity were unexplained."""
    rows = page.locator("[data-testid=retask-legend]").first.evaluate(
        "e => Array.from(e.querySelectorAll('span')).map(s => [getComputedStyle(s).backgroundColor,"
        " (s.nextSibling && s.nextSibling.textContent || '').trim()])")
    colours = {text: rgb for rgb, text in rows}
    for rgb, words in ((HANDLE_X, "arrow: along x"), (HANDLE_Y, "arrow: along y"),
                       (HANDLE_XY, "square: anywhere on the floor")):
        assert colours.get(words) == f"rgb({rgb[0]}, {rgb[1]}, {rgb[2]})", rows
    legend = page.locator("[data-testid=retask-legend]").first.inner_text()
    assert "Handles on each entity" in legend and "drag them to move it" in legend, legend


def test_the_software_webgl_toast_closes_once_light_mode_is_chosen(page, console):
    """viser's "Software WebGL rendering detected" never closed and covered the scene; light mode (its box
    ticked by the page for that very reason) says what the toast said."""
    renderer = page.evaluate("() => window.__retaskRenderer || ''")
    assert re.search(r"SwiftShader|llvmpipe|softpipe|software", renderer, re.I), renderer  # headless chromium
    box = page.locator("div.mantine-Flex-root:has(label:text-is('Light render mode')) input[type=checkbox]").first
    wait_until(box.is_checked, WAIT, "light mode chosen for the software renderer")
    wait_until(lambda: not _notes(page, "Software WebGL rendering detected"), WAIT, "the toast closed")


def _panel(page) -> tuple[float, float]:
    """(panel width, the font size of the banner's RUN-STOP line) in px."""
    return tuple(page.evaluate("""() => {
      const v = document.querySelector('.mantine-ScrollArea-viewport').getBoundingClientRect();
      const b = document.querySelector('[data-testid=retask-runstop-state]');
      return [v.width, parseFloat(getComputedStyle(b).fontSize)];
    }"""))


def test_the_panel_and_its_text_grow_with_the_window(page, console):
    """At 1920×1080 the panel stayed ~384 px wide with ~11 px text."""
    w0, f0 = _panel(page)
    try:
        page.set_viewport_size({"width": 1920, "height": 1080})
        wait_until(lambda: _panel(page)[0] >= 1.3 * w0 and _panel(page)[1] >= 1.3 * f0, WAIT,
                   f"the panel and its text grown with the window (were {w0:.0f} px, {f0:.1f} px)")
        assert _panel(page)[0] <= 0.3 * 1920 + 2  # and still leaves the scene most of the window
    finally:
        page.set_viewport_size({"width": 1280, "height": 800})
    wait_until(lambda: abs(_panel(page)[0] - w0) <= 2 and abs(_panel(page)[1] - f0) <= 0.1, WAIT,
               f"back to its size at 1280×800 ({w0:.0f} px, {f0:.1f} px; now {_panel(page)})")


_STUB_RAF = """(() => {
  window.__q = [];
  window.requestAnimationFrame = cb => { window.__q.push(cb); return window.__q.length; };
  window.cancelAnimationFrame = () => {};
  window.__fire = ts => { const q = window.__q; window.__q = []; q.forEach(c => c(ts)); };
})()"""

_FRAMES = """([light, dt, frames]) => {
  window.__retaskLight = light;
  let n = 0, t0 = window.__t || 0;
  const draw = () => { n++; requestAnimationFrame(draw); };
  requestAnimationFrame(draw);
  for (let k = 1; k <= frames; k++) { window.__fire(t0 + k * dt); }
  window.__t = t0 + frames * dt + 1000;
  window.__q = [];  // the loop stops here
  return n;
}"""


def test_light_mode_skips_frames_instead_of_delaying_them(page):
    """Light mode's cap waited LIGHT_FRAME_MS after every frame, on top of the render time: it drew fewer
    frames than full mode (14.6 vs 19.4 fps). The page script on a page whose requestAnimationFrame the test
    drives frame by frame: at a software renderer's ~19 fps every frame is drawn, faster ones are capped."""
    ctx = page.context.browser.new_context()
    try:
        pg = ctx.new_page()
        pg.evaluate(_STUB_RAF)  # before the page script takes the browser's requestAnimationFrame
        pg.evaluate("h => { document.body.innerHTML = h; }", page_html("stop", "pick"))  # as viser's HTML does
        wait_until(lambda: pg.evaluate("() => !!window.__retaskPage"), WAIT, "the page script installed")
        assert pg.evaluate(_FRAMES, [False, 52.0, 20]) == 20  # full mode: every frame
        assert pg.evaluate(_FRAMES, [True, 52.0, 20]) == 20  # light mode at 19 fps: every frame too
        drawn = pg.evaluate(_FRAMES, [True, 1000 / 60, 60])  # a second at 60 fps: capped
        assert 1000 / (2 * LIGHT_FRAME_MS) <= drawn <= 1000 / LIGHT_FRAME_MS + 1, drawn
        assert pg.evaluate(_FRAMES, [False, 1000 / 60, 60]) == 60  # unticked: no cap
    finally:
        ctx.close()
