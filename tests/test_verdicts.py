"""The verdict after modifications (issue 13.1): sim2d.task.monitor judges a run by its spec's versions, from the
log records alone, and agrees with the executor's ``satisfied_so_far``."""

from __future__ import annotations

import random
import re
from pathlib import Path

import pytest

from core.errors import SpecError
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog, read_log
from sim2d.task.monitor import check_file, check_records
from sim2d.task.runner import _Records, run
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
SCRIPTS = ROOT / "static" / "scripts"


@pytest.fixture(scope="module")
def lab():
    return load_scenario(LAB)


def _script(tmp_path, body: str) -> str:
    p = tmp_path / "s.toml"
    p.write_text(body, encoding="utf-8")
    return str(p)


def _obl(sm: dict, needle: str) -> list[dict]:
    return [o for o in sm["obligations"] if needle in o["prop"]]


def test_addition_is_anchored_at_its_modification_time(tmp_path):
    # the robot starts at (11, 7); by t = 10 it has left; the executor arms the G at 10 s, window [10, 110]
    sm = run(LAB, script=_script(tmp_path, """until = 20.0
[[action]]
t = 1.0
event = "pick"
[[action]]
t = 10.0
modify = "& G[0,100](dist(11, 7) > 1)"
"""))
    (g,) = _obl(sm, "dist(11, 7)")
    assert g["armed_at"] == 10.0 and g["window"] == [10.0, 110.0] and g["status"] == "pending"
    assert sm["monitor_satisfied_so_far"] and sm["executor"]["satisfied_so_far"]


def test_added_trigger_is_not_armed_by_an_earlier_event(tmp_path):
    sm = run(LAB, script=_script(tmp_path, """until = 20.0
[[action]]
t = 1.0
event = "pick"
[[action]]
t = 5.0
modify = "& G(pick -> F[0,10](d_obj2 < 1))"
[[action]]
t = 14.0
event = "pick"
"""))
    # armed by the pick at 14 only (the robot cannot reach object 2 by 11 s: the earlier pick would fail it)
    assert [o["armed_at"] for o in _obl(sm, "d_obj2")] == [14.0]
    assert sm["monitor_satisfied_so_far"] and sm["executor"]["satisfied_so_far"]


def _lab_session(lab, spec: str):
    rec = _Records()
    return Session(lab, spec, log=rec), rec


def _run_to(s: Session, t: float) -> None:
    while s.t < t - 1e-9:
        s.step()


def test_no_longer_relevant_change_is_not_judged_retroactively(lab):
    s, rec = _lab_session(lab, "F[0,40](d_obj < 1)")
    _run_to(s, 25.0)
    assert s.last.props[0].met_at is not None  # the robot reached object 1 (about 20 s)
    res = s.modify("F[0,40](d_dep2 < 1)")
    (fb,) = [f for f in res.feedback if f.kind == "no-longer-relevant"]
    _run_to(s, 26.0)
    mid = check_records(rec.messages)
    assert mid.satisfied and mid.obligations[0].status == "met"  # decided before the change: stays met
    s.modify(fb.suggestion)  # the console's own suggestion: add it by conjunction
    _run_to(s, 55.0)
    r = check_records(rec.messages)
    assert [(round(o.armed_at, 6), o.status) for o in r.obligations] == [(0.0, "met"), (26.0, "met")], r
    assert r.satisfied and s.last.satisfied_so_far
    assert r.obligations[1].met_at > 40.0  # judged from t = 0, F[0,40] would have failed


def test_predicate_change_applies_to_undecided_obligation_from_its_time(lab):
    s, rec = _lab_session(lab, "F[0,60](d_obj < 1) & G[0,60](dist(cone1) > 0.2)")
    _run_to(s, 3.0)
    s.modify("F[0,60](d_dep2 < 1) & G[0,60](dist(cone1) > 0.2)")  # before object 1 is reached
    _run_to(s, 52.0)
    r = check_records(rec.messages)
    f = r.obligations[0]
    assert f.armed_at == 0.0 and f.prop == "F[0,60](d_dep2 < 1)" and f.status == "met"
    # the robot went to depot 2, never near object 1
    assert r.satisfied_so_far == s.last.satisfied_so_far is True


