"""The scene's level sets: which predicates are rings (through the lets, parsed), their radii from the
published step's barriers, and what the Session publishes for it (``Session.task``)."""

from __future__ import annotations

import time

import pytest
from conftest import LAB

from console.scene import AMBER, GREEN, GREY, RED, analyse_formula, slack_colour
from sim2d.scenario import load_scenario
from sim2d.session import Session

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
    app.op_step(3)
    snap = app.loop.snapshot()
    (bar,) = [b for b in snap["barriers"] if b["pred"] == "d_obj < 0.4"]
    deadline = time.monotonic() + 60
    while not app.scene.props and time.monotonic() < deadline:  # the render thread draws it
        app.scene.update(snap)
    ring = app.scene.props[f"{bar['prop']}_0"]
    assert ring["zero"].scale[0] == pytest.approx(0.4)
    assert ring["safe"].scale[0] == pytest.approx(max(0.01, 0.4 - bar["gamma"]))
    obj = snap["entities"]["obj1"]
    assert tuple(ring["safe"].position[:2]) == pytest.approx((obj["x"], obj["y"]))
