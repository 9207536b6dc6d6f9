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
from test_replay import LAB_FAR, _reset_log, sim_log

from console.gui.text import obligation_tag
from console.phases import build_lanes
from console.replay import ReplaySource
from console.startup import replay_session
from core.parse import parse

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


def test_panels_show_the_log_at_the_slider_time_in_a_replays_words(page, api, console):
    """Issue 21 §4: at the slider's time Phases shows the logged propositions' states (not every phase
    "waiting"), the scene's trail is the logged path, and the banner speaks of a replay: Play, no robot, no
    RUN-STOP."""
    src = console.replay
    slider = page.locator(SLIDER).first
    slider.focus()
    page.keyboard.press("End")
    end = f"t = {src.t_end:.2f} s"
    wait_until(lambda: shown_t(page) == end, WAIT, f"the page showing {end}")
    snap = api.ok("state")
    lanes = build_lanes(parse(snap["spec"], console.session.scenario.vocabulary).formula, snap["props"],
                        snap["t"], obligation_tag)
    expected = [n.state for lane in lanes for n in lane.nodes]
    assert any(s != "waiting" for s in expected), expected
    nodes = page.locator("[data-testid=retask-phases] [data-testid=retask-phase-node]")

    def states() -> list[str]:
        return [nodes.nth(i).get_attribute("data-state") for i in range(nodes.count())]

    wait_until(lambda: states() == expected, WAIT, f"Phases showing {expected}")
    # the scene draws the logged path up to the time shown, not a jump from where it last was
    logged = console.loop.trail_points()
    assert len(logged) > 2
    wait_until(lambda: list(console.scene.trail_pts) == logged, WAIT, "the scene's trail being the log's path")
    banner = page.locator("[data-testid=retask-replay-state]").first
    wait_until(lambda: "nothing is sent to a robot" in banner.inner_text(), WAIT, "the banner's replay line")
    top = page.locator("div:has(> [data-testid=retask-replay-state])").first.inner_text()
    assert "Press Play" in top and "Resume" not in top and "RUN-STOP" not in top
    assert page.get_by_role("button", name="RUN-STOP  (Esc)").count() == 0
    # the timeline lists what the log holds up to the time shown, not what happens later
    marks = page.locator("[data-testid=retask-timeline] [data-testid=retask-mark]")

    def mark_ts() -> list[float]:
        return [float(marks.nth(i).get_attribute("data-t")) for i in range(marks.count())]

    wait_until(lambda: any(t > 2.0 for t in mark_ts()), WAIT, "marks after t = 2 s at the end of the run")
    api.ok("seek", t=2.0)
    wait_until(lambda: mark_ts() and max(mark_ts()) <= 2.0, WAIT, "only the marks up to t = 2 s")


def test_play_advances_the_page_and_robot_controls_are_disabled(page, api, console):
    for name in ("pick", "Apply", "Validate"):
        assert page.get_by_role("button", name=name, exact=True).first.is_disabled(), name
    for name in ("Step 1", "Reset…", "RUN-STOP  (Esc)"):  # a replay has no robot: these are not offered
        assert page.get_by_role("button", name=name, exact=True).count() == 0, name
    assert page.locator("label:text-is('Speed limit [%]')").count() == 0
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


def test_the_operator_picks_the_run_of_a_log_with_resets(page, api, console, make_console, tmp_path):
    """Issue 21 §4: a console's log with Resets holds several runs; the Replay folder's Run dropdown plays
    the one picked (last in this module: it opens another log)."""
    path = tmp_path / "resets.mcap"
    _reset_log(make_console, path)
    box = page.locator("div.mantine-Flex-root:has(label:text-is('Log file')) input").first
    box.fill(str(path))
    box.press("Enter")
    wait_until(lambda: console.gui.replay.replay_path.value == str(path), WAIT, "the typed path reaching the console")
    page.get_by_role("button", name="Open log", exact=True).click()
    run_line = page.locator("[data-testid=retask-replay-run]").first
    wait_until(lambda: run_line.count() and run_line.inner_text() == "run 1 of 4", WAIT, "the page saying run 1 of 4")
    page.locator("div.mantine-Flex-root:has(label:text-is('Run')) input").first.click()
    page.get_by_role("option", name="run 3", exact=True).click()
    wait_until(lambda: api.ok("state")["replay"]["run"] == 3, WAIT, "the replay playing run 3")
    wait_until(lambda: run_line.inner_text() == "run 3 of 4", WAIT, "the page saying run 3 of 4")
    third = ReplaySource(path, run=3)
    r = api.ok("state")["replay"]
    assert (r["t_start"], r["t_end"]) == (third.t_start, third.t_end)
    slider = page.locator(SLIDER).first
    slider.focus()
    page.keyboard.press("End")  # the slider spans run 3 now
    end = f"t = {third.t_end:.2f} s"
    wait_until(lambda: shown_t(page) == end, WAIT, f"the page showing {end}")
    assert api.ok("state")["state"] == third.snapshot(third.steps - 1)["state"]


def test_a_replay_says_at_the_button_that_it_has_no_robot_to_stop(page):
    """Issue 21 §1/§4: a page that cannot stop a robot says so where RUN-STOP is; its words are the log's."""
    button = page.get_by_role("button", name="No robot here (replay)")
    button.wait_for(timeout=WAIT * 1000)
    assert button.is_disabled()
    assert page.locator("button:has-text('RUN-STOP')").count() == 0
    state = page.locator("[data-testid=retask-runstop-state]").first.inner_text()
    assert "no robot here — this page replays a log" in state, state
