"""Rows and scene linked both ways, the phase view, and what the panel says (issue 14 §1, §5), in a real
headless browser on the real Session.

One console (no token, paused) and one page for the module, from test_browser_controls.py's fixtures; the
API steps the robot. Every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import io
import math
import re

import numpy as np
import pytest
import test_browser_controls as _controls
from _browser import SPEC_BOX
from _viser_probe import wait_until

from console.scene import AMBER, GREEN, HIGHLIGHT, RED, RING_CONTRAST_MIN, contrast_ratio

pytestmark = pytest.mark.browser

# test_browser_controls.py's fixtures (module-scoped: this module gets its own console and page)
console, page, _screenshot_on_failure = (
    _controls.console, _controls.page, _controls._screenshot_on_failure)
WAIT = 90.0  # generous: a loaded 2-core machine
CONE = "G[0,100](dist(cone1) > 0.3)"


def _prop(api, text: str) -> dict:
    return next(p for p in api.ok("state")["props"] if p["text"] == text)


def _two_rings(console, api) -> tuple[str, str]:
    """pick sent and a keep-out around cone1 added: two active obligations, each with a ring."""
    api.ok("reset")
    api.ok("modify", spec=f"& {CONE}")
    api.ok("event", name="pick")
    api.ok("step", n=3)
    reach, cone = _prop(api, "F[0,30](d_obj < 1)")["name"], _prop(api, CONE)["name"]
    wait_until(lambda: {f"{reach}_0", f"{cone}_0"} <= set(console.scene.props), WAIT, "both rings drawn")
    return reach, cone


def _row(page, name: str):
    return page.locator(f"[data-testid=retask-obligations] tr[data-retask-ob='{name}']")


def _marked(console, entity: str) -> bool:
    return tuple(console.scene.entities[entity]["mark"].color) == HIGHLIGHT


def _ring_colour(console, name: str) -> tuple | None:
    v = console.scene.props.get(f"{name}_0")
    return None if v is None else tuple(int(c) for c in np.asarray(v["safe"].colors).reshape(-1, 3)[0])  # as drawn


def test_a_row_hovered_or_clicked_highlights_its_ring_and_entity(page, console, api):
    reach, cone = _two_rings(console, api)
    _row(page, reach).wait_for(timeout=WAIT * 1000)
    _row(page, reach).click()
    wait_until(lambda: console.scene.highlight == reach, WAIT, "the clicked row's obligation highlighted")
    wait_until(lambda: _ring_colour(console, reach) == HIGHLIGHT and _marked(console, "obj1"), WAIT,
               "its ring and obj1 magenta")
    assert _ring_colour(console, cone) != HIGHLIGHT and not _marked(console, "cone1")  # drawn in the same frame
    wait_until(lambda: _row(page, reach).get_attribute("data-selected") == "true", WAIT, "the row marked")
    dropdown = page.locator("div.mantine-Flex-root:has(label:text-is('Highlight')) input").first
    wait_until(lambda: dropdown.input_value() == "F[0,30](d_obj < 1)", WAIT, "the dropdown showing it")
    # hover another row: its ring and entity while the pointer is there, the selection again after
    _row(page, cone).hover()
    wait_until(lambda: console.scene.highlight == cone, WAIT, "the hovered row's obligation highlighted")
    wait_until(lambda: _ring_colour(console, cone) == HIGHLIGHT and _marked(console, "cone1"), WAIT,
               "cone1's ring and cone1 magenta")
    assert not _marked(console, "obj1")
    page.mouse.move(700, 450)  # over the scene: no row under the pointer
    wait_until(lambda: console.scene.highlight == reach and _marked(console, "obj1"), WAIT, "back to the selection")
    # the phase view's node is linked too; a second click on the selected row deselects
    node = page.locator(f"[data-testid=retask-phase-node][data-retask-ob='{reach}']")
    wait_until(lambda: "3px solid" in (node.get_attribute("style") or ""), WAIT, "the phase node outlined")
    _row(page, reach).click()
    wait_until(lambda: console.gui.selected is None, WAIT, "deselected (still hovered)")
    page.mouse.move(700, 450)  # over the scene: no row under the pointer
    wait_until(lambda: console.scene.highlight is None and not _marked(console, "obj1"), WAIT, "nothing highlighted")
    wait_until(lambda: _ring_colour(console, reach) != HIGHLIGHT, WAIT, "its ring in its own colour again")


def _screen(page, console, xyz) -> tuple[float, float]:
    """Where a world point is drawn in the page (the client's camera: OpenCV convention, vertical fov)."""
    from viser import transforms as tf

    cam = next(iter(console.server.get_clients().values())).camera
    box = page.locator("canvas").first.bounding_box()
    p = tf.SO3(np.asarray(cam.wxyz)).inverse() @ (np.asarray(xyz, float) - np.asarray(cam.position))
    f = (box["height"] / 2) / math.tan(cam.fov / 2)
    return box["x"] + box["width"] / 2 + f * p[0] / p[2], box["y"] + box["height"] / 2 + f * p[1] / p[2]


def _ring_points(page, console, api, name: str, scale: float = 1.0) -> list[tuple[float, float, float]]:
    """Points of the obligation's ring (at ``scale`` times its radius) on the canvas, each with its distance
    from the robot (m), farthest first."""
    v = console.scene.props[f"{name}_0"]["safe"]
    (cx, cy, _), r = v.position, float(v.scale[0]) * scale
    st = api.ok("state")["state"]
    box = page.locator("canvas").first.bounding_box()
    out = []
    for a in np.linspace(0, 2 * math.pi, 24, endpoint=False):
        wx, wy = cx + r * math.cos(a), cy + r * math.sin(a)
        sx, sy = _screen(page, console, (wx, wy, 0.02))
        if box["x"] + 20 < sx < box["x"] + box["width"] - 20 and box["y"] + 60 < sy < box["y"] + box["height"] - 140:
            out.append((math.hypot(wx - st["x"], wy - st["y"]), sx, sy))
    return sorted(out, reverse=True)


def _ring_point(page, console, api, name: str) -> tuple[float, float]:
    """A point of the obligation's clickable band, on the screen, away from the robot and the panel."""
    pts = _ring_points(page, console, api, name)
    assert pts and pts[0][0] > 0.5, "no point of the ring on screen away from the robot"
    return pts[0][1], pts[0][2]


def test_clicking_a_ring_or_an_entity_in_the_scene_selects_its_row(page, console, api):
    reach, cone = _two_rings(console, api)
    _row(page, reach).wait_for(timeout=WAIT * 1000)
    page.get_by_text("History").last.scroll_into_view_if_needed()  # the rows out of view first
    sx, sy = _ring_point(page, console, api, reach)
    try:
        page.mouse.click(sx, sy)
        # first: the notification closes itself 4 s after it is shown (at load 15 the waits below took longer)
        page.get_by_text("Selected obligation").first.wait_for(timeout=WAIT * 1000)
        wait_until(lambda: console.gui.selected == reach, WAIT, "the clicked ring's obligation selected")
        wait_until(lambda: _row(page, reach).get_attribute("data-selected") == "true", WAIT, "its row marked")
        wait_until(lambda: _row(page, reach).is_visible() and _in_view(page, _row(page, reach)), WAIT,
                   "its row scrolled into view")
        wait_until(lambda: _marked(console, "obj1"), WAIT, "obj1 magenta")
        # the entity itself: cone1's body selects the keep-out whose ring is around it
        c = api.ok("state")["entities"]["cone1"]
        sx, sy = _screen(page, console, (c["x"], c["y"], 0.2))
        page.mouse.click(sx, sy)
        wait_until(lambda: console.gui.selected == cone, WAIT, "cone1 clicked: its keep-out selected")
        wait_until(lambda: _row(page, cone).get_attribute("data-selected") == "true", WAIT, "the keep-out row marked")
        wait_until(lambda: _marked(console, "cone1") and not _marked(console, "obj1"), WAIT,
                   "cone1 magenta, obj1 not")
    finally:
        console.gui.select(None)  # why finally: a selection left behind turns the next test's ring magenta


def _in_view(page, loc) -> bool:
    b = loc.bounding_box()
    return b is not None and 0 <= b["y"] and b["y"] + b["height"] <= page.viewport_size["height"]


def _pixels(page) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=float)


