"""One copy of the level-set rings (sim2d/task/rings.py): the console's page and the Foxglove log of the same
run draw the same rings (which predicates, where, how big, what colour), and every ring colour keeps its
contrast against the floor."""

from __future__ import annotations

import math

import pytest
from conftest import LAB
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from console.loop import time_slack
from console.scene import analyse_formula, slack_colour
from core import ast as A
from core.printer import format_formula
from sim2d.robot.scenario import load_scenario
from sim2d.task import rings
from sim2d.task.mcap_log import McapLog
from sim2d.task.session import Session

SPEC = (
    "let near = dist(1.5, 2) ;\n"
    "let far_cone = dist(cone1) ;\n"
    "F[0,40](d_obj < 0.4) & G[0,100](far_cone > 0.3) & F[0,50](near < 0.5 & d < 0.6) & G[0,60](dist(-1, 2) > 1)"
)


def _last_scene(path) -> dict:
    """The last /scene message of a log, decoded from the schema in the file: {entity id: entity}."""
    factory = DecoderFactory()
    last = None
    with open(path, "rb") as f:
        for sch, ch, msg in make_reader(f).iter_messages(topics=["/scene"]):
            last = factory.decoder_for(ch.message_encoding, sch)(msg.data)
    assert last is not None, "no /scene message in the log"
    return {e.id: e for e in last.entities}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A Session on SPEC logging to MCAP, stepped until a scene is written; the page's and the log's rings."""
    path = tmp_path_factory.mktemp("rings") / "run.mcap"
    s = Session(load_scenario(LAB), SPEC, log=McapLog(str(path)))
    r = None
    for _ in range(3):  # the scene is written every 0.1 s of sim time, after a step
        r = s.step()
    s.log.close()
    return s, r, _last_scene(path)


def _page_rings(s, r) -> dict:
    """{(prop, centre xy, r): (safe radius, colour)} the way console/scene/rings.py draws this step: circles from
    the published task's formulas, gamma from the step's barrier of that predicate, colour by time slack."""
    ents = s.world.entities_
    out = {}
    for p in r.active:
        formula = dict(s.task.props)[p.name]
        circles, _ = analyse_formula(formula, s.task.lets)
        for c in circles:
            kind, *where = c["center"]
            xy = (where[0], where[1]) if kind == "point" else (ents[where[0]].x, ents[where[0]].y)
            gamma = next((b.gamma for b in r.barriers if b.prop == p.name and format_formula(b.pred) == c["pred"]),
                         None)
            colour = slack_colour(time_slack(p), p.robustness)
            out[(p.name, _round(xy), round(c["r"], 6))] = (round(c["circle"].safe_radius(gamma), 6), colour)
    return out


def _round(xy) -> tuple:
    return tuple(round(float(v), 6) for v in xy)


def _log_rings(scene: dict) -> dict:
    """The same map read from the log's ring entities: goal/keep-out disc (centre, r) and barrier line."""
    out = {}
    for eid, e in scene.items():
        if not eid.startswith("ring/"):
            continue
        prop = eid.split("/")[1]
        (disc,) = e.cylinders
        (line,) = e.lines
        cx, cy = disc.pose.position.x, disc.pose.position.y
        safe = math.hypot(line.points[0].x - cx, line.points[0].y - cy)
        c = line.color
        colour = tuple(round(v * 255) for v in (c.r, c.g, c.b))
        out[(prop, _round((cx, cy)), round(disc.size.x / 2, 6))] = (round(safe, 6), colour)
    return out


def test_the_page_and_the_foxglove_log_draw_the_same_rings(run):
    s, r, scene = run
    page, logged = _page_rings(s, r), _log_rings(scene)
    assert page == logged
    # the four planar predicates, a negative literal's point included
    assert sorted(k[1] for k in page) == sorted([(-1.0, 2.0), (1.5, 2.0),
                                                 _round((s.world.entities_["obj1"].x, s.world.entities_["obj1"].y)),
                                                 _round((s.world.entities_["cone1"].x, s.world.entities_["cone1"].y))])


def test_lets_are_followed_to_the_same_depth_for_both():
    lets = {"l0": A.Call("dist", (A.Name("obj1"),))}
    for k in range(1, rings.MAX_LET_DEPTH):
        lets[f"l{k}"] = A.Name(f"l{k - 1}")
    deepest = A.Pred(A.Name(f"l{rings.MAX_LET_DEPTH - 1}"), "<", A.Num(0.5))
    assert rings.planar_circle(deepest, lets) == rings.Circle(("entity", "obj1"), 0.5, -1)
    circles, gauges = analyse_formula(deepest, lets)
    assert [c["circle"] for c in circles] == [rings.Circle(("entity", "obj1"), 0.5, -1)] and gauges == []
    lets["too_deep"] = A.Name(f"l{rings.MAX_LET_DEPTH - 1}")
    assert rings.planar_circle(A.Pred(A.Name("too_deep"), "<", A.Num(0.5)), lets) is None


def test_the_safe_ring_follows_gamma_inward_for_a_reach_and_outward_for_a_keep_out():
    reach, keep_out = rings.Circle(("point", 0.0, 0.0), 1.0, -1), rings.Circle(("point", 0.0, 0.0), 1.0, 1)
    assert reach.safe_radius(0.25) == 0.75 and keep_out.safe_radius(0.25) == 1.25
    assert reach.safe_radius(None) == keep_out.safe_radius(float("nan")) == 1.0
    lo, hi = rings.SAFE_RADIUS_RANGE
    assert reach.safe_radius(5.0) == lo and keep_out.safe_radius(1e9) == hi


def test_every_ring_colour_keeps_its_contrast_against_the_floor():
    for colour in (rings.GREEN, rings.AMBER, rings.RED, rings.GREY):
        assert rings.contrast_ratio(colour, rings.FLOOR) >= rings.RING_CONTRAST_MIN, colour
