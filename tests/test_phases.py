"""The phase view (console/phases.py) on the real lab Session: one lane per trigger, nodes in spec order,
states from the telemetry (waiting, armed and ok, met), a disjunction's followed alternative marked."""

from __future__ import annotations

from conftest import LAB

from console.gui import obligation_tag
from console.phases import build_lanes, lanes_html
from console.startup import make_session
from core.parse import parse


def _lanes(s):
    tel = s.telemetry()
    tree = parse(tel["spec"], s.scenario.vocabulary).formula
    return build_lanes(tree, tel["props"], tel["t"], obligation_tag), tel


def test_lanes_follow_the_spec_and_the_run():
    s = make_session(str(LAB))
    lanes, _ = _lanes(s)
    assert len(lanes) == 5 and lanes[0].when == "pick" and lanes[0].nodes[0].text == "F[0,30](d_obj < 1)"
    assert all(n.state == "waiting" for lane in lanes for n in lane.nodes)
    assert not any(lane.armed for lane in lanes)
    s.event("pick")
    s.step(3)
    lanes, _ = _lanes(s)
    first = lanes[0].nodes[0]
    assert lanes[0].armed and first.state in ("ok", "tight", "AT RISK") and first.deadline is not None
    assert first.names and not lanes[2].armed
    for _ in range(400):  # drive until the robot is at obj1: the first phase is met
        s.step(10)
        lanes, _ = _lanes(s)
        if lanes[0].nodes[0].state == "met":
            break
    assert lanes[0].nodes[0].state == "met", lanes[0]
    assert lanes[1].armed  # the next phase (align) is armed by the first being reached
    page = lanes_html(lanes, highlight=first.names[-1])
    assert page.count("data-testid='retask-lane'") == 5 and "3px solid" in page


def test_a_disjunction_marks_the_followed_alternative():
    s = make_session(str(LAB))
    s.modify("| G(pick -> F[0,60](d_obj2 < 1))")
    lanes, tel = _lanes(s)
    assert {lane.alt for lane in lanes} == {0, 1}
    assert lanes[-1].alt == 1 and lanes[-1].nodes[0].text == "F[0,60](d_obj2 < 1)"
    s.event("pick")
    s.step(3)
    lanes, tel = _lanes(s)
    scores = dict(enumerate(tel["run_scores"]))
    assert len(scores) == 2 and all(isinstance(v, float) for v in scores.values()), tel["run_scores"]
    page = lanes_html(lanes, followed=tel["followed"], robustness=scores)
    assert page.count("data-testid='retask-alt'") == 2
    assert page.count("data-followed='true'") == 1
    assert f"robustness {scores[tel['followed']]:.2f}" in page
    assert "followed (no switch so far)" in page and "since t =" not in page
    page = lanes_html(lanes, followed=tel["followed"], robustness=scores, switched_at=2.5)
    assert "followed since t = 2.50 s (switched)" in page
    # each armed node names its proposition for the page script that links it to its ring (_link_html)
    named = [n for lane in lanes for n in lane.nodes if n.names]
    assert named and all(f"data-retask-ob='{n.names[-1]}'" in page for n in named)


def test_a_lane_lists_nested_obligations_in_reading_order():
    """Nested triggers are flattened into their lane, in reading order (``core.ast.skeleton``'s walk)."""
    s = make_session(str(LAB))
    text = ("G(pick -> (F[0,5](d_obj < 1) & G((d > 0.5) -> (G[0,3](d < 1) & ((z > 0.1) U[0,6] (d_obj < 0.5))))"
            " & F[0,9](z > 0.3)))")
    tree = parse(text, s.scenario.vocabulary).formula
    (lane,) = build_lanes(tree, [], 0.0, obligation_tag)
    assert lane.when == "pick"
    assert [n.text for n in lane.nodes] == ["F[0,5](d_obj < 1)", "G[0,3](d < 1)", "(z > 0.1) U[0,6] (d_obj < 0.5)",
                                            "F[0,9](z > 0.3)"]