def test_bound_change_after_deadline_is_a_violation_at_the_change(lab):
    s, rec = _lab_session(lab, "F[0,60](d_dep2 < 1)")
    _run_to(s, 8.0)
    s.modify("F[0,5](d_dep2 < 1)")  # the new deadline is already past
    _run_to(s, 9.0)
    (o,) = check_records(rec.messages).obligations
    assert o.status == "violated" and o.violated_at == pytest.approx(8.0)
    assert not s.last.satisfied_so_far


def test_verdict_from_the_mcap_file_alone(tmp_path):
    log = tmp_path / "run.mcap"
    sm = run(LAB, script=_script(tmp_path, """until = 15.0
[[action]]
t = 1.0
event = "pick"
[[action]]
t = 8.0
modify = "& G[0,100](dist(11, 7) > 1)"
"""), log_path=str(log))
    r = check_file(str(log))
    assert r.satisfied_so_far and [o.to_dict() for o in r.obligations] == sm["obligations"]
    msgs = read_log(log)
    (runrec,) = msgs["/run"]
    assert runrec["spec"].startswith("# scenario") and runrec["vocabulary"]["events"] == ["pick"]


def test_state_sample_is_one_instant(lab, tmp_path):
    """A held object sits at the gripper tip in the same /state sample (it used to be one step ahead)."""
    p = tmp_path / "run.mcap"
    with McapLog(p) as log:
        s = Session(lab, log=log)
        s.event("pick")
        _run_to(s, 45.0)
    held = [m for m in read_log(p)["/state"] if m["held"] == "obj1"]
    assert len(held) > 20
    for m in held[1:]:  # the first sample with the object attached shows it where it lay, under the tip
        ex, ey, ez = m["entities"]["obj1"]
        tip = m["tip"]
        assert (ex, ey, ez) == pytest.approx((tip["x"], tip["y"], tip["z"]), abs=1e-9)


def test_warning_t_is_the_same_in_summary_and_log(tmp_path):
    log = tmp_path / "run.mcap"
    sm = run(ROOT / "static" / "scenarios" / "lab_far.toml", script=SCRIPTS / "demo1.toml", until=4.0,
             log_path=str(log))
    logged = {(w["kind"], w["prop"]): (w["t"], w["raised_at"]) for w in read_log(log)["/warning"]}
    assert sm["warnings"]
    for w in sm["warnings"]:
        assert logged[(w["kind"], w["prop"])] == (w["t"], w["raised_at"])


# ---------------------------------------------------------------- agreement with the executor


def _random_mod(rng: random.Random, spec: str) -> str:
    """One random online modification of the running spec (conjunction, disjunction, bound or predicate)."""
    kind = rng.choice(["and-G", "and-F", "and-trig", "or-trig", "or-F", "bound", "bound", "pred"])
    x, y = round(rng.uniform(1, 11), 1), round(rng.uniform(1, 7), 1)
    T = rng.choice([5, 10, 20, 40, 80])
    if kind == "and-G":
        return f"& G[0,{T}](dist({x}, {y}) > {rng.choice([0.5, 1, 2])})"
    if kind == "and-F":
        return f"& F[0,{T}](dist({x}, {y}) < 1.5)"
    if kind == "and-trig":
        return f"& G(pick -> F[0,{T}](d_obj2 < 1))"
    if kind == "or-trig":
        return f"| G(pick -> F[0,{T}](dist({x}, {y}) < 1))"
    if kind == "or-F":
        return f"| F[0,{T}](dist({x}, {y}) < 1)"
    bounds = list(re.finditer(r"\[(\d+(?:\.\d+)?),(\d+(?:\.\d+)?)\]", spec))
    if kind == "bound" and bounds:
        m = rng.choice(bounds)
        lo = float(m.group(1))
        return spec[: m.start()] + f"[{m.group(1)},{lo + rng.choice([3, 8, 15, 30, 60]):g}]" + spec[m.end():]
    consts = list(re.finditer(r"([<>]) (\d+(?:\.\d+)?)\)", spec))
    if consts:
        m = rng.choice(consts)
        return spec[: m.start(2)] + f"{float(m.group(2)) * rng.choice([0.5, 2.0]):g}" + spec[m.end(2):]
    return f"& F[0,{T}](dist({x}, {y}) < 1.5)"


