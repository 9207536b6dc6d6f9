"""Edits that fit real time (issue 21 §3) in a real headless browser: a Validate whose verdict would come
too late says so and offers "Hold the robot while I edit" (the robot pauses at once, the banner shows the
hold, Apply or Cancel resumes it), and a bound change followed by a conjunction reverts selectively from
the timeline's Modification picker, the plan in plain words with its diff.

One console (no token, paused) and one page for the module, as in test_browser_controls.py. Every wait is on
a condition with a generous deadline; the "too late" margin is made large here so that the test does not
race the robot's clock (which obligation is named is the behaviour under test, not the machine's speed).
"""

from __future__ import annotations

import re
import shutil

import pytest
from _browser import SPEC_BOX, open_pages
from _viser_probe import wait_until
from conftest import LAB
from test_browser_controls import _screenshot_on_failure, last_seq, wait_ack  # noqa: F401 (autouse fixture)

pytestmark = pytest.mark.browser

WAIT = 90.0  # generous: a loaded 2-core machine
AVOID = "G[0,100](dist(cone1) > 0.3 & dist(cone2) > 0.3)"


@pytest.fixture(scope="module")
def console(make_console_module):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    return make_console_module(LAB, paused=True, urdf=False)


@pytest.fixture(scope="module")
def page(console):
    with open_pages(console.url, name="edits-setup") as (pg,):
        yield pg


def _timing(spec: str, hi: int) -> str:
    return re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", f"F[0,{hi}](d_obj < 1)", spec, count=1)


def _hold_line(page) -> str:
    loc = page.locator("[data-testid=retask-hold-state]")
    return loc.first.inner_text() if loc.count() else ""


def _apply(page) -> dict:
    """Click Apply (a second time when Validate predicted the edit infeasible: Apply asks once)."""
    before = last_seq(page)
    page.get_by_role("button", name="Apply", exact=True).click()
    got: dict = {}

    def answered() -> bool:
        from test_browser_controls import acks

        for a in acks(page):
            if a["seq"] > before and "Apply" in a["text"] and a["status"] in ("done", "refused"):
                got.update(a)
                return True
        return False

    wait_until(answered, WAIT, "Apply answered")
    if got["status"] == "refused" and "Apply again" in got["text"]:
        before = last_seq(page)
        page.get_by_role("button", name="Apply", exact=True).click()
        return wait_ack(page, "Apply", before, timeout=WAIT)
    return got