def _patch(img: np.ndarray, x: float, y: float, half: int) -> np.ndarray:
    xi, yi = int(round(x)), int(round(y))
    return img[yi - half: yi + half + 1, xi - half: xi + half + 1].reshape(-1, 3)


def _ring_contrast(page, console, api, name: str, colour: tuple) -> tuple[float, float] | None:
    """(contrast of the drawn ring against the floor just outside it, distance of the drawn ring's colour from
    ``colour``) measured on a screenshot: at each ring point the pixel nearest ``colour`` in a 7x7 patch, the
    floor as the median of a patch at 1.35 times the radius (outside the clickable band). None: not visible."""
    img = _pixels(page)
    ring = _ring_points(page, console, api, name)
    floor = _ring_points(page, console, api, name, scale=1.35)
    if len(ring) < 4 or len(floor) < 4:
        return None
    want = np.asarray(colour, float)
    drawn = []
    for _, x, y in ring[:8]:
        px = _patch(img, x, y, 3)
        drawn.append(px[np.argmin(np.linalg.norm(px - want, axis=1))])
    ring_rgb = np.median(np.asarray(drawn), axis=0)
    floor_rgb = np.median(np.concatenate([_patch(img, x, y, 4) for _, x, y in floor[:8]]), axis=0)
    as_int = tuple(int(round(v)) for v in ring_rgb)
    return contrast_ratio(as_int, tuple(int(round(v)) for v in floor_rgb)), float(np.linalg.norm(ring_rgb - want))


