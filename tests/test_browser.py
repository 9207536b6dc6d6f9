"""The operator's page in a real headless browser (Debian chromium through Playwright), on the real Session.

One console and two pages for the whole module (software WebGL is slow; requestAnimationFrame is throttled
to 5 Hz in headless chromium). The console runs with ``--token``, so each page starts locked and is unlocked with
the token (the first test checks that). The loop is paused so every check is deterministic: the API steps
the robot. A failing test saves a screenshot of each page under tests/artifacts/.
"""

from __future__ import annotations

import re
import shutil

import pytest
from _browser import SPEC_BOX, TOKEN_BOX, open_pages, screenshot_failed
from _viser_probe import wait_until
from conftest import LAB, ApiClient

pytestmark = pytest.mark.browser

TOKEN = "gui-token-77"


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
def pages(console):
    with open_pages(console.url, 2, timeout_ms=60_000) as out:
        yield out


@pytest.fixture
def unlocked(pages):
    """Both pages unlocked with the token (idempotent)."""
    for page in pages:
        if not page.get_by_text("Unlocked for this browser.").is_visible():
            page.locator(TOKEN_BOX).fill(TOKEN)
            page.get_by_role("button", name="Unlock").click()
            page.get_by_text("Unlocked for this browser.").wait_for()
    return pages


@pytest.fixture(autouse=True)
def _screenshot_on_failure(request):
    yield
    screenshot_failed(request, "pages")


def running_spec(page) -> str:
    return page.locator("[data-testid=retask-running-spec]").inner_text()


def wait_text(page, text: str, timeout: float = 60.0) -> None:
    page.get_by_text(text).first.wait_for(timeout=timeout * 1000)


def test_page_is_locked_until_the_token_is_entered(pages, api):
    """Runs first (file order): a fresh page cannot change anything until it is unlocked, but it can stop."""
    page = pages[1]
    if page.get_by_text("Unlocked for this browser.").is_visible():
        pytest.skip("this page was already unlocked by an earlier test")
    page.get_by_role("button", name="pick", exact=True).click()
    wait_text(page, "Enter the operator token")
    assert api.ok("state")["events"]["pending"] == []
    # stopping is the safe direction: a locked page's RUN-STOP stops the robot (named on the log as locked),
    # and only the operator's right releases it (issue 21 §1: it used to say "Locked" and leave it running)
    page.get_by_role("button", name="RUN-STOP").click()
    wait_until(lambda: api.ok("state")["console"]["mode"] == "run-stopped", what="a locked page's RUN-STOP")
    assert "(locked)" in api.ok("state")["console"]["run_stop_reason"]
    page.get_by_role("button", name="Release run-stop and resume").click()
    page.locator("[data-testid=retask-ack][data-status=refused]", has_text="Resume").first.wait_for(timeout=90_000)
    assert api.ok("state")["console"]["mode"] == "run-stopped"
    api.ok("resume")
    api.ok("pause")
    page.locator(TOKEN_BOX).fill("wrong")
    page.get_by_role("button", name="Unlock").click()
    wait_text(page, "Wrong token.")
    page.locator(TOKEN_BOX).fill(TOKEN)
    page.get_by_role("button", name="Unlock").click()
    wait_text(page, "Unlocked for this browser.")
    assert TOKEN not in page.locator(TOKEN_BOX).input_value()  # the box is cleared
    page.get_by_role("button", name="pick", exact=True).click()
    wait_until(lambda: "pick" in api.ok("state")["events"]["pending"], what="pick pending after unlock")
    api.ok("reset")


def test_page_loads_with_scene_status_and_spec(pages, api):
    page = pages[0]
    st = api.ok("state")
    assert st["console"]["mode"] == "paused"
    assert running_spec(page).strip() == st["spec"].strip()
    assert page.locator("[data-testid=retask-banner]").first.is_visible()
    assert page.get_by_role("button", name="Validate").is_visible()
    assert page.get_by_role("button", name="RUN-STOP").is_visible()
    wait_text(page, "Paused at t = 0.00 s")  # t to the control step (0.05 s)


def test_timing_modification_validate_then_apply_seen_by_both_pages(unlocked, api):
    page, other = unlocked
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


