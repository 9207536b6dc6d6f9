"""sim2d.Session: the single owner of world + executor. Events, modifications, moves, reset, telemetry."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from core.errors import RetaskError, SpecError
from core.runtime import Executor
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
PICK = "G(pick -> F[0,30](d_obj < 1))"


@pytest.fixture(scope="module")
def lab():
    return load_scenario(LAB)


def test_starts_from_the_scenario(lab):
    s = Session(lab)
    assert s.t == 0.0
    assert s.world.state().tolist() == pytest.approx([11.0, 7.0, -2.35619449, 0.1, 0.8, 6.0])
    assert "pick" in s.executor.spec_text
    r = s.step()
    assert r.t == 0.0 and s.t == pytest.approx(0.05)
    s.step(10)
    assert s.t == pytest.approx(0.55) and s.steps == 11


def test_bad_construction(lab):
    with pytest.raises(SpecError):
        Session(lab, "G(pick -> F[0,30](d_nope < 1))")
    with pytest.raises(RetaskError, match="dt"):
        Session(lab, dt=0.0)
    with pytest.raises(RetaskError):
        Session(lab).step(0)


def test_pulse_is_true_for_exactly_one_step(lab):
    s = Session(lab, PICK, record=True)
    s.step(3)
    s.event("pick")
    assert s.telemetry()["events"]["pending"] == ["pick"]
    s.step(5)
    tr = s.trace()
    assert tr.events["pick"].tolist() == [False] * 3 + [True] + [False] * 4
    p = [p for p in s.last.props if "d_obj" in p.text][0]
    assert p.armed_at == pytest.approx(0.15)


def test_latch_stays_until_cleared(lab):
    s = Session(lab, PICK, record=True)
    s.event("pick", True)
    s.step(3)
    s.event("pick", False)
    s.step(2)
    assert s.trace().events["pick"].tolist() == [True, True, True, False, False]
    assert s.telemetry()["events"]["latched"] == []


def test_bad_events_change_nothing(lab):
    s = Session(lab, PICK)
    for name, val in (("nope", None), ("pick me", None), ("pick", 1), (3, None)):
        with pytest.raises(RetaskError):
            s.event(name, val)
    tel = s.telemetry()
    assert tel["events"]["latched"] == [] and tel["events"]["pending"] == []


def test_validate_prepares_once_for_the_dry_run_and_the_look_ahead(lab, monkeypatch):
    """Validate (a dry run) parses, matches and translates the edit once: the language verdict and the
    feasibility look-ahead on a clone use the same prepared modification."""
    s = Session(lab, PICK)
    s.event("pick")
    s.step(4)
    calls = []
    real = Executor.prepare
    monkeypatch.setattr(Executor, "prepare", lambda self, *a, **k: calls.append(a) or real(self, *a, **k))
    dry = s.modify("G(pick -> F[0,30](d_obj < 0.8))", dry_run=True)
    assert dry.dry_run and dry.kinds == ("predicate",) and len(calls) == 1
    assert {f.kind for f in dry.feedback} & {"feasible", "infeasible", "feasibility"}
    assert s.modifications == [] and "F[0,30]" in s.executor.spec_text


def test_modify_and_bad_modify(lab):
    s = Session(lab, PICK)
    s.event("pick")
    s.step(4)
    before = s.executor.spec_text
    with pytest.raises(SpecError) as e:
        s.modify("G(pick -> F[0,45](d_obj < ))")
    assert e.value.line == 1 and e.value.column is not None
    assert s.executor.spec_text == before and s.modifications == []
    dry = s.modify("G(pick -> F[0,45](d_obj < 1))", dry_run=True)
    assert dry.dry_run and dry.kinds == ("timing",)
    assert s.executor.spec_text == before and s.modifications == []
    res = s.modify("G(pick -> F[0,45](d_obj < 1))")
    assert res.ok and res.kinds == ("timing",)
    assert "F[0,45]" in s.executor.spec_text
    p = [p for p in s.step().props if "d_obj" in p.text][0]
    assert p.armed_at == pytest.approx(0.0) and p.deadline == pytest.approx(45.0)  # keeps its arming time
    tel = s.telemetry()
    assert tel["last_modification"]["kinds"] == ["timing"]
    assert tel["history"][0]["text"] == "G(pick -> F[0,45](d_obj < 1))"
    assert tel["feedback"]


def test_modify_does_spot_work_outside_the_session_lock(lab):
    s = Session(lab, PICK)
    ex = s.executor
    orig = ex.prepare
    seen = {}

    def prepare(*a, **kw):
        # another thread must be able to take the session lock while we prepare
        th = threading.Thread(target=lambda: seen.setdefault("tel", s.telemetry()))
        th.start()
        th.join(timeout=5)
        seen["blocked"] = th.is_alive()
        return orig(*a, **kw)

    ex.prepare = prepare
    s.modify("& G[0,100](dist(cone1) > 0.3)")
    assert seen["blocked"] is False and "tel" in seen


def test_concurrent_callers(lab):
    s = Session(lab)
    errors = []

    def stepper():
        try:
            for _ in range(200):
                s.step()
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    def poker():
        try:
            for i in range(200):
                s.telemetry()
                if i == 50:
                    s.event("pick")
                if i % 40 == 0:
                    s.move("dep2", 11.0, 0.8 + i / 1000)
        except Exception as e:  # pragma: no cover
            errors.append(e)

    ths = [threading.Thread(target=stepper), threading.Thread(target=poker)]
    for th in ths:
        th.start()
    for th in ths:
        th.join()
    assert errors == []
    assert s.steps == 200


def test_move_and_bad_move(lab):
    s = Session(lab)
    s.move("dep2", 9.0, 1.0)
    assert s.telemetry()["entities"]["dep2"]["x"] == 9.0
    with pytest.raises(RetaskError):
        s.move("dep2", 50.0, 1.0)
    with pytest.raises(RetaskError):
        s.move("ghost", 1.0, 1.0)
    assert s.telemetry()["entities"]["dep2"]["x"] == 9.0
    assert [m["entity"] for m in s.moves] == ["dep2"]


def test_reset_restores_start_and_spec(lab):
    s = Session(lab, PICK)
    s.event("pick", True)
    s.move("dep2", 9.0, 1.0)
    s.modify("G(pick -> F[0,45](d_obj < 1))")
    s.step(40)
    s.reset()
    tel = s.telemetry()
    assert tel["t"] == 0.0 and tel["steps"] == 0
    assert tel["state"]["x"] == 11.0 and tel["entities"]["dep2"]["x"] == 1.5
    assert tel["spec"] == s.executor.spec_text and "F[0,30]" in tel["spec"]
    assert tel["events"]["latched"] == [] and tel["history"] == []


def test_runstop_stops_until_reset(lab):
    s = Session(lab)
    s.step()
    s.world.body.position = (float("nan"), 1.0)
    with pytest.raises(RetaskError) as e:
        s.step()
    assert e.value.kind == "runstop"
    assert s.telemetry()["stopped"]
    with pytest.raises(RetaskError) as e:
        s.step()
    assert e.value.kind == "runstop"
    s.reset()
    s.step()
    assert s.telemetry()["stopped"] is None


def test_telemetry_is_json_and_complete(lab):
    s = Session(lab)
    s.event("pick")
    s.step(20)
    tel = s.telemetry()
    json.dumps(tel, allow_nan=False)
    for k in (
        "t",
        "state",
        "tip",
        "u",
        "entities",
        "spec",
        "events",
        "active",
        "props",
        "warnings",
        "feedback",
        "history",
        "step_ms",
        "executor_ms",
        "held",
        "placed_on",
        "automata",
        "followed",
        "stopped",
    ):
        assert k in tel, k
    assert set(tel["state"]) == {"x", "y", "theta", "d", "z", "beta"}
    assert tel["active"] and tel["active"][0]["deadline"] == pytest.approx(30.0)
    assert tel["events"]["declared"] == ["pick"]
    x = tel["state"]
    assert tel["tip"]["x"] == pytest.approx(x["x"] - x["d"] * math.sin(x["theta"]))


def test_telemetry_reads_the_automata_without_the_executors_whole_snapshot(lab, monkeypatch):
    """Issue 20 §5: telemetry (20 Hz, under the session lock) kept two keys of ``Executor.snapshot()``,
    which also converts every proposition, warning and history entry; it reads those two alone now."""
    s = Session(lab)
    s.event("pick")
    s.step(20)
    whole = s.executor.snapshot()
    calls = []
    real = Executor.snapshot
    monkeypatch.setattr(Executor, "snapshot", lambda self: calls.append(self) or real(self))
    tel = s.telemetry()
    assert calls == []
    assert tel["automata"] == whole["automata"] and tel["automata"][0]["components"]
    assert tel["run_scores"] == whole["run_scores"]


def test_step_stats_count_every_step_and_the_executor_is_part_of_it(lab):
    """The statistics the runner reports (how fast a step is: bench/, not here)."""
    s = Session(lab)
    s.event("pick")
    s.step(600)  # through reach and align
    stats = s.step_stats()
    st, ex = stats["step"], stats["executor"]
    assert st["n"] == ex["n"] == 600
    assert 0 < st["median"] <= st["p99"] <= st["max"]
    assert 0 < ex["median"] <= st["median"]  # the executor's share of each step is inside the step


def test_trace_matches_the_world(lab):
    s = Session(lab, record=True)
    s.step(5)
    tr = s.trace()
    assert tr.t.tolist() == pytest.approx([0.0, 0.05, 0.1, 0.15, 0.2])
    assert np.all(tr.entities["obj1"]["x"] == 6.0)
    assert tr.x.shape == (5, 6)
    with pytest.raises(RetaskError):
        Session(lab).trace()


def test_session_logs_are_bounded():
    from sim2d.task.session import BoundedList

    b = BoundedList(100)
    for i in range(1000):
        b.append(i)
    assert 100 <= len(b) <= 125 and b[-1] == 999 and b[0] >= 875
    assert b[-10:] == list(range(990, 1000))  # slicing still works for telemetry


def test_telemetry_carries_the_barriers_of_the_last_step():
    from sim2d.robot.scenario import load_scenario
    from sim2d.task.session import Session

    s = Session(load_scenario("static/scenarios/lab.toml"))
    s.step()
    assert s.telemetry()["barriers"] == []  # nothing armed yet
    s.event("pick")
    s.step(3)
    bars = s.telemetry()["barriers"]
    assert bars and all(b["pred"] == "d_obj < 1" for b in bars)
    assert bars[0]["gamma"] <= bars[0]["h"] + 1e-6
