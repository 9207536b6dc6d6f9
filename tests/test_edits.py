"""Edits that fit real time (issue 21 §3) over the API: "hold the robot while I edit" (the pause path, ended by
Apply or by release_hold, never releasing a run-stop, never waiting behind other work), the "too late"
estimate, and the selective revert (a bound undone with later additions kept, an addition released, an
alternative refused in plain words)."""

from __future__ import annotations

import json
import re
import threading

from conftest import LAB, wait_until

from console.edits import EditTiming, late_edits
from sim2d.robot.scenario import load_scenario

TOKEN = "edits-token"
AVOID = "G[0,100](dist(cone1) > 0.3 & dist(cone2) > 0.3)"
HOLD_S = 60.0


def _timing(spec: str, hi: int = 45) -> str:
    return re.sub(r"F\[0,\s*30\]\(d_obj < 1\)", f"F[0,{hi}](d_obj < 1)", spec, count=1)


def _running(app, api) -> None:
    api.ok("resume")
    wait_until(lambda: api.ok("state")["console"]["mode"] == "running", "the loop running")


def test_hold_pauses_now_and_the_applied_edit_resumes_the_robot(make_console, api_client):
    app = make_console(LAB, TOKEN, viser=False)
    api = api_client(app, token=TOKEN)
    spec0 = api.ok("state")["spec"]
    api.ok("event", name="pick")
    _running(app, api)
    assert api_client(app).call("hold")["error"]["kind"] == "unauthorized"  # the operator's right
    r = api.ok("hold")
    assert r["mode"] == "paused" and r["hold"]["who"] == "API" and r["hold"]["resumes"] is True
    st = api.ok("state")
    assert st["hold"]["t"] == r["hold"]["t"] and st["console"]["mode"] == "paused"
    # a Validate while held changes nothing and keeps the hold
    api.ok("modify", spec=_timing(spec0), dry_run=True)
    assert api.ok("state")["hold"] is not None and app.loop.mode == "paused"
    done = api.ok("modify", spec=_timing(spec0))
    assert done["hold"] == {"held": True, "resumed": True}
    st = api.ok("state")
    assert st["hold"] is None and st["console"]["mode"] == "running" and "F[0,45](d_obj < 1)" in st["spec"]


def test_cancel_resumes_a_held_robot_but_never_releases_a_run_stop(make_console, api_client):
    app = make_console(LAB, TOKEN, viser=False)
    api = api_client(app, token=TOKEN)
    _running(app, api)
    api.ok("hold")
    r = api.ok("release_hold")
    assert r["held"] is True and r["resumed"] is True and r["mode"] == "running"
    assert api.ok("release_hold")["held"] is False  # nothing to cancel: nothing happens
    # held, then run-stopped: cancelling the edit leaves the stop engaged
    api.ok("hold")
    api.ok("run_stop", reason="test: person in the lab")
    r = api.ok("release_hold")
    assert r["held"] is True and r["resumed"] is False and r["mode"] == "run-stopped"
    # Resume (releasing the stop) ends the hold too: the banner does not show a hold of a running robot
    api.ok("hold")
    api.ok("resume")
    assert api.ok("state")["hold"] is None
    # a robot the operator had paused stays paused after the edit
    api.ok("pause")
    assert api.ok("hold")["hold"]["resumes"] is False
    api.ok("modify", spec="& " + AVOID)
    assert api.ok("state")["console"]["mode"] == "paused"


def test_hold_is_answered_while_slow_modifications_are_queued(make_console, api_client):
    """The pause path never waits behind other work: 8 Validates that cannot finish hold the API's pool."""
    app = make_console(LAB, TOKEN, viser=False, paused=False)
    real, release, entered = app.op_modify, threading.Event(), []

    def slow_modify(spec, dry_run=False, give_way=()):
        entered.append(spec)
        release.wait(HOLD_S)
        return real(spec, dry_run, give_way)

    app.op_modify = slow_modify
    editors = [api_client(app, token=TOKEN) for _ in range(8)]
    for i, e in enumerate(editors):
        e.send_raw(json.dumps({"id": i, "op": "modify", "spec": "& " + AVOID, "dry_run": True, "token": TOKEN}))
    holder = api_client(app, token=TOKEN)
    holder.timeout = 20.0
    try:
        wait_until(lambda: len(entered) >= 4, "the worker pool to be busy")
        r = holder.ok("hold")
        assert r["mode"] == "paused" and not release.is_set()
        assert app.loop.mode == "paused" and app.edits.hold is not None
    finally:
        release.set()
    for e in editors:
        assert e.reply()["ok"] is True