def test_invalid_edit_shows_located_error_and_keeps_the_spec(unlocked, api):
    page = unlocked[0]
    spec0 = api.ok("state")["spec"]
    page.locator(SPEC_BOX).fill("G(pick -> F[0,30](d_obj < ))")
    page.get_by_role("button", name="Apply", exact=True).click()
    wait_text(page, "Error at line 1, column")
    wait_text(page, "The running task is unchanged.")
    caret = page.locator("pre:has-text('^')")
    assert caret.count() >= 1
    assert api.ok("state")["spec"] == spec0
    assert running_spec(page).strip() == spec0.strip()


def test_event_button_changes_the_robot_state(unlocked, api):
    page = unlocked[1]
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


def test_deadline_warning_with_one_click_fix(unlocked, api):
    page = unlocked[0]
    api.ok("reset")
    far = api.ok("state")["entities"]["dep1"]  # put obj1 far from the robot: 30 s is not enough
    api.ok("move", entity="obj1", x=far["x"] - 1.0, y=far["y"] + 5.0)
    api.ok("event", name="pick")
    api.ok("step", n=5)
    st = api.ok("state")
    warn = [w for w in st["warnings"] if w["kind"] == "deadline"]
    assert warn and warn[0]["suggestion"], st["warnings"]
    wait_text(page, "AT RISK: F[0,30](d_obj < 1)", timeout=45)  # a deadline at risk (generous: a loaded box)
    m = re.search(r"suggest \[0, (\d+)\]", warn[0]["text"])
    assert m, warn[0]["text"]
    page.get_by_role("button", name="Apply suggested fix").click()
    wait_until(lambda: f"F[0,{m.group(1)}](d_obj < 1)" in api.ok("state")["spec"], what="the fix applied")
    wait_until(lambda: f"F[0,{m.group(1)}](d_obj < 1)" in running_spec(page), what="the fix on the page")
    api.ok("step", n=5)
    assert not [w for w in api.ok("state")["warnings"] if w["kind"] == "deadline"]
    api.ok("reset")


def test_dragging_an_entity_moves_it_through_the_session(unlocked, console, api):
    """The transform-control callback (what a drag in the scene fires) goes through op_move and the token."""
    from types import SimpleNamespace as NS

    import numpy as np

    api.ok("reset")
    e0 = api.ok("state")["entities"]["dep2"]
    goal = np.array([e0["x"] - 0.7, e0["y"] + 0.4, 0.0])
    notes = []
    locked = NS(client_id=-12345, add_notification=lambda title, body, **kw: notes.append((title, body)))
    console.scene.entity_layer.on_drag("dep2", NS(phase="end", client=locked, target=NS(position=goal)))
    assert api.ok("state")["entities"]["dep2"]["x"] == e0["x"]
    assert notes and notes[0][0] == "Locked"
    client = console.server.get_clients()[next(iter(console.gui._unlocked))]
    console.scene.entity_layer.on_drag("dep2", NS(phase="end", client=client, target=NS(position=goal)))
    e1 = api.ok("state")["entities"]["dep2"]
    assert (round(e1["x"], 6), round(e1["y"], 6)) == (round(goal[0], 6), round(goal[1], 6))
    # outside the arena: refused, the entity stays where it was
    outside = NS(phase="end", client=client, target=NS(position=np.array([-3.0, 1.0, 0])))
    console.scene.entity_layer.on_drag("dep2", outside)
    assert api.ok("state")["entities"]["dep2"]["x"] == e1["x"]
    api.ok("reset")


def test_no_longer_relevant_feedback_with_one_click_suggestion(unlocked, api):
    """Edit an obligation that is already met: the page shows the core's feedback and its suggestion,
    and 'Apply suggestion' adds the edit by conjunction."""
    page = unlocked[0]
    api.ok("reset")
    api.ok("modify", spec="& F[0,60](d_obj2 < 1)")
    met = None
    for _ in range(60):
        api.ok("step", n=20)
        met = next((p for p in api.ok("state")["props"] if p["text"] == "F[0,60](d_obj2 < 1)"), None)
        if met and met["met_at"] is not None:
            break
    assert met and met["met_at"] is not None, met
    spec = api.ok("state")["spec"]
    page.locator(SPEC_BOX).fill(spec.replace("F[0,60](d_obj2 < 1)", "F[0,60](d_dep2 < 1)"))
    page.get_by_role("button", name="Apply", exact=True).click()
    wait_text(page, "no-longer-relevant")
    wait_text(page, "modification no longer relevant, add via conjunction")
    button = page.get_by_role("button", name="Apply suggestion (add via conjunction)")
    button.click()
    wait_until(lambda: "conjunction" in api.ok("state")["history"][-1]["kinds"], what="the suggestion applied")
    assert api.ok("state")["history"][-1]["text"].lstrip().startswith("&")
    api.ok("reset")