@pytest.mark.parametrize("seed", range(8))
def test_random_modifications_monitor_agrees_with_executor(lab, seed):
    rng = random.Random(seed)
    s, rec = _lab_session(lab, None)
    times = sorted(round(rng.uniform(2, 30), 2) for _ in range(3))
    picks = sorted(round(rng.uniform(0.5, 35), 2) for _ in range(1 + seed % 2))  # a second pick re-arms
    checks = []
    for t_end in (10.0, 20.0, 30.0, 40.0):
        while s.t < t_end - 1e-9:
            if picks and s.t >= picks[0]:
                s.event("pick")
                picks.pop(0)
            if times and s.t >= times[0]:
                times.pop(0)
                try:
                    s.modify(_random_mod(rng, s.executor.spec_text))
                except SpecError:
                    pass  # e.g. a window emptied by a bound change: refused, nothing changes
            s.step()
        mon = check_records(rec.messages)
        checks.append((s.t, mon.satisfied_so_far, s.last.satisfied_so_far))
    hist = [(m["t"], m["text"][:60]) for m in s.modifications]
    assert all(m == e for _, m, e in checks), (checks, hist, [o.to_dict() for o in mon.obligations])



def test_change_inside_a_new_alternative_is_applied(lab):
    """Found by the agreement test: props added by | took the running spec's places, so a later bound change
    of the new alternative was answered "no longer relevant" (and not applied) while still pending."""
    s, rec = _lab_session(lab, None)  # Ψ_collect: its 2nd conjunct's place (1, 0) is the new F's place
    s.event("pick")
    _run_to(s, 2.0)
    s.modify("| G(pick -> F[0,40](dist(9, 1.5) < 1))")
    _run_to(s, 3.0)
    res = s.modify(s.executor.spec_text.replace("F[0,40]", "F[0,8]"))
    assert res.kinds == ("timing",) and [f.kind for f in res.feedback] == ["applied"]
    _run_to(s, 12.0)
    (p,) = [p for p in s.last.props if "dist(9, 1.5)" in p.text]
    assert p.window == pytest.approx((0.0, 8.0)) and p.violated
    r = check_records(rec.messages)
    assert r.satisfied_so_far == s.last.satisfied_so_far is True  # branch 0 is still alive


# ---------------------------------------------------------------- after a disjunction: hysteresis, the world's outcome

OBJ2 = """
G(pick -> F[0,30](d_obj2 < 1))
& G(d_obj2 < 1 -> F[0,15](theta_obj2 < 0.1))
& G((d_obj2 < 1 & theta_obj2 < 0.1) -> (F[0,10](abs(z - obj2.z) < 0.05 & abs(d - d_obj2) < 0.05) & F[10,15](beta < 1)))
& G(beta < 1 -> ((beta < 1) U[0,25](d_dep < 1 & d < 0.2 & abs(z - dep1.z) < 0.1)))
& G(d_dep < 1 -> (F[0,20](theta_dep < 0.1 & abs(d - d_dep) < 0.05) & F[20,25](beta > 3)))
"""