def test_a_verdict_that_would_come_too_late_is_named_with_the_obligation_it_changes():
    vocab = load_scenario(LAB).vocabulary
    spec = (
        "G(pick -> F[0,30](d_obj < 1))\n& G(d_obj < 1 -> F[0,15](theta_obj < 0.1))"
    )
    pick = {"name": "p0", "kind": "F", "text": "F[0,30](d_obj < 1)", "armed_at": 0.0, "deadline": 30.0,
            "met_at": None, "violated": False}
    snap = {"t": 27.0, "console": {"mode": "running"}, "props": [pick]}
    edit = spec.replace("F[0,30]", "F[0,40]")
    late = late_edits(snap, spec, edit, vocab, validate_s=0.5, margin_s=5.0)
    assert [(x.text, x.deadline) for x in late] == [("F[0,30](d_obj < 1)", 30.0)]
    assert "due at t = 30.0 s (in 3.0 s)" in late[0].words()
    # not when there is time, nor for another conjunct, an addition, a paused robot or a met obligation
    assert late_edits({**snap, "t": 10.0}, spec, edit, vocab, 0.5, 5.0) == []
    assert late_edits(snap, spec, spec.replace("F[0,15]", "F[0,20]"), vocab, 0.5, 5.0) == []
    assert late_edits(snap, spec, "& F[0,90](d_dep < 1)", vocab, 0.5, 5.0) == []
    assert late_edits({**snap, "console": {"mode": "paused"}}, spec, edit, vocab, 0.5, 5.0) == []
    assert late_edits({**snap, "props": [{**pick, "met_at": 12.0}]}, spec, edit, vocab, 0.5, 5.0) == []
    # a slow Validate here makes an earlier edit too late
    assert late_edits({**snap, "t": 10.0}, spec, edit, vocab, validate_s=16.0, margin_s=5.0)


def test_the_validate_estimate_is_the_slowest_recent_verdict():
    e = EditTiming()
    before = e.validate_s()
    e.record_validate(250.0)
    e.record_validate(1800.0)
    assert before > 0 and e.validate_s() == 1.8


def test_a_bound_change_is_reverted_selectively_keeping_a_later_conjunction(make_console, api_client):
    """The common case of issue 21: #1 a bound, #2 a conjunction; reverting #1 was refused ("has 5 operands
    where the running spec has 6")."""
    app = make_console(LAB, TOKEN, viser=False)
    api = api_client(app, token=TOKEN)
    spec0 = api.ok("state")["spec"]
    api.ok("event", name="pick")
    api.ok("step", n=4)
    api.ok("modify", spec=_timing(spec0))
    api.ok("step", n=4)
    api.ok("modify", spec="& " + AVOID)
    dry = api.ok("revert", index=1, dry_run=True)
    assert dry["kinds"] == ["timing"] and dry["revert"]["how"] == "selective"
    assert "F[0,45](d_obj < 1)" in dry["revert"]["words"] and "F[0,30](d_obj < 1)" in dry["revert"]["words"]
    assert "- G(pick -> F[0,45](d_obj < 1))" in dry["revert"]["diff"]
    assert "+ G(pick -> F[0,30](d_obj < 1))" in dry["revert"]["diff"]
    assert len(api.ok("state")["history"]) == 2  # a dry run
    done = api.ok("revert", index=1)
    assert done["kinds"] == ["timing"] and done["reverted"] == 1
    spec = api.ok("state")["spec"]
    assert "F[0,30](d_obj < 1)" in spec and "F[0,45]" not in spec and AVOID in spec  # the addition kept


def test_an_added_conjunct_is_released_and_an_alternative_is_refused_in_plain_words(make_console, api_client):
    app = make_console(LAB, TOKEN, viser=False)
    api = api_client(app, token=TOKEN)
    api.ok("event", name="pick")
    api.ok("step", n=4)
    api.ok("modify", spec="& " + AVOID)  # #1, a bounded invariant: its window closes now
    api.ok("modify", spec="& G(pick -> F[0,70](d_dep < 1))")  # #2, a trigger: it becomes optional
    api.ok("step", n=40)
    rel = api.ok("revert", index=1)
    assert rel["kinds"] == ["timing"] and rel["revert"]["how"] == "release"
    assert "ends now" in rel["revert"]["words"]
    closed = re.search(r"G\[0,([0-9.]+)\]\(dist\(cone1\) > 0\.3", api.ok("state")["spec"])
    assert closed and float(closed.group(1)) < 100.0
    alt = api.ok("revert", index=2, dry_run=True)
    assert alt["kinds"] == ["disjunction"] and alt["revert"]["how"] == "release"
    assert "becomes an alternative" in alt["revert"]["words"]
    api.ok("modify", spec="| " + open(LAB.parent.parent / "specs" / "collect_dep2.stl").read())  # #4
    n = api.ok("state")["history"][-1]["n"]
    err = api.call("revert", index=n)["error"]
    assert err["kind"] == "revert" and "alternative (|)" in err["message"], err