def test_the_ring_after_a_fix_stands_out_from_the_floor(page, console, api):
    """A deadline at risk (red ring), the suggested fix applied in the page: the ring turns amber or green and,
    as drawn in the browser, keeps at least RING_CONTRAST_MIN (WCAG's 3:1 for graphics) against the floor."""
    api.ok("reset")
    far = api.ok("state")["entities"]["dep1"]
    api.ok("move", entity="obj1", x=far["x"] - 1.0, y=far["y"] + 3.0)
    api.ok("event", name="pick")
    api.ok("step", n=5)
    name = _prop(api, "F[0,30](d_obj < 1)")["name"]
    wait_until(lambda: _ring_colour(console, name) == RED, WAIT, "the ring red: the deadline at risk")
    banner = page.locator("[data-testid=retask-banner]").first
    wait_until(lambda: "AT RISK" in banner.inner_text(), WAIT, "the banner at risk")
    assert re.search(r"raised at t = \d+\.\d\d s", banner.inner_text())  # to the control step (0.05 s)
    page.get_by_role("button", name="Apply suggested fix").click()
    wait_until(lambda: "F[0,30](d_obj < 1)" not in api.ok("state")["spec"], WAIT, "the fix applied")
    api.ok("step", n=5)
    wait_until(lambda: _ring_colour(console, name) in (GREEN, AMBER), WAIT, "the ring amber or green after the fix")
    colour = _ring_colour(console, name)
    found: dict = {}

    def drawn() -> bool:
        m = _ring_contrast(page, console, api, name, colour)
        found["m"] = m
        return m is not None and m[1] < 40  # the page has drawn the new colour
    try:
        wait_until(drawn, WAIT, f"the ring drawn in {colour}")
    except AssertionError as e:
        raise AssertionError(f"{e}; last measured (contrast, colour distance): {found.get('m')}") from None
    ratio, _ = found["m"]
    assert ratio >= RING_CONTRAST_MIN, (colour, found)
    api.ok("reset")


def _alts(page) -> list[dict]:
    return page.locator("[data-testid=retask-alt]").evaluate_all(
        "els => els.map(e => ({followed: e.dataset.followed, text: e.innerText}))"
    )