def test_cheaper_alternative_while_aligned_does_not_turn_the_robot_away(tmp_path):
    # aligned with object 2 at 20.45 s; the alternative (reach and align with object 1) is cheaper
    sm = run(LAB, script=_script(tmp_path, f'''until = 33.0
spec = """{OBJ2}"""
[[action]]
t = 1.0
event = "pick"
[[action]]
t = 20.45
modify = "| G(pick -> F[0,30](d_obj < 1)) & G(d_obj < 1 -> F[0,15](theta_obj < 0.1))"
'''))
    assert sm["modifications"][0]["kinds"] == ["disjunction"]
    assert [f["followed"] for f in sm["followed"]] == [0]  # the progressing branch is kept
    assert [e["text"] for e in sm["world_events"]] == ["grasp obj2"]
    assert sm["outcome"]["held"] == "obj2" and "holding obj2" in sm["outcome"]["text"]
    assert not [w for w in sm["warnings"] if w["kind"] == "grasp-empty"]


def test_grasp_on_nothing_is_a_warning_next_to_the_verdict(tmp_path):
    sm = run(LAB, script=_script(tmp_path, 'until = 4.0\nspec = "F[0,5](beta < 1)"\n'))
    assert sm["satisfied"]  # the STL task is met ...
    (w,) = [w for w in sm["warnings"] if w["kind"] == "grasp-empty"]  # ... but nothing was grasped
    assert "closed on nothing" in w["text"] and "nearest: obj" in w["text"] and 0 < w["t"] <= 4.0
    assert sm["outcome"] == {"held": None, "placed_on": {}, "text": "nothing grasped or placed"}
    assert any(e["text"].startswith("grasp-empty") for e in sm["world_events"])


def test_choose_props_hysteresis():
    from core.pick import SWITCH_MARGIN, RunChoice, choose_props

    def c(i, score, viable=True):
        return RunChoice(i, (), score, 1, viable)

    near = [c(0, 1.0), c(1, 1.0 + 0.5 * SWITCH_MARGIN)]
    assert choose_props(near).run == 1  # no history: the most robust
    assert choose_props(near, current=0).run == 0  # better, but not by the margin
    far = [c(0, 1.0), c(1, 1.0 + 2 * SWITCH_MARGIN)]
    assert choose_props(far, current=0).run == 1
    assert choose_props(far, current=0, progressing=True).run == 1  # robustness decides (issue 18.4)
    assert choose_props([c(0, 1.0), c(1, 1e9)], current=0, progressing=True).run == 0  # nothing at stake
    late = [c(0, -2.0), c(1, -2.0 + 2 * SWITCH_MARGIN)]
    assert choose_props(late, current=0, progressing=True).run == 1  # ... unless it is behind its deadline
    assert choose_props([c(0, 5.0, viable=False), c(1, 0.0)], current=0, progressing=True).run == 1
    assert choose_props([c(0, -1e9), c(1, -5.0)], current=0, progressing=True).run == 1  # its deadline is lost


def test_bound_change_does_not_reopen_a_held_g(lab):
    """G[0,10] held through its window is decided; extending it to G[0,40] at t = 15 applies to nothing (the
    executor used to re-open it and find a violation the monitor, rightly, does not)."""
    s, rec = _lab_session(lab, "F[0,60](d_obj < 1) & G[0,10](dist(11, 7) < 4)")
    _run_to(s, 15.0)
    s.modify("F[0,60](d_obj < 1) & G[0,40](dist(11, 7) < 4)")
    _run_to(s, 30.0)  # the robot is more than 4 m from (11, 7) by then
    g = check_records(rec.messages).obligations[1]
    assert (g.status, g.met_at, g.window) == ("met", 10.0, (0.0, 10.0))
    assert s.last.satisfied_so_far and not [p for p in s.last.props if p.violated]


def test_console_shows_grasp_empty_and_the_world_next_to_the_task(lab):
    from console.gui import _verdict

    s = Session(lab, "F[0,5](beta < 1)")
    _run_to(s, 3.0)
    tel = s.telemetry()
    assert [w["kind"] for w in tel["warnings"]] == ["grasp-empty"]
    assert _verdict(tel) == " · task: so far satisfied · world: nothing grasped or placed"
    _run_to(s, 3.0 + 10.5)  # a world warning is shown for 10 s; the run summary and the log keep it
    assert s.telemetry()["warnings"] == []