def test_run_stop_button_is_obeyed_while_visers_thread_pool_is_busy(unlocked, console, api):
    """viser runs plain callbacks on its thread pool, which slow clicks (Apply, Reset) can fill; the
    RUN-STOP button's callback runs on viser's event loop instead, so it is obeyed with the pool full."""
    import threading

    page = unlocked[0]
    pool = console.server._thread_executor
    release = threading.Event()
    for _ in range(getattr(pool, "_max_workers", 32)):
        pool.submit(release.wait, 60)
    try:
        page.get_by_role("button", name="RUN-STOP").click()
        wait_until(lambda: api.ok("state")["console"]["mode"] == "run-stopped", timeout=60, what="run-stopped")
        assert not release.is_set()
        assert "RUN-STOP" in api.ok("state")["console"]["run_stop_reason"]
    finally:
        release.set()
    wait_text(page, "RUN-STOP ENGAGED")
    assert api.ok("resume")["mode"] == "running"
    api.ok("pause")
    api.ok("reset")


def test_each_page_has_its_own_draft_and_load_running_spec_is_instant_with_its_line_breaks(unlocked, console, api):
    """Two browsers, two drafts: what one types stays in its own editor. After a disjunction the running spec
    is still one conjunct a line (then '| …'), in the Running spec box and in the editor after "Load running
    spec", which is obeyed with viser's thread pool full (it never waits behind slow clicks)."""
    import threading

    page, other = unlocked
    api.ok("reset")
    api.ok("modify", spec="| G(pick -> F[0,60](d_obj2 < 1))")
    spec = api.ok("state")["spec"]
    lines = spec.split("\n")
    assert len(lines) == 6 and lines[1].startswith("& G(") and lines[-1] == "| G(pick -> F[0,60](d_obj2 < 1))"
    wait_until(lambda: running_spec(page).strip().split("\n") == lines, what="the running spec, a conjunct a line")
    draft = "& F[0,5](x > 1)"
    page.locator(SPEC_BOX).fill(draft)
    holding = lambda: [cid for cid, d in console.gui._drafts.items() if d.editor.value == draft]  # noqa: E731
    wait_until(lambda: len(holding()) == 1, what="page 1's draft in its own editor, and only there")
    assert other.locator(SPEC_BOX).input_value() != draft  # not shared with the other browser
    other.locator(SPEC_BOX).fill("& F[0,6](x > 1)")  # page 2's own draft: Load must replace it
    wait_until(lambda: any(d.editor.value == "& F[0,6](x > 1)" for d in console.gui._drafts.values()),
               what="page 2's draft")
    pool = console.server._thread_executor
    release = threading.Event()
    for _ in range(getattr(pool, "_max_workers", 32)):
        pool.submit(release.wait, 120)  # longer than the wait below: a Load queued behind them would fail it
    try:
        other.get_by_role("button", name="Load running spec").click()
        wait_until(lambda: other.locator(SPEC_BOX).input_value() == spec, timeout=60, what="page 2's editor loaded")
        assert not release.is_set()
    finally:
        release.set()
    assert page.locator(SPEC_BOX).input_value() == draft  # page 1's draft untouched by page 2's Load
    api.ok("reset")


def test_the_browser_console_stayed_clean(pages):
    """Runs last: no "Tried to update non-existent component" (updates sent to removed GUI elements) and no
    other console error on either page, after everything above (locked clicks, fixes, suggestions, resets)."""
    for page in pages:
        bad = [t for kind, t in page.console_lines if kind == "error" or "non-existent" in t]
        assert not bad, bad[:5]
