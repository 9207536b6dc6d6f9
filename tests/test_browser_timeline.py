"""One timeline and Open log in a real headless browser (issue 14 §2, §3): the marks are drawn on the slack
plot's time axis with a legend naming their kinds, a modification picked in this browser shows its diff
and reverts through Validate / Apply, and Open log in a live console opens a replay page that never
commands the robot.

One live console (no token, paused, its run log in a runs folder of its own) and one page for the module,
as in test_browser_controls.py. Every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import re
import shutil

import pytest
from _browser import RAF_THROTTLE, open_pages, wait_ready
from _viser_probe import wait_until
from conftest import LAB, ApiClient
from test_browser_controls import _screenshot_on_failure, acks, last_seq, wait_ack  # noqa: F401 (autouse fixture)

from console.timeline import KIND_COLOURS, MARK_KINDS, lane
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog
from sim2d.task.session import Session

pytestmark = pytest.mark.browser

WAIT = 90.0  # generous: a loaded 2-core machine


@pytest.fixture(scope="module")
def console(make_console_module, tmp_path_factory):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make browser)")
    runs = tmp_path_factory.mktemp("timeline") / "runs"
    runs.mkdir()
    session = Session(load_scenario(LAB), log=McapLog(runs / "live.mcap"))
    return make_console_module(LAB, session=session, paused=True, urdf=False)


@pytest.fixture(scope="module")
def page(console):
    with open_pages(console.url, name="timeline-setup") as (pg,):
        pg.context.add_init_script(RAF_THROTTLE)  # the replay page this one opens is throttled too
        yield pg


# The timeline plot as the page's uPlot holds and draws it (viser's per-chart test point).
_MARK_AT = """([kind, t]) => {
  const c = Object.values((window.__viserTestpoints || {}).uplots || {}).map(v => v.chart)
    .find(c => c.series.some(s => s.label === kind));
  if (!c) return null;
  const i = c.series.findIndex(s => s.label === kind);
  const k = c.data[0].findIndex(x => Math.abs(x - t) < 1e-6);
  if (k < 0 || !Number.isFinite(c.data[i][k])) return {labels: c.series.map(s => s.label), y: null};
  const y = c.data[i][k];
  const px = Math.round(c.valToPos(t, 'x', true)), py = Math.round(c.valToPos(y, 'marks', true));
  const d = c.ctx.getImageData(px, py, 1, 1).data;
  return {labels: c.series.map(s => s.label), y: y, rgb: [d[0], d[1], d[2]],
          x_range: [c.scales.x.min, c.scales.x.max]};
}"""


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    return tuple(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5))


def _wait_drawn(page, kind: str, t: float) -> dict:
    """Wait until the page's plot draws a ``kind`` mark at ``t`` in the kind's colour; what _MARK_AT saw."""
    want = _rgb(KIND_COLOURS[kind])
    got: dict = {}

    def drawn() -> bool:
        got.clear()
        got.update(page.evaluate(_MARK_AT, [kind, t]) or {})
        rgb = got.get("rgb")
        return rgb is not None and all(abs(a - b) <= 12 for a, b in zip(rgb, want))

    wait_until(drawn, WAIT, f"the {kind} mark drawn at t = {t:.2f} s in its colour")
    return got


def _timing(spec: str) -> str:
    return re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", "F[0,45](d_obj < 1)", spec, count=1)


def test_marks_are_drawn_on_the_plots_time_axis_with_a_legend(page, console, api):
    api.ok("reset")
    far = api.ok("state")["entities"]["dep1"]  # obj1 far from the robot: the reach deadline at risk (a warning)
    api.ok("move", entity="obj1", x=far["x"] - 1.0, y=far["y"] + 5.0)
    api.ok("event", name="pick")
    api.ok("step", n=10)
    assert [w for w in api.ok("state")["warnings"] if w["kind"] == "deadline"]
    wait_until(lambda: any(m.kind == "warning" for m in console.timeline.marks()), WAIT, "the warning's mark")
    api.ok("modify", spec=_timing(api.ok("state")["spec"]))
    api.ok("step", n=10)
    t_stop = api.ok("run_stop")["t"]
    api.ok("resume")
    api.ok("pause")
    api.ok("step", n=10)
    t_mod = api.ok("state")["history"][-1]["t"]
    legend = page.locator(".u-legend").first
    wait_until(lambda: all(k in legend.inner_text() for k in MARK_KINDS), WAIT, "the legend naming every mark kind")
    for kind, t in (("event", 0.0), ("modification", t_mod), ("run-stop", t_stop)):
        got = _wait_drawn(page, kind, t)
        assert got["y"] == lane(kind), got  # in its own lane, on the plot's x axis at its time
        assert got["x_range"][0] <= t <= got["x_range"][1], got
    # the warning raised and the phase reached (the reach obligation armed), each in the page's plot at its
    # own time in its lane (both at pick's t here, in neighbouring lanes whose points overlap: no pixel check)
    for kind in ("warning", "phase"):
        t = next(m.t for m in console.timeline.marks() if m.kind == kind)
        wait_until(lambda k=kind, t=t: (page.evaluate(_MARK_AT, [k, t]) or {}).get("y") == lane(k), WAIT,
                   f"the {kind} mark at t = {t:.2f} s in the page's plot")
    # the list under the plot names who made each mark
    text = page.locator("[data-testid=retask-timeline]").inner_text()
    assert "modification timing (API)" in text and "event pick (API)" in text, text
    bad = [t for kind, t in page.console_lines if kind == "error" or "non-existent" in t]
    assert not bad, bad[:5]


def test_a_modification_shows_its_diff_and_reverts_through_validate_and_apply(page, console, api):
    api.ok("reset")
    spec0 = api.ok("state")["spec"]
    api.ok("event", name="pick")
    api.ok("step", n=4)
    api.ok("modify", spec=_timing(spec0))
    api.ok("step", n=4)
    label = f"#1 t = {api.ok('state')['history'][-1]['t']:.2f} s: timing (API)"
    box = page.locator("div.mantine-Flex-root:has(label:text-is('Modification')) input").first
    wait_until(lambda: label in console.gui._mod_opts, WAIT, f"{label} among the pickers' options")
    box.click()
    page.get_by_role("option", name=label, exact=True).click()
    # findMods' π change, and the spec line before and after
    page.get_by_text(re.compile(r"changes timing: .*F\[0,\s*30\].*→.*F\[0,\s*45\]")).wait_for(timeout=WAIT * 1000)
    page.get_by_text("+ G(pick -> F[0,45](d_obj < 1))").wait_for(timeout=WAIT * 1000)
    before = last_seq(page)
    page.get_by_role("button", name="Validate revert").click()
    checked = wait_ack(page, "Validate revert #1", before, timeout=WAIT)
    assert "valid (timing); nothing changed yet" in checked["text"], checked
    page.get_by_text("Valid — nothing changed yet.").first.wait_for(timeout=WAIT * 1000)
    assert len(api.ok("state")["history"]) == 1  # the dry run changed nothing
    before = last_seq(page)
    page.get_by_role("button", name="Revert this modification").click()
    done = wait_ack(page, "Revert #1", before, timeout=WAIT)
    assert "applied (timing)" in done["text"], done
    st = api.ok("state")
    assert st["spec"] == spec0 and len(st["history"]) == 2
    cid = next(iter(console.server.get_clients()))
    assert st["history"][-1]["author"] == f"browser {cid}"
    wait_until(lambda: f"timing (browser {cid})" in page.locator("[data-testid=retask-timeline]").inner_text(), WAIT,
               "the revert on the timeline, made by this browser")
    page.get_by_text("Applied").first.wait_for(timeout=WAIT * 1000)  # the result where the click was
    assert all(a["status"] != "refused" for a in acks(page) if a["seq"] > before)


def test_open_log_in_a_live_console_opens_a_replay_page_that_never_commands_the_robot(page, console, api):
    own = console.session.log.current
    api.ok("step", n=2)  # a log a replay opens has /state records (alone, -k, no earlier test stepped)
    before = api.ok("state")
    assert console.gui.log_pick.value == own  # the console's own log offered first
    page.get_by_text("Replay a log", exact=True).click()  # a folder closed by default
    seq = last_seq(page)
    page.get_by_role("button", name="Open replay").click(timeout=WAIT * 1000)
    # a replay console is a process of its own now: imports, the lab's URDF and Spot before its page is up
    opened = wait_ack(page, "Open replay", seq, timeout=3 * WAIT)
    assert f"replay of {own} at http://" in opened["text"], opened
    link = page.locator("[data-testid=retask-replay-link] a")
    link.wait_for(timeout=WAIT * 1000)
    with page.context.expect_page(timeout=WAIT * 1000) as new:
        link.click()
    rp = new.value
    try:
        assert rp.url.rstrip("/").endswith(f":{console.replay_app.port}"), rp.url
        wait_ready(rp)
        rp.locator("[data-testid=retask-replay]").wait_for(timeout=WAIT * 1000)
        assert "nothing is sent to a robot" in rp.locator("[data-testid=retask-replay]").inner_text()
        for name in ("pick", "Apply", "Validate"):
            assert rp.get_by_role("button", name=name, exact=True).first.is_disabled(), name
        for name in ("Step 1", "Reset…", "RUN-STOP  (Esc)"):  # a replay has no robot: not offered (issue 21 §4)
            assert rp.get_by_role("button", name=name, exact=True).count() == 0, name
        rp.get_by_role("button", name="Play", exact=True).click()
        rc = ApiClient(console.replay_app.api_url)  # the replay is a process of its own (issue 19 §3)
        try:
            wait_until(lambda: (st := rc.ok("state"))["replay"]["playing"] or st["t"] > 0, WAIT, "the replay playing")
        finally:
            rc.close()
    finally:
        rp.close()
    seq = last_seq(page)
    page.get_by_role("button", name="Close replay").click(timeout=WAIT * 1000)
    assert "closed" in wait_ack(page, "Close replay", seq, timeout=WAIT)["text"]
    assert console.replay_app is None
    page.get_by_text("A replay opens beside this console").wait_for(timeout=WAIT * 1000)
    after = api.ok("state")
    assert (after["t"], after["spec"], after["console"]["mode"]) == (before["t"], before["spec"], "paused")
    assert console.session.steps == before["steps"]  # the live robot was not stepped by the replay
