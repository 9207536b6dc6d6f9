"""The past as it was (issue 21 §2): after a predicate or bound change, an outcome already decided keeps the
predicate and bound in force when it was decided, in Phases and on the timeline. Through the API and the
panels' own handles (the page renders exactly that HTML)."""

from __future__ import annotations

import re

import pytest
from _viser_probe import wait_until
from conftest import LAB

START = "G(pick -> F[0,30](d_obj < 1)) & F[0,90](d_dep < 1)"


@pytest.fixture
def console(make_console):
    return make_console(LAB, spec_text=START, paused=True, urdf=False)


def _node(html_: str, text: str) -> str | None:
    """The phase node box showing ``text`` (its state and detail), None if there is none."""
    for box in re.findall(r"<span data-testid='retask-phase-node'.*?</span></span>", html_):
        if f"<code>{text}</code>" in box.replace("&lt;", "<"):
            return box
    return None


def _met(api) -> bool:
    return any(p["text"] == "F[0,30](d_obj < 1)" and p["met_at"] is not None for p in api.ok("state")["props"])


def test_a_met_obligation_keeps_the_predicate_and_bound_it_was_met_under(console, api_client):
    api = api_client(console)
    gui = console.gui
    api.ok("event", name="pick")
    for _ in range(60):  # the robot drives to obj1 (about 10 s of simulated time)
        if _met(api):
            break
        api.ok("step", n=20)
    assert _met(api)
    gui.update(console.loop.snapshot())
    assert "met" in (_node(gui.phases.phases_html.content, "F[0,30](d_obj < 1)") or "")
    # the predicate changes (d_obj -> d_obj2), then the bound (30 -> 45): the robot never went to obj2
    assert api.ok("modify", spec="G(pick -> F[0,30](d_obj2 < 1)) & F[0,90](d_dep < 1)")["ok"]
    assert api.ok("modify", spec="G(pick -> F[0,45](d_obj2 < 1)) & F[0,90](d_dep < 1)")["ok"]
    wait_until(lambda: "d_obj2" in console.loop.snapshot().get("spec", ""), what="the new spec in telemetry")
    gui.update(console.loop.snapshot())
    shown = gui.phases.phases_html.content
    box = _node(shown, "F[0,30](d_obj < 1)")
    # met, under the text it was met under, saying what the spec reads now (it read "waiting · not armed" for
    # the new text, or "met F[0,30](d_obj2 < 1)")
    assert box is not None and "data-state='met'" in box and "now reads F[0,45](d_obj2 &lt; 1)" in box, shown
    assert _node(shown, "F[0,45](d_obj2 < 1)") is None, shown
    texts = [m.text for m in console.timeline.marks() if m.kind == "phase"]
    assert not [x for x in texts if "d_obj2" in x and "met" in x], texts  # no entry claims obj2 was reached
    assert [x for x in texts if x == "F[0,30](d_obj < 1): met"], texts
