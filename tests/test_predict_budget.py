"""Nothing waits behind the predictor (core/intervals.py, core/predict.py, sim2d/task/session.py): a let chain is
bounded once per let (linear in its length, not 2^k), a forecast's work is bounded, a modification and a
Validate cancel the forecast in progress instead of waiting for it, and ``Session.close`` ends a long one."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

import core.predict as predict
from core import intervals
from core.predict import PredictorConfig, impossible_props
from sim2d.robot.scenario import load_scenario
from sim2d.robot.stretch import LIMIT_WORDS, state_box
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
WAIT_S = 90.0
EVAL_CAP = 200_000
"""More interval evaluations than a linear pass over any chain here needs (2^24 = 16.7 million otherwise)."""


@pytest.fixture(scope="module")
def lab():
    return load_scenario(LAB)


def _chain(k: int, goal: str = "G[0,100]({a} > 1)") -> str:
    lines = ["let a0 = x + 0.5 * y"] + [f"let a{i} = 0.5 * a{i - 1} + 0.5 * a{i - 1}" for i in range(1, k + 1)]
    return "\n".join(lines) + "\n" + goal.format(a=f"a{k}")


class _TooMany(Exception):
    pass


@pytest.fixture
def count_bounds(monkeypatch):
    """Count interval evaluations of expression nodes; abort past EVAL_CAP (so 2^k code fails, not hangs)."""
    n = [0]
    real = intervals.Bounder.expr

    def counted(self, e):
        n[0] += 1
        if n[0] > EVAL_CAP:
            raise _TooMany(f"over {EVAL_CAP} interval evaluations")
        return real(self, e)

    monkeypatch.setattr(intervals.Bounder, "expr", counted)
    return n


def _static_evals(lab, k: int, count) -> int:
    s = Session(lab, _chain(k))
    box = state_box(s.model.limits, s.world.arena)
    count[0] = 0
    impossible_props(s.executor, box, s._fill(s._env).copy(), LIMIT_WORDS)
    return count[0]


def test_a_let_chain_is_bounded_once_per_let(lab, count_bounds):
    small, big = _static_evals(lab, 12, count_bounds), _static_evals(lab, 24, count_bounds)
    # linear: twice the links, about twice the work (2^k: 4096 times)
    assert big <= 2.5 * small
    assert big <= 20 * 25  # a handful of nodes per let, each let once per box


def test_a_24_link_chain_validates_and_modifies_with_the_predictor_on(lab, count_bounds):
    s = Session(lab, _chain(24), predict="sync", predictor_config=PredictorConfig(max_horizon_s=40.0))
    try:
        s.step(20)
        dry = s.modify("& F[0,30](a24 > 12)", dry_run=True)
        assert {fb.kind for fb in dry.feedback} & {"feasible", "infeasible"}
        res = s.modify("& F[0,30](a24 > 12)")
        assert res.ok and "F[0,30](a24 > 12)" in s.executor.spec_text
        s.step(20)  # the in-line predictor refreshes after the modification
        assert s.forecast_ is not None and s.forecast_.version == s.executor.version
    finally:
        s.close()
    assert count_bounds[0] < EVAL_CAP


# ---------------------------------------------------------------- the predictor's budget and cancellation


LONG = "G[0,5000](x > 0.5)"
"""Holds all along (the robot starts at x = 11): a rollout runs to its end, 25 000 steps of 0.2 s."""
UNBOUNDED = PredictorConfig(max_horizon_s=6000.0, max_steps=10**8, timeout_s=10**6)


@pytest.fixture
def rollouts(monkeypatch):
    """Each rollout's (start, time reached), and an event set when a rollout has begun."""
    began = threading.Event()
    done: list[tuple[float, float]] = []
    real = predict.rollout

    def watched(ex, t, *args, **kw):
        began.set()
        outs, reached = real(ex, t, *args, **kw)
        done.append((t, reached))
        return outs, reached

    monkeypatch.setattr(predict, "rollout", watched)
    return began, done


def test_the_work_of_one_forecast_is_bounded_by_its_budget(lab):
    s = Session(lab, LONG, predictor_config=PredictorConfig(max_horizon_s=6000.0, max_steps=300, timeout_s=10**6))
    s.step(1)
    fc = s.refresh_forecast()
    assert fc is not None and fc.truncated
    assert fc.horizon <= s.t + 300 * 0.2 + 1e-6  # stopped by the step budget, not the 5000 s horizon


def test_close_returns_while_a_long_prediction_runs(lab, rollouts):
    began, done = rollouts
    s = Session(lab, LONG, predict="thread", predictor_config=UNBOUNDED)
    th = s._pred_thread
    assert began.wait(WAIT_S)
    s.close(timeout_s=WAIT_S)
    assert not th.is_alive()
    assert done and done[-1][1] < 4000.0  # cancelled mid-rollout, not run to its 5000 s end


def test_validate_and_modify_do_not_wait_for_a_running_prediction(lab, rollouts):
    began, done = rollouts
    s = Session(lab, LONG, predict="thread", predictor_config=UNBOUNDED)
    try:
        assert began.wait(WAIT_S)
        dry = s.modify("& F[0,20](d < 0.3)", dry_run=True)  # its own forecast: cancelled below, never waited for
        assert any(fb.kind in ("feasible", "infeasible") for fb in dry.feedback)
        res = s.modify("& F[0,20](d < 0.3)")
        assert res.ok
        # the background forecast that was running was cancelled, not run to its end
        assert done and min(reached for _t, reached in done) < 4000.0
    finally:
        s.close(timeout_s=WAIT_S)
