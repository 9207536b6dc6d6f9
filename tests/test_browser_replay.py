"""Replay in a real headless browser (issue 14 §3): the page shows the replayed time, the time slider moves
it, the speed dropdown sets the playback speed, Play plays, and the controls that would reach a robot are
disabled.

One replaying console (a 6 s ``retask sim --log`` run of demo1) and one page for the module, as in
test_browser_controls.py. Every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import shutil

import pytest
from _browser import open_pages, wait_ready
from _viser_probe import wait_until
from test_replay import LAB_FAR, sim_log

from console.app import replay_session
from console.replay import ReplaySource

pytestmark = pytest.mark.browser

WAIT = 90.0  # generous: a loaded 2-core machine
SLIDER = "div.mantine-Flex-root:has(label:text-is('Replay t [s]')) [role=slider]"


@pytest.fixture(scope="module")
def console(make_console_module, tmp_path_factory):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    src = ReplaySource(sim_log(tmp_path_factory.mktemp("browser_replay")))
    return make_console_module(LAB_FAR, session=replay_session(src), replay=src, paused=True, urdf=False)


def _replay_ready(page) -> None:
    wait_ready(page)
    page.locator("[data-testid=retask-replay-t]").wait_for(timeout=60_000)


@pytest.fixture(scope="module")
def page(console):
    with open_pages(console.url, name="replay-setup", ready=_replay_ready) as (pg,):
        yield pg


def shown_t(page) -> str:
    return page.locator("[data-testid=retask-replay-t]").first.inner_text()


def test_page_shows_the_replayed_time_and_scrubbing_moves_it(page, api, console):
    src = console.replay
    assert shown_t(page) == f"t = {src.t_start:.2f} s"
    slider = page.locator(SLIDER).first
    slider.focus()
    page.keyboard.press("End")  # keyboard scrubbing: to the end of the run
    end = f"t = {src.t_end:.2f} s"
    wait_until(lambda: shown_t(page) == end, WAIT, f"the page showing {end}")
    assert api.ok("state")["t"] == src.t_end
    page.keyboard.press("Home")
    start = f"t = {src.t_start:.2f} s"
    wait_until(lambda: shown_t(page) == start, WAIT, f"the page showing {start}")
    assert api.ok("state")["t"] == src.t_start
    # the status line and banner carry the same time as the replay's own line
    wait_until(lambda: f"t = {src.t_start:.2f} s" in page.get_by_text("control step").first.inner_text(), WAIT,
               "the status line at the start")


def test_play_advances_the_page_and_robot_controls_are_disabled(page, api, console):
    for name in ("pick", "Apply", "Validate", "Step 1", "Reset…"):
        assert page.get_by_role("button", name=name, exact=True).first.is_disabled(), name
    api.ok("seek", t=0.0)
    wait_until(lambda: shown_t(page) == "t = 0.00 s", WAIT, "the page at t = 0")
    # the playback speed from its dropdown: the replay plays at half speed and the page says so
    page.locator("div.mantine-Flex-root:has(label:text-is('Replay speed')) input").first.click()
    page.get_by_role("option", name="0.5x", exact=True).click()
    wait_until(lambda: console.loop.speed == 0.5, WAIT, "the replay at 0.5x")
    replay_line = page.locator("[data-testid=retask-replay]").first
    wait_until(lambda: "paused at 0.5x" in replay_line.inner_text(), WAIT, "the page saying 0.5x")
    page.get_by_role("button", name="Play", exact=True).click()
    wait_until(lambda: shown_t(page) != "t = 0.00 s", WAIT, "the page's time advancing")
    wait_until(lambda: "playing at 0.5x" in replay_line.inner_text(), WAIT, "the page saying it plays at 0.5x")
    api.ok("pause")
    assert api.ok("state")["console"]["mode"] == "paused"
    assert console.session.steps == 0  # nothing stepped a Session


def test_a_replay_says_at_the_button_that_it_has_no_robot_to_stop(page):
    """Issue 21 §1/§4: a page that cannot stop a robot says so where RUN-STOP is; its words are the log's."""
    button = page.get_by_role("button", name="No robot here (replay)")
    button.wait_for(timeout=WAIT * 1000)
    assert button.is_disabled()
    assert page.locator("button:has-text('RUN-STOP')").count() == 0
    state = page.locator("[data-testid=retask-runstop-state]").first.inner_text()
    assert "no robot here — this page replays a log" in state, state
