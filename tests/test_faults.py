"""Faults: a simulator fault is a RUN-STOP with its reason, logged once; a QP solver error holds the robot
and the session goes on; a predicate the robot cannot change gives a warning, not an exception.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.errors import RetaskError
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog, read_log
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB_TOML = ROOT / "static" / "scenarios" / "lab.toml"
LAB_SC = load_scenario(LAB_TOML)


def _nan_entity(s):
    s.world.entities_["obj1"].x = math.nan


def _nan_arm(s):
    s.world.d = math.nan


def _inf_heading(s):
    s.world.body.angle = math.inf


def _nan_gripper(s):
    s.world.beta = math.nan


def _left_arena(s):
    s.world.body.position = (40.0, 3.0)


@pytest.mark.parametrize("fault,reason", [
    (_nan_entity, "NaN"), (_nan_arm, "NaN"), (_inf_heading, "NaN"), (_nan_gripper, "NaN"),
    (_left_arena, "left the arena"),
])
def test_simulator_fault_is_a_runstop_with_its_reason(tmp_path, fault, reason):
    log_path = tmp_path / "fault.mcap"
    log = McapLog(log_path)
    s = Session(LAB_SC, log=log)
    s.event("pick")
    s.step(10)
    fault(s)
    with pytest.raises(RetaskError) as e:
        s.step()
    assert e.value.kind == "runstop" and reason in e.value.message, e.value.message
    tel = s.telemetry()
    assert tel["stopped"] and reason in tel["stopped"]
    json.dumps(tel, allow_nan=False)  # the non-finite state does not poison the telemetry
    with pytest.raises(RetaskError) as e2:
        s.step()  # it stays stopped, with the reason, until reset
    assert e2.value.kind == "runstop" and reason in e2.value.message
    log.close()
    stops = [w for w in read_log(log_path)["/warning"] if w["kind"] == "runstop"]
    assert len(stops) == 1 and reason in stops[0]["text"]  # logged once, not silently
    s.reset()
    s.step(3)
    assert s.stopped is None


def test_qp_solver_error_holds_the_robot_and_the_session_goes_on(tmp_path, monkeypatch):
    import core.control as control

    log_path = tmp_path / "qp.mcap"
    log = McapLog(log_path)
    s = Session(LAB_SC, log=log)
    s.event("pick")
    r = s.step(20)
    assert np.abs(r.u).max() > 0.05

    def boom(self, *a, **k):
        raise ValueError("OSQP: problem data validation")

    monkeypatch.setattr(control._Solver, "solve", boom)
    x0 = s.world.state()
    for _ in range(10):
        r = s.step()
        assert np.array_equal(r.u, np.zeros(6)) and r.qp_status.startswith("error")
        assert any(w.kind == "solver" and "problem data validation" in w.text for w in r.warnings)
    assert np.allclose(s.world.state()[:3], x0[:3], atol=0.02)  # held (still) rather than driven blind
    monkeypatch.undo()
    r = s.step(5)
    assert np.abs(r.u).max() > 0.05 and not any(w.kind == "solver" for w in r.warnings)
    log.close()
    assert len([w for w in read_log(log_path)["/warning"] if w["kind"] == "solver"]) == 1


@pytest.mark.parametrize("spec", ["G(pick -> F[0,5](obj1.x > 100))", "G(pick -> F[0,5](1 < 0))"])
def test_what_if_on_a_predicate_the_robot_cannot_change(spec):
    """Found by the modify fuzz: the what-if warning's suggested bound was ceil(inf) -> OverflowError out of
    Executor.step. Now: a warning without a suggestion, and the loop goes on."""
    s = Session(LAB_SC, spec)
    r = s.step(3)
    w = [w for w in r.warnings if w.kind == "what-if"]
    assert w and "inf s" in w[0].text and w[0].suggestion is None
    assert s.modify("& G(pick -> F[0,5](dist(cone1) < -1))").ok  # the same through a modification
    r = s.step(3)
    assert [w.suggestion for w in r.warnings if w.kind == "what-if" and "inf s" in w.text] == [None]
    assert s.stopped is None and r.t == pytest.approx(0.25)  # the loop went on
    json.dumps(s.telemetry(), allow_nan=False)