def test_a_late_verdict_offers_to_hold_the_robot_and_apply_or_cancel_resumes_it(page, console, api):
    api.ok("reset")
    spec0 = api.ok("state")["spec"]
    far = api.ok("state")["entities"]["dep1"]
    api.ok("move", entity="obj1", x=far["x"] - 1.0, y=far["y"] + 5.0)  # the pick obligation stays pending
    api.ok("speed", percent=10)
    margin = console.edits.margin_s
    console.edits.margin_s = 1e6  # every pending deadline is "too soon" (see the module docstring)
    try:
        api.ok("event", name="pick")
        api.ok("resume")
        wait_until(lambda: any(p.get("armed_at") is not None and "d_obj < 1" in p.get("text", "")
                               for p in api.ok("state")["props"]), WAIT, "the pick obligation armed")
        page.locator(SPEC_BOX).fill(_timing(spec0, 120))
        before = last_seq(page)
        page.get_by_role("button", name="Validate").click()
        page.get_by_text("This verdict may come too late").first.wait_for(timeout=WAIT * 1000)
        page.get_by_text(re.compile(r"F\[0,30\]\(d_obj < 1\) is due at t = 30\.0 s")).first.wait_for(
            timeout=WAIT * 1000)
        wait_ack(page, "Validate", before, timeout=WAIT)
        assert console.loop.mode == "running"  # saying so changes nothing by itself
        page.get_by_role("button", name="Hold the robot while I edit").click()
        wait_until(lambda: console.loop.mode == "paused", WAIT, "the robot paused by the hold")
        wait_until(lambda: "HELD for an edit" in _hold_line(page), WAIT, "the hold in the banner")
        assert "Apply or Cancel edit resumes it" in _hold_line(page)
        assert api.ok("state")["hold"]["resumes"] is True
        page.get_by_role("button", name="Cancel edit (resume)").wait_for(timeout=WAIT * 1000)
        done = _apply(page)
        assert done["status"] == "done" and "applied (timing)" in done["text"], done
        wait_until(lambda: console.loop.mode == "running", WAIT, "the robot running again after Apply")
        assert "F[0,120](d_obj < 1)" in api.ok("state")["spec"] and api.ok("state")["hold"] is None
        wait_until(lambda: _hold_line(page) == "", WAIT, "the hold gone from the banner")
        # on request, and Cancel resumes
        page.get_by_role("button", name="Hold the robot while I edit").click()
        wait_until(lambda: console.loop.mode == "paused", WAIT, "paused by the second hold")
        before = last_seq(page)
        page.get_by_role("button", name="Cancel edit (resume)").click()
        wait_ack(page, "Cancel edit", before, timeout=WAIT)
        wait_until(lambda: console.loop.mode == "running", WAIT, "running again after Cancel")
        assert api.ok("state")["hold"] is None
    finally:
        console.edits.margin_s = margin
        api.ok("pause")
        api.ok("speed", percent=100)


def test_a_bound_change_followed_by_a_conjunction_reverts_selectively_from_the_timeline(page, console, api):
    api.ok("reset")
    spec0 = api.ok("state")["spec"]
    api.ok("event", name="pick")
    api.ok("step", n=4)
    api.ok("modify", spec=_timing(spec0, 45))
    api.ok("step", n=4)
    api.ok("modify", spec="& " + AVOID)
    api.ok("step", n=4)
    label = f"#1 t = {api.ok('state')['history'][0]['t']:.2f} s: timing (API)"
    wait_until(lambda: label in console.gui._mod_opts, WAIT, f"{label} among the pickers' options")
    box = page.locator("div.mantine-Flex-root:has(label:text-is('Modification')) input").first
    box.click()
    page.get_by_role("option", name=label, exact=True).click()
    page.get_by_text(re.compile(r"Reverting it now \(selective\)")).first.wait_for(timeout=WAIT * 1000)
    page.get_by_text(re.compile(r"every later modification is kept")).first.wait_for(timeout=WAIT * 1000)
    page.get_by_text("+ G(pick -> F[0,30](d_obj < 1))").first.wait_for(timeout=WAIT * 1000)
    before = last_seq(page)
    page.get_by_role("button", name="Validate revert").click()
    checked = wait_ack(page, "Validate revert #1", before, timeout=WAIT)
    assert "valid (timing); nothing changed yet" in checked["text"], checked
    before = last_seq(page)
    page.get_by_role("button", name="Revert this modification").click()
    done = wait_ack(page, "Revert #1", before, timeout=WAIT)
    assert "applied (timing)" in done["text"], done
    spec = api.ok("state")["spec"]
    assert "F[0,30](d_obj < 1)" in spec and "F[0,45]" not in spec and AVOID in spec  # the conjunction kept
    # the conjunction: released (its window closes now), said so before the click
    label2 = f"#2 t = {api.ok('state')['history'][1]['t']:.2f} s: conjunction (API)"
    wait_until(lambda: label2 in console.gui._mod_opts, WAIT, f"{label2} among the pickers' options")
    box.click()
    page.get_by_role("option", name=label2, exact=True).click()
    page.get_by_text(re.compile(r"Reverting it now \(release\)")).first.wait_for(timeout=WAIT * 1000)
    page.get_by_text(re.compile(r"ends now")).first.wait_for(timeout=WAIT * 1000)