def test_a_trigger_firing_again_keeps_what_the_earlier_instance_left_open():
    """Issue 18 §2: G(e -> Psi) requires Psi at every edge of e; the edge at 4 gives nothing of the instance
    armed at 1 up (main judged that instance "superseded" and the run satisfied)."""
    import numpy as np

    from core.parse import parse
    from core.vocabulary import Vocabulary
    from sim2d.task.monitor import Trace, check

    voc = Vocabulary(state=("x", "y"), events=("e",))
    n = 12
    xs = np.array([0, 0, 0, 0, 0, 0, 0, 0, 5, 5, 5, 5], float)
    ev = np.zeros(n, bool)
    ev[[1, 4]] = True
    tr = Trace(np.arange(n) * 1.0, np.stack([xs, np.zeros(n)], 1), ("x", "y"), {}, {"e": ev})
    r = check(parse("G(e -> F[0,5](x > 1) & F[0,2](x < 1))", voc), voc, tr)
    # instance 1: F[0,5](x > 1) is due at 6 and x > 1 only from 8 (missed); F[0,2](x < 1) met at 1.
    # instance 2 (armed at 4): met at 8 and at 4
    assert [(o.armed_at, o.status) for o in r.obligations] == [
        (1.0, "violated"), (1.0, "met"), (4.0, "met"), (4.0, "met")]
    assert r.obligations[0].window == (1.0, 6.0) and r.obligations[2].met_at == 8.0
    assert not r.satisfied and not r.satisfied_so_far


# ---------------------------------------------------------------- events are the scenario's vocabulary


def test_unknown_event_is_a_located_error_with_a_suggestion(lab):
    s = Session(lab)
    with pytest.raises(SpecError) as e:
        s.modify("& G(pik -> F[0,10](d_obj < 1))", dry_run=True)  # Validate
    err = e.value
    assert "unknown event 'pik'; did you mean 'pick'?" in err.message and (err.line, err.column) == (1, 5)
    assert err.source_line.endswith("G(pik -> F[0,10](d_obj < 1))")
    assert "pik" not in s.executor.spec_text
    assert s.modify("& G(pick -> F[0,10](d_obj < 1))", dry_run=True).ok


def test_events_closed_per_vocabulary():
    from core.parse import parse
    from core.vocabulary import POINT_ROBOT, Vocabulary

    assert parse("G(alarm -> F[0,7](dist(3, 4) < 1))", POINT_ROBOT)  # no declared list: any event name
    with pytest.raises(SpecError, match="unknown event 'alarm'; none is declared"):
        parse("G(alarm -> F[0,7](x < 1))", Vocabulary(state=("x", "y"), events=()))
    with pytest.raises(SpecError, match="unknown event 'zz'; events: go, pick"):
        parse("G(zz -> F[0,7](x < 1))", Vocabulary(state=("x", "y"), events=("pick", "go")))
    v = Vocabulary(state=("x", "y"), events=("pick",))
    assert Vocabulary.from_dict(v.to_dict()) == v and Vocabulary.from_dict(POINT_ROBOT.to_dict()) == POINT_ROBOT


def test_trigger_predicates_are_debounced_as_the_executor_does():
    """A robot stopped on a trigger's boundary (h wobbling in (-band, 0]) arms it once, not every other step."""
    import numpy as np

    from core.parse import parse
    from core.vocabulary import Vocabulary
    from sim2d.task.monitor import Trace, check

    voc = Vocabulary(state=("x", "y"), events=())
    xs = np.array([0.0, 1.0] + [0.99, 1.0] * 5 + [0.5, 1.0], float)  # band of x > 1: 0.125
    n = len(xs)
    tr = Trace(np.arange(n) * 1.0, np.stack([xs, np.zeros(n)], 1), ("x", "y"), {}, {})
    r = check(parse("G(x > 1 -> F[0,1](y > 5))", voc), voc, tr)
    # armed at 1 (violated at 3), re-armed only after x fell below 1 - 0.125 (at 12) and rose (at 13)
    assert [(o.armed_at, o.status) for o in r.obligations] == [(1.0, "violated"), (13.0, "pending")]
