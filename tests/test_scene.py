"""The scene's level sets: which predicates are rings (through the lets, parsed), their radii from the
published step's barriers, and what the Session publishes for it (``Session.task``)."""

from __future__ import annotations

import threading

import pytest
from conftest import LAB, wait_until

from console.scene import AMBER, GREEN, GREY, RED, analyse_formula, slack_colour
from core.printer import format_formula
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

SPEC = (
    "let near = dist(1.5, 2) ;\n"
    "let far_cone = dist(cone1) ;\n"
    "F[0,40](d_obj < 0.4) & G[0,100](far_cone > 0.3) & F[0,50](near < 0.5 & d < 0.6) & F[0,60](dist(-1, 2) > 1)"
)


@pytest.fixture(scope="module")
def session():
    return Session(load_scenario(LAB), SPEC)


def _geometry(task):
    return {name: analyse_formula(f, task.lets) for name, f in task.props}


def test_planar_predicates_become_rings_through_vocabulary_and_spec_lets(session):
    geoms = list(_geometry(session.task).values())
    circles = sorted(((c["center"], c["r"], c["inside"]) for cs, _ in geoms for c in cs), key=repr)
    assert circles == sorted([
        (("entity", "obj1"), 0.4, True),  # d_obj: the lab's vocabulary let dist(obj1)
        (("entity", "cone1"), 0.3, False),  # far_cone: the spec's own let, a keep-out ring
        (("point", 1.5, 2.0), 0.5, True),
        (("point", -1.0, 2.0), 1.0, False),  # a negative literal is a point too
    ], key=repr)


def test_a_joint_predicate_is_a_gauge_naming_the_joint(session):
    gauges = [g for _, gs in _geometry(session.task).values() for g in gs]
    assert gauges == [{"vars": ["d"], "pred": "d < 0.6"}]


def test_the_published_task_changes_whole_with_a_modification(session):
    before = session.task
    session.modify("& F[0,90](dist(dep2) < 0.7)")
    after = session.task
    assert after is not before and len(after.props) == len(before.props) + 1
    assert after.spec_text == session.executor.spec_text and "dist(dep2) < 0.7" in after.spec_text
    new = [analyse_formula(f, after.lets) for n, f in after.props if n not in dict(before.props)]
    assert [c["center"] for cs, _ in new for c in cs] == [("entity", "dep2")]
    session.reset()
    assert session.task.spec_text == before.spec_text


def test_slack_colour_by_slack_then_by_robustness():
    assert slack_colour(-0.1, None) == RED
    assert slack_colour(2.0, None) == AMBER  # under SLACK_TIGHT_S
    assert slack_colour(10.0, -5.0) == GREEN  # slack decides when known
    assert slack_colour(None, -0.01) == RED
    assert slack_colour(None, 0.0) == GREEN
    assert slack_colour(float("nan"), None) == GREY
    assert len({RED, AMBER, GREEN, GREY}) == 4


def test_the_safe_ring_is_the_goal_radius_less_the_published_gamma(make_console):
    app = make_console(LAB, spec_text="F[0,40](d_obj < 0.4)")
    app.op_step(3)  # paused: this snapshot is the one the render thread draws from now on
    snap = app.loop.snapshot()
    (bar,) = [b for b in snap["barriers"] if b["pred"] == "d_obj < 0.4"]
    obj = snap["entities"]["obj1"]
    safe_r = max(0.01, 0.4 - bar["gamma"])
    key = f"{bar['prop']}_0"

    def drawn():  # the render thread's frame for this snapshot (a ring is added, then placed)
        ring = app.scene.props.get(key)
        if ring and ring["safe"].scale[0] == pytest.approx(safe_r) and ring["zero"].scale[0] == pytest.approx(0.4):
            return ring
        return None

    ring = wait_until(drawn, "the render thread to draw the ring at the published gamma")
    assert ring["zero"].scale[0] == pytest.approx(0.4)
    assert ring["safe"].scale[0] == pytest.approx(safe_r)
    assert tuple(ring["safe"].position[:2]) == pytest.approx((obj["x"], obj["y"]))


def test_scene_updates_from_several_threads_add_each_ring_once(make_console, monkeypatch):
    """SceneView.update holds the scene's lock: a thread that updates the scene beside the render thread
    waits instead of adding the same ring again (viser replaces the node of that name, and a write or a
    click callback on the handle it replaced raises RuntimeError: the render thread's frame failed).
    Each ring's creation here lingers up to 1 s to let a concurrent drawer in; none gets in."""
    app = make_console(LAB, spec_text="F[0,40](d_obj < 0.4)")
    scene = app.scene
    real_add = scene.server.scene.add_mesh_simple
    inside: list[str] = []
    guard = threading.Lock()
    overlap = threading.Event()

    def lingering_add(name, *args, **kw):
        with guard:
            inside.append(name)
            if len(inside) > 1:
                overlap.set()
        try:
            overlap.wait(1.0)
            return real_add(name, *args, **kw)
        finally:
            with guard:
                inside.remove(name)

    monkeypatch.setattr(scene.server.scene, "add_mesh_simple", lingering_add)
    app.op_modify("& F[0,90](dist(dep2) < 0.7)")  # a new ring: the render thread starts to draw it
    app.op_step(1)
    snap = app.loop.snapshot()
    errors: list[Exception] = []

    def draw() -> None:
        try:
            scene.update(snap)
        except Exception as e:  # the test reports whatever a drawer hit
            errors.append(e)

    threads = [threading.Thread(target=draw) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(90)
    assert not errors, errors
    assert not overlap.is_set(), "two threads were adding scene nodes at once"
    (name,) = [n for n, f in app.session.task.props if "dep2" in format_formula(f)]
    ring = wait_until(lambda: app.scene.props.get(f"{name}_0"), "the new ring")
    assert ring["safe"].visible and ring["hit"].visible
