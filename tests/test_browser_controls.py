"""The operator's controls in a real headless browser (issue 14 §4): clicks applied in order and
acknowledged, RUN-STOP pinned and on a key, Reset that asks first, the speed limit, entity x/y fields.

One console (no token, paused) and one page for the module, as in test_browser.py (software WebGL is slow:
requestAnimationFrame throttled). Every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import shutil

import pytest
from _browser import open_pages, screenshot_failed
from _viser_probe import wait_until
from conftest import LAB

pytestmark = pytest.mark.browser

WAIT = 90.0  # generous: a loaded 2-core machine


@pytest.fixture(scope="module")
def console(make_console_module):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    return make_console_module(LAB, paused=True, urdf=False)


@pytest.fixture(scope="module")
def page(console):
    with open_pages(console.url, name="controls-setup") as (pg,):
        yield pg


@pytest.fixture(autouse=True)
def _screenshot_on_failure(request):
    yield
    screenshot_failed(request, "page")


def acks(page) -> list[dict]:
    """The acknowledgements in the page, newest first, read in one go (the list re-renders as it changes)."""
    rows = page.locator("[data-testid=retask-ack]").evaluate_all(
        "els => els.map(e => [e.dataset.seq, e.dataset.status, e.innerText])"
    )
    return [{"seq": int(seq), "status": st, "text": text} for seq, st, text in rows]


def ack(page, label: str) -> dict | None:
    """The newest acknowledgement in the page whose label starts with ``label``: {seq, status, text}."""
    for a in acks(page):
        if a["text"].split(": ", 1)[0].split(" ", 1)[-1].startswith(label):
            return a
    return None


def wait_ack(page, label: str, after: int, status: str = "done", timeout: float = WAIT) -> dict:
    """Wait until an acknowledgement newer than ``after`` for ``label`` reaches ``status``."""
    found: dict = {}

    def check() -> bool:
        for a in acks(page):
            name = a["text"].split(": ", 1)[0].split(" ", 1)[-1]
            if name.startswith(label) and a["seq"] > after and a["status"] == status:
                found.update(a)
                return True
        return False

    wait_until(check, timeout, f"acknowledgement of {label} ({status})")
    return found


def last_seq(page) -> int:
    return max((a["seq"] for a in acks(page)), default=0)


def banner_runstop(page) -> str:
    return page.locator("[data-testid=retask-runstop-state]").first.inner_text()


def test_an_event_clicked_right_after_resume_is_applied_in_order_and_acknowledged(page, api):
    """The field report: an event clicked right after Resume was dropped in 2 of 3 tries. Three tries here,
    each click straight after the other: the event arms its obligation every time, and the page answers
    each click in click order (Resume first, then the event, with when it took effect)."""
    for _ in range(3):
        api.ok("reset")
        wait_until(lambda: "Paused at t = 0.00 s" in page.locator("[data-testid=retask-banner]").first.inner_text(),
                   WAIT, "the page showing the reset")
        before = last_seq(page)
        page.get_by_role("button", name="Resume", exact=True).click()
        page.get_by_role("button", name="pick", exact=True).click()
        resumed = wait_ack(page, "Resume", before)
        sent = wait_ack(page, "event pick", before)
        assert resumed["seq"] < sent["seq"], (resumed, sent)  # answered in the order clicked
        assert "running at t =" in resumed["text"] and "sent at t =" in sent["text"], (resumed, sent)
        wait_until(
            lambda: any("d_obj < 1" in p["text"] and p["armed_at"] is not None for p in api.ok("state")["props"]),
            WAIT,
            "pick armed its obligation",
        )
        api.ok("pause")
    api.ok("reset")


def test_run_stop_is_pinned_bound_to_escape_and_reset_asks_first(page, api):
    api.ok("reset")
    stop = page.get_by_role("button", name="RUN-STOP")
    box0 = stop.bounding_box()
    # scroll the control panel to its end: the pinned button does not move
    page.get_by_text("History").last.scroll_into_view_if_needed()
    assert stop.bounding_box() == box0 and box0["y"] > 700 and box0["x"] < 100, (box0, stop.bounding_box())
    wait_until(lambda: "off" in banner_runstop(page), WAIT, "the banner's RUN-STOP state (off)")
    page.mouse.click(box0["x"] + 400, box0["y"] - 300)  # focus the scene, not a text box
    page.keyboard.press("Escape")
    wait_until(lambda: api.ok("state")["console"]["mode"] == "run-stopped", WAIT, "Esc engaged RUN-STOP")
    wait_until(lambda: "ENGAGED" in banner_runstop(page), WAIT, "the banner's RUN-STOP state (engaged)")
    assert "RUN-STOP ENGAGED" in page.locator("[data-testid=retask-banner]").first.inner_text()
    # Reset asks first; Cancel changes nothing
    api.ok("resume")
    api.ok("pause")
    api.ok("event", name="pick")
    api.ok("step", n=10)
    t_before = api.ok("state")["t"]
    api.ok("run_stop")
    page.get_by_role("button", name="Reset…").click()
    page.get_by_text("Reset the run?").wait_for(timeout=WAIT * 1000)
    before = last_seq(page)
    page.get_by_role("button", name="Cancel").click()
    wait_ack(page, "Reset", before, status="refused")
    assert api.ok("state")["t"] == t_before
    # confirmed while run-stopped: back to t = 0 and the banner still (truly) says RUN-STOP
    page.get_by_role("button", name="Reset…").click()
    before = last_seq(page)
    page.get_by_role("button", name="Reset now").click()
    done = wait_ack(page, "Reset", before)
    assert "RUN-STOP is still engaged" in done["text"], done
    st = api.ok("state")
    assert st["t"] == 0.0 and st["console"]["mode"] == "run-stopped", st["console"]
    wait_until(lambda: "ENGAGED" in banner_runstop(page), WAIT, "banner after reset")
    assert "RUN-STOP ENGAGED" in page.locator("[data-testid=retask-banner]").first.inner_text()
    api.ok("resume")
    api.ok("pause")
    api.ok("reset")


def test_speed_limit_slider_and_entity_fields(page, api, console):
    api.ok("reset")
    slider = page.locator("div.mantine-Flex-root:has(label:text-is('Speed limit [%]')) [role=slider]").first
    before = last_seq(page)
    slider.focus()
    page.keyboard.press("Home")  # keyboard: to the minimum, 10 %
    wait_ack(page, "Speed limit 10", before)
    wait_until(lambda: api.ok("state")["speed_scale"] == 0.1, WAIT, "speed 10 % in the session")
    # an entity's numeric fields: type x and y, then Move: one move (x alone moved it before y was typed)
    e0 = api.ok("state")["entities"]["dep2"]
    row = page.locator("div.mantine-Flex-root:has(label:text-is('dep2 x, y [m]'))")
    x_box, y_box = row.locator("input").nth(0), row.locator("input").nth(1)
    new_x, new_y = round(e0["x"] - 0.5, 2), round(e0["y"] - 0.25, 2)
    moves0 = [m for m in console.timeline.marks() if m.kind == "move"]
    x_box.fill(str(new_x))
    x_box.press("Tab")
    y_box.fill(str(new_y))
    y_box.press("Tab")
    assert api.ok("state")["entities"]["dep2"]["x"] == pytest.approx(e0["x"], abs=1e-3)  # typing moves nothing
    before = last_seq(page)
    page.get_by_role("button", name="Move dep2", exact=True).click()
    wait_ack(page, "Move dep2", before)
    st = api.ok("state")["entities"]["dep2"]
    assert (st["x"], st["y"]) == (pytest.approx(new_x, abs=1e-6), pytest.approx(new_y, abs=1e-6))
    moves = [m for m in console.timeline.marks() if m.kind == "move"][len(moves0):]
    assert len(moves) == 1 and moves[0].who.startswith("browser "), moves
    # a move the world refuses (outside the arena) is acknowledged as refused, and the field goes back
    x_box.fill("-5")
    x_box.press("Tab")
    before = last_seq(page)
    page.get_by_role("button", name="Move dep2", exact=True).click()
    refused = wait_ack(page, "Move dep2", before, status="refused")
    assert "dep2" in refused["text"].split(": refused", 1)[1], refused  # the world says why
    wait_until(lambda: abs(float(x_box.input_value()) - new_x) < 1e-3, WAIT, "the field shows dep2 again")


def test_the_world_moving_an_entity_is_never_acknowledged_or_logged_as_the_operators(page, api, console):
    """Issue 21 §2: while obj1 was carried (moving every step), the page's echo of the positions it was
    shown came back as "Move obj1: refused — held by the gripper", and two moves nobody made were logged."""
    api.ok("reset")
    before = last_seq(page)
    moves0 = len([m for m in console.timeline.marks() if m.kind == "move"])
    e0 = api.ok("state")["entities"]["obj1"]
    for i in range(40):  # the world moves obj1 about as fast as a carried object moves
        api.ok("move", entity="obj1", x=e0["x"] + 0.05 * (i % 10), y=e0["y"])
    row = page.locator("div.mantine-Flex-root:has(label:text-is('obj1 x, y [m]'))")
    last_x = e0["x"] + 0.05 * 9
    wait_until(lambda: abs(float(row.locator("input").first.input_value()) - last_x) < 1e-2, WAIT,
               "the field follows the world")
    assert [a for a in acks(page) if a["seq"] > before and "Move obj1" in a["text"]] == []
    marks = [m for m in console.timeline.marks() if m.kind == "move"][moves0:]
    assert len(marks) == 40 and all(m.who == "API" for m in marks), [m.who for m in marks]
    api.ok("speed", percent=100)
    api.ok("reset")


def test_drag_shows_the_coordinates_under_the_handle_then_the_name(page, console, api):
    """While a handle moves, the entity's label reads where it would go (a scene update at 10 Hz at most
    sends the move); at the end the plain name is back and the entity is there. ``page``: the drag's end
    needs a connected browser (pytest may otherwise order this test after the module's page is gone)."""
    from types import SimpleNamespace as NS

    import numpy as np

    from console.scene import HANDLE_MIN_SCALE, drag_readout

    api.ok("reset")
    e0 = api.ok("state")["entities"]["dep2"]
    label = console.scene.entities["dep2"]["label"]
    goal = np.array([e0["x"] - 0.4, e0["y"] + 0.3, 0.0])
    console.scene.entity_layer.on_drag("dep2", NS(phase="update", client=None, target=NS(position=goal)))
    assert label.text == drag_readout("dep2", goal[0], goal[1]) == f"dep2 ({goal[0]:.2f}, {goal[1]:.2f}) m"
    client = next(iter(console.server.get_clients().values()))
    console.scene.entity_layer.on_drag("dep2", NS(phase="end", client=client, target=NS(position=goal)))
    assert label.text == "dep2"
    e1 = api.ok("state")["entities"]["dep2"]
    assert (round(e1["x"], 6), round(e1["y"], 6)) == (round(goal[0], 6), round(goal[1], 6))
    assert console.scene.entities["dep2"]["ctrl"].scale >= HANDLE_MIN_SCALE
    api.ok("reset")


def test_phase_view_follows_the_run_and_highlights_an_obligation(page, console, api):
    api.ok("reset")
    api.ok("event", name="pick")
    api.ok("step", n=3)
    lanes = page.locator("[data-testid=retask-lane]")
    wait_until(lambda: lanes.count() == 5 and lanes.first.get_attribute("data-armed") == "true", WAIT,
               "the first lane armed in the page")
    assert lanes.nth(2).get_attribute("data-armed") == "false"
    first = lanes.first.locator("[data-testid=retask-phase-node]").first
    assert first.get_attribute("data-state") in ("ok", "tight", "AT RISK")
    assert "F[0,30](d_obj < 1)" in first.inner_text()
    reach = next(p for p in api.ok("state")["props"] if p["text"] == "F[0,30](d_obj < 1)")
    assert f"due t = {reach['deadline']:.2f} s" in first.inner_text()  # its deadline, to the control step
    name = first.get_attribute("data-names").split()[-1]
    box = page.locator("div.mantine-Flex-root:has(label:text-is('Highlight')) input").first
    box.click()
    page.get_by_role("option", name="F[0,30](d_obj < 1)").click()
    wait_until(lambda: console.scene.highlight == name, WAIT, "the scene highlighting the chosen obligation")
    wait_until(lambda: "3px solid" in (first.get_attribute("style") or ""), WAIT, "the node outlined in the page")
    api.ok("reset")


def test_light_mode_is_chosen_on_a_software_renderer(page, console):
    """Headless chromium renders WebGL in software: the page ticks its own "Light render mode" box, and the
    console draws the robot from primitives without shadows at a lower scene rate; unticking restores it."""
    import re

    renderer = page.evaluate("() => window.__retaskRenderer || ''")
    assert re.search(r"SwiftShader|llvmpipe|softpipe|software", renderer, re.I), renderer
    wait_until(lambda: console.scene.light, WAIT, "the console in light mode")
    assert page.evaluate("() => window.__retaskLight") is True
    box = page.locator("div.mantine-Flex-root:has(label:text-is('Light render mode')) input[type=checkbox]").first
    assert box.is_checked()
    box.uncheck()
    wait_until(lambda: not console.scene.light, WAIT, "full render mode again")
    box.check()
    wait_until(lambda: console.scene.light, WAIT, "light mode again")


def test_the_browser_console_stayed_clean(page, api):
    """Runs last: no "Tried to update non-existent component" (updates sent to removed GUI elements) and no
    page errors in everything the tests above did, nor while the task moves on to its next phase (the
    slack plot's series change: main rebuilt the plot then, and a buffered update reached the removed one)."""
    api.ok("reset")
    api.ok("event", name="pick")
    for _ in range(200):
        api.ok("step", n=20)
        props = api.ok("state")["props"]
        if any("theta_obj < 0.1" in p["text"] and p["armed_at"] is not None for p in props):
            break
    legend = page.locator(".u-legend")
    wait_until(lambda: "theta_obj < 0.1" in legend.first.inner_text(), WAIT, "the plot showing the next phase")
    api.ok("step", n=20)
    wait_until(lambda: "met" in page.locator("[data-testid=retask-phases]").inner_text(), WAIT, "phases caught up")
    bad = [t for kind, t in page.console_lines if kind == "error" or "non-existent" in t]
    assert not bad, bad[:5]


def test_an_event_says_when_it_takes_effect_or_why_it_cannot(page, console, api):
    """The acknowledgement's text for an event: paused (next step), run-stopped (held until release: clicked
    in the page, acknowledged there), an unknown name (refused, naming the known ones; no button sends one)."""
    from core.errors import RetaskError

    api.ok("reset")
    assert "paused: true at the next step" in console.gui._do_event("pick")
    api.ok("run_stop")
    wait_until(lambda: "ENGAGED" in banner_runstop(page), WAIT, "the banner's RUN-STOP state (engaged)")
    before = last_seq(page)
    page.get_by_role("button", name="pick", exact=True).click()
    held = wait_ack(page, "event pick", before)
    assert "held: true at the first step after the RUN-STOP is released" in held["text"], held
    api.ok("resume")
    api.ok("pause")
    with pytest.raises(RetaskError) as ei:
        console.gui._do_event("no_such_event")
    assert "unknown event" in ei.value.message and "pick" in ei.value.message
    api.ok("reset")