def test_the_phase_view_shows_the_alternative_followed_its_robustness_and_when_it_switched(page, console, api):
    api.ok("reset")
    api.ok("modify", spec="| G(pick -> F[0,60](d_obj2 < 1))")
    api.ok("event", name="pick")
    api.ok("step", n=3)
    st = api.ok("state")
    first = st["followed"]
    wait_until(lambda: len(_alts(page)) == 2 and sum(a["followed"] == "true" for a in _alts(page)) == 1, WAIT,
               "two alternatives, one followed, in the page")
    shown = next(a for a in _alts(page) if a["followed"] == "true")
    m = re.match(rf"alternative {first + 1}: followed (\(no switch so far\)|since t = (\d+\.\d\d) s \(switched\))"
                 r", robustness -?\d+\.\d\d$", shown["text"])
    assert m, shown
    t_before = float(m.group(2) or 0.0)  # pick may already have made the new alternative the better one
    # make the other alternative the better one: its object next to the robot, the followed one's far away
    robot = st["state"]
    near, far = ("obj1", "obj2") if first == 1 else ("obj2", "obj1")
    api.ok("move", entity=near, x=robot["x"] - 1.0, y=robot["y"] - 1.0)
    api.ok("move", entity=far, x=1.0, y=1.0)
    for _ in range(60):
        api.ok("step", n=5)
        st = api.ok("state")
        if st["followed"] != first:
            break
    assert st["followed"] != first, st["run_scores"]

    def switched() -> bool:
        now = next((a for a in _alts(page) if a["followed"] == "true"), None)
        return now is not None and now["text"].startswith(f"alternative {st['followed'] + 1}: followed since t = ")
    wait_until(switched, WAIT, "the page showing the switch and when")
    now = next(a for a in _alts(page) if a["followed"] == "true")
    t_sw = float(re.search(r"since t = (\d+\.\d\d) s \(switched\)", now["text"]).group(1))
    assert t_before < t_sw <= st["t"] + 1e-9, (shown, now, st["t"])
    timeline = page.locator("[data-testid=retask-timeline]").inner_text()
    assert f"now following alternative {st['followed'] + 1}" in timeline
    api.ok("reset")


def test_late_only_once_the_deadline_passed_and_task_complete_when_nothing_is_pending(page, console, api):
    api.ok("reset")
    api.ok("move", entity="obj1", x=1.0, y=1.0)  # across the arena: 30 s is not enough
    api.ok("event", name="pick")
    api.ok("step", n=5)
    row = page.locator("[data-testid=retask-obligations] tr[data-retask-ob]").first
    node = page.locator(f"[data-testid=retask-phase-node][data-retask-ob='{_prop(api, 'F[0,30](d_obj < 1)')['name']}']")
    wait_until(lambda: row.inner_text().startswith("AT RISK"), WAIT, "AT RISK before the deadline")
    wait_until(lambda: node.get_attribute("data-state") == "AT RISK", WAIT, "its phase node AT RISK")
    api.ok("step", n=600)  # t = 30.3 s: the deadline (t = 30 s) has passed
    wait_until(lambda: row.inner_text().startswith("LATE"), WAIT, "LATE after the deadline")
    wait_until(lambda: node.get_attribute("data-state") == "LATE", WAIT, "its phase node LATE")
    # the whole task on the lab as built: every reach obligation met -> "Task complete", no LATE anywhere
    api.ok("reset")
    api.ok("event", name="pick")
    for _ in range(300):
        api.ok("step", n=20)
        st = api.ok("state")
        if st["active"] and all(p["met_at"] is not None for p in st["active"] if p["kind"] in ("F", "U-reach")):
            break
    banner = page.locator("[data-testid=retask-banner]").first
    wait_until(lambda: banner.inner_text().startswith("Task complete"), WAIT, "the banner saying Task complete")
    states = page.locator("[data-testid=retask-phase-node]").evaluate_all("els => els.map(e => e.dataset.state)")
    assert "LATE" not in states and "AT RISK" not in states and "met" in states, states
    api.ok("reset")



def _result_text(page) -> str:
    """This browser's draft result (the markdown right under the editor's buttons)."""
    return page.locator("div:has(> [data-testid=retask-result-end])").evaluate(
        "e => { let p = e.parentElement; let out = ''; for (const c of p.children) { out += c.innerText + '\\n'; }"
        " return out; }"
    )


