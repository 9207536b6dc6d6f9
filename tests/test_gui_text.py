"""What the panel says (issue 14 §1, §5): LATE only for a passed deadline, AT RISK for a predicted miss,
"Task complete" when nothing is pending, the result texts fixed, t to the control step's resolution."""

from __future__ import annotations

import pytest
from _lab import LAB

from console.gui import _pending, format_error, format_modify, obligation_tag, t_format
from console.wire import REPLACE_HINT, console_error, error_dict
from core.errors import SpecError
from core.findmods import find_mods
from core.parse import parse


def _p(**kw) -> dict:
    base = {"text": "F[0,30](d_obj < 1)", "kind": "F", "deadline": 30.0, "slack": 10.0, "robustness": -0.5,
            "met_at": None, "violated": False}
    return base | kw


def test_late_only_after_the_deadline_at_risk_before_it():
    assert obligation_tag(_p(slack=-2.0), t=20.0) == ("AT RISK", "orange")  # predicted miss, deadline ahead
    assert obligation_tag(_p(slack=-2.0), t=31.0) == ("LATE", "red")  # the deadline has passed
    assert obligation_tag(_p(slack=2.0), t=20.0) == ("tight", "yellow")
    assert obligation_tag(_p(slack=12.0), t=20.0) == ("ok", "green")
    assert obligation_tag(_p(met_at=12.0, slack=None), t=20.0) == ("met", "green")
    assert obligation_tag(_p(violated=True, slack=None), t=31.0) == ("LATE", "red")
    assert obligation_tag(_p(kind="G", violated=True, slack=None, deadline=None), t=5.0) == ("VIOLATED", "red")
    assert obligation_tag(_p(kind="G", slack=None, deadline=None, robustness=0.3), t=5.0) == ("holds", "green")


def test_nothing_pending_once_every_reach_obligation_is_met():
    met = [_p(met_at=3.0, slack=None), _p(text="G(d_cone > 0.5)", kind="G", slack=None, deadline=None)]
    assert _pending(met) == []
    assert _pending([*met, _p()]) == [_p()]


def test_result_texts():
    res = {
        "kinds": ["disjunction"],
        "t": 3.25,
        "mods": {"additions": [{"op": "|", "spec": "G(a | b)"}], "changes": []},
        "feedback": [{"kind": "applied", "text": "disjunction"}],
        "ms": {"parse": 1.0, "translate": 2.0, "total": 3.0},
    }
    md = format_modify(res, dry_run=True)
    assert "`G(a | b)`" in md and "\u2223" not in md  # the operator's own '|', not a look-alike
    assert "\n\nEstimated cost: **3.0 ms**" in md  # its own paragraph, not run on into the last list item
    applied = format_modify(res, dry_run=False)
    assert "**applied:** disjunction" in applied and "applied: applied" not in applied


def test_a_mismatch_error_does_not_point_at_a_replace_the_console_does_not_offer():
    """The core's hint names its replace_spec; the console's operators get what they can do instead."""
    v = LAB
    old = parse("G(pick -> F[0,30](d_obj < 1))", v)
    other = parse("F[0,30](d_obj < 1)", v)
    with pytest.raises(SpecError) as ei:
        find_mods(old.formula, other.formula)
    assert REPLACE_HINT in ei.value.message  # the core's own callers do have replace_spec
    e = console_error(ei.value)
    assert "replace" not in e.message and "'& …'" in e.message, e.message
    assert (e.line, e.column, e.kind) == (ei.value.line, ei.value.column, ei.value.kind)
    assert "replace" not in format_error(error_dict(e))


@pytest.mark.parametrize(("dt", "shown"), [(0.05, "1.25"), (0.001, "1.250"), (0.1, "1.2"), (None, "1.25")])
def test_t_to_the_control_steps_resolution(dt, shown):
    assert t_format(dt).format(1.25) == shown


def test_a_verdict_does_not_repeat_its_kind_and_an_infeasible_toast_says_infeasible():
    """Issue 21 §6: the page read "feasible: feasible: …", and the toast of an infeasible verdict was titled
    "Validate: valid — nothing changed yet"."""
    from console.gui import format_modify, result_note

    bad = {"kinds": ["timing"], "t": 1.0, "feedback": [
        {"kind": "infeasible", "text": "infeasible: F[0,2](d_obj < 1): the deadline t = 2.0 s is already past"}]}
    md = format_modify(bad, dry_run=True)
    assert "**infeasible:** F[0,2](d_obj &lt; 1): the deadline" in md and "infeasible: infeasible" not in md
    title, body, colour = result_note(bad, "Validate", dry_run=True)
    assert title == "Validate: valid but predicted infeasible — nothing changed yet (timing)"
    assert body.startswith("F[0,2](d_obj < 1)") and colour == "orange"
    good = {"kinds": ["timing"], "t": 1.0, "feedback": [{"kind": "feasible", "text": "feasible: the prediction "
                                                                                  "meets every obligation"}]}
    assert "**feasible:** the prediction meets" in format_modify(good, dry_run=True)
    assert result_note(good, "Validate", dry_run=True)[0] == "Validate: valid — nothing changed yet (timing)"