def _validate_at_the_bottom(page, text: str, button: str = "Validate", check: bool = False) -> None:
    """Type ``text`` and click ``button`` while it is the last thing in view (the result would be below it;
    ``check``: assert that it is)."""
    page.locator(SPEC_BOX).fill(text)
    b = page.get_by_role("button", name=button, exact=True)
    b.evaluate("e => e.scrollIntoView({block: 'end'})")
    box = b.bounding_box()
    assert not check or box["y"] + box["height"] > page.viewport_size["height"] - 60, box  # at the bottom edge
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)


def _visible_note(page, title: str):
    note = page.locator(".mantine-Notification-root", has_text=title).last
    note.wait_for(timeout=WAIT * 1000)
    return note


def test_validate_and_apply_results_show_where_the_operator_looks_in_plain_words(page, console, api):
    api.ok("reset")
    wait_until(lambda: page.locator(SPEC_BOX).input_value().startswith("#") or "G(pick" in
               page.locator(SPEC_BOX).input_value(), WAIT, "the editor filled")
    # a disjunction: Validate at the bottom of the view -> the result is scrolled into view and notified
    _validate_at_the_bottom(page, "| G(pick -> F[0,60](d_obj2 < 1))", check=True)
    res = page.get_by_text(re.compile("Valid — nothing changed yet")).first  # the result, not the notification
    res.wait_for(timeout=WAIT * 1000)
    wait_until(lambda: _in_view(page, res), WAIT, "the result scrolled into view")
    note = _visible_note(page, "Validate: valid — nothing changed yet (disjunction)")
    assert "allows strictly more behaviours: it accepts everything the running one did" in note.inner_text()
    text = _result_text(page)
    assert "adds by disjunction (|): G(pick -> F[0,60](d_obj2 < 1))" in text, text  # '|', not U+2223
    assert "\u2223" not in text and "cycle{" not in text, text
    assert "Spot: the new task allows strictly more behaviours" in text, text
    assert re.search(r"\n\s*Estimated cost: [\d.]+ ms \(", text), text  # its own line, not run on
    # Apply: "applied" once, the cost line, and a notification
    _validate_at_the_bottom(page, "| G(pick -> F[0,60](d_obj2 < 1))", button="Apply")
    _visible_note(page, "Apply: applied (disjunction)")
    wait_until(lambda: "Applied: disjunction modification" in _result_text(page), WAIT, "the Apply result")
    text = _result_text(page)
    assert "applied: applied" not in text.lower() and "applied: disjunction" in text, text
    assert re.search(r"\n\s*Cost: [\d.]+ ms \(", text), text
    # a spec that drops the running one: the error names what the operator can do (no 'replace')
    api.ok("reset")
    _validate_at_the_bottom(page, "F[0,30](d_obj < 1)")
    note = _visible_note(page, "Validate: refused")
    wait_until(lambda: "Error" in _result_text(page), WAIT, "the located error")
    for shown in (note.inner_text(), _result_text(page)):
        assert "replace" not in shown and "'& …'" in shown, shown
    api.ok("reset")


def _label_boxes(console) -> dict[str, tuple[float, float, float]]:
    """(x, y, z) of each entity's label in the world (its handle's position plus the label's own offset)."""
    out = {}
    for name, v in console.scene.entities.items():
        x, y, _ = v["ctrl"].position
        out[name] = (float(x), float(y), float(v["label"].position[2]))
    return out


def test_entity_labels_never_overlap_after_a_move_and_the_robot_label_shows_only_what_is_pending(
        page, console, api):
    """viser draws labels in WebGL (no DOM to measure): the check is on what the scene sends the page."""
    from console.scene import LABEL_CLEARANCE_M, LABEL_STACK_M

    api.ok("reset")
    o1 = api.ok("state")["entities"]["obj1"]
    api.ok("move", entity="obj2", x=o1["x"] + 0.3, y=o1["y"])  # right beside obj1
    api.ok("move", entity="dep2", x=o1["x"], y=o1["y"] + 0.4)  # and a third one

    def apart() -> bool:
        boxes = _label_boxes(console)
        near = [(a, b) for a in boxes for b in boxes if a < b
                and math.hypot(boxes[a][0] - boxes[b][0], boxes[a][1] - boxes[b][1]) < LABEL_CLEARANCE_M]
        return bool(near) and all(abs(boxes[a][2] - boxes[b][2]) >= LABEL_STACK_M - 1e-9 for a, b in near)
    wait_until(apart, WAIT, "neighbouring labels stacked apart")
    api.ok("reset")  # back where they were: the levels follow
    wait_until(lambda: _label_boxes(console)["obj2"][2] == console.scene.entities["obj2"]["label_z0"], WAIT,
               "obj2's label back at its own height")
    # the label beside the robot: the pending obligations' gauges only, none once met
    api.ok("event", name="pick")
    for _ in range(200):
        api.ok("step", n=10)
        align = _prop(api, "F[0,15](theta_obj < 0.1)")
        if align["armed_at"] is not None:
            break
    wait_until(lambda: "theta_obj < 0.1" in console.scene.gauge.text, WAIT, "the armed alignment on the label")
    for _ in range(200):
        api.ok("step", n=10)
        if _prop(api, "F[0,15](theta_obj < 0.1)")["met_at"] is not None:
            break
    pending = [p for p in api.ok("state")["active"] if p["met_at"] is None and not p["violated"]]
    wait_until(lambda: "theta_obj < 0.1" not in console.scene.gauge.text, WAIT, "the met alignment gone")
    lines = console.scene.gauge.text.split("\n")[1:]
    assert lines and all(any(ln.split("   ")[0] in p["text"] for p in pending) for ln in lines), (lines, pending)
    api.ok("reset")


def _legend(page) -> dict[tuple[int, int, int], str]:
    """The page's scene legend: each swatch's colour as the browser computed it -> the text after it."""
    rows = page.locator("[data-testid=retask-legend] span").evaluate_all(
        "els => els.map(e => [getComputedStyle(e).backgroundColor, e.nextSibling ? e.nextSibling.textContent : ''])"
    )
    return {tuple(int(v) for v in re.findall(r"\d+", bg)[:3]): text for bg, text in rows}


def _drawn(handle) -> tuple[int, ...]:
    return tuple(int(c) for c in np.asarray(handle.colors).reshape(-1, 3)[0])


def test_the_scene_legend_names_each_ring_and_colour_as_drawn(page, console, api):
    """The legend beside the obligations says what each colour the scene draws means: the goal ring (h = 0),
    the barrier ring (the safe set) in its obligation's state, at risk, the selected obligation."""
    reach, _ = _two_rings(console, api)
    legend = page.locator("[data-testid=retask-legend]")
    legend.scroll_into_view_if_needed()
    assert legend.is_visible()
    shown = _legend(page)
    assert "at risk" in shown[RED] and "safe set" in shown[GREEN] and "tight" in shown[AMBER], shown
    ring = console.scene.props[f"{reach}_0"]
    assert shown[_drawn(ring["zero"])].startswith("goal ring"), (shown, _drawn(ring["zero"]))
    # the barrier ring's colour is the one the legend gives for the row's state
    row = _row(page, reach).inner_text()
    want = next(w for tag, w in (("AT RISK", "at risk"), ("tight", "tight"), ("ok", "on time")) if row.startswith(tag))
    assert want in shown[_drawn(ring["safe"])], (row, shown, _drawn(ring["safe"]))
    _row(page, reach).click()
    wait_until(lambda: _ring_colour(console, reach) == HIGHLIGHT, WAIT, "the selected ring magenta")
    assert shown[HIGHLIGHT].startswith("selected"), shown
    console.gui.select(None)
    api.ok("reset")


def test_the_browser_console_stayed_clean(page, api):
    """Runs last: nothing this module did (hovering, clicking rows, rings and entities, Validate, Apply, a
    disjunction's switch, the whole task) left an error or a "Tried to update non-existent component"."""
    bad = [t for kind, t in page.console_lines if kind == "error" or "non-existent" in t]
    assert not bad, bad[:5]
