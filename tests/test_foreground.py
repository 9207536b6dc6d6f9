"""Foreground work first (sim2d/task/foreground.py): the background predictor pauses between its rollout
steps while a telemetry push or a RUN-STOP is in progress, never longer than its bound, and nothing an
operator waits on (Validate, ``sync`` forecasts on the control loop) ever pauses."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from core.predict import Budget, Predictor, PredictorConfig
from sim2d.robot.scenario import load_scenario
from sim2d.task.foreground import Foreground
from sim2d.task.session import Session

LAB = Path(__file__).resolve().parents[1] / "static" / "scenarios" / "lab.toml"
WAIT_S = 90.0


def test_pause_returns_at_once_when_nothing_is_busy():
    fg = Foreground(max_wait_s=WAIT_S)
    assert not fg.is_busy
    assert fg.pause() == 0.0


def test_pause_waits_until_every_busy_section_has_closed():
    fg = Foreground(max_wait_s=WAIT_S)  # far longer than the test: only closing the sections ends the wait
    entered, waited = threading.Event(), []
    outer = fg.busy()
    inner = fg.busy()
    outer.__enter__()
    inner.__enter__()

    def background():
        entered.set()
        waited.append(fg.pause())

    th = threading.Thread(target=background, daemon=True)
    th.start()
    assert entered.wait(WAIT_S)
    inner.__exit__(None, None, None)
    assert fg.is_busy  # one section is still open: the background still waits
    th.join(0.05)
    assert th.is_alive() and not waited
    outer.__exit__(None, None, None)
    th.join(WAIT_S)
    assert not th.is_alive() and waited and waited[0] > 0.0
    assert not fg.is_busy


def test_a_section_that_never_closes_only_slows_the_background():
    fg = Foreground(max_wait_s=0.01)
    with fg.busy():
        done = []
        th = threading.Thread(target=lambda: done.append([fg.pause() for _ in range(3)]), daemon=True)
        th.start()
        th.join(WAIT_S)  # three bounded waits, not a hang
        assert done and all(w > 0.0 for w in done[0])


def test_a_section_closes_on_an_exception():
    fg = Foreground()
    with pytest.raises(RuntimeError), fg.busy():
        raise RuntimeError("a push failed")
    assert not fg.is_busy and fg.pause() == 0.0


def test_the_budget_calls_its_pace_every_step_and_waiting_is_not_spent_work():
    calls = []

    def pace() -> float:
        calls.append(1)
        return 5.0  # as if each step had waited 5 s for foreground work

    cfg = PredictorConfig(timeout_s=1.0)
    b = Budget(cfg, steps=10, pace=pace)
    d0 = b.deadline
    assert all(b.spend() for _ in range(10))
    assert len(calls) == 10
    assert b.deadline == pytest.approx(d0 + 50.0)  # 50 s of waiting did not end a 1 s budget
    assert not b.spend()  # the step budget still ends it


@pytest.fixture
def recorded(monkeypatch):
    """(thread name, pace) of every forecast a Session runs."""
    seen: list = []
    real = Predictor.forecast

    def forecast(self, *a, pace=None, **kw):
        seen.append((threading.current_thread().name, pace))
        return real(self, *a, pace=pace, **kw)

    monkeypatch.setattr(Predictor, "forecast", forecast)
    return seen


def test_only_the_background_predictor_pauses(recorded):
    s = Session(load_scenario(LAB), predict="thread")
    try:
        s.event("pick")  # wakes the background predictor
        tick = threading.Event()
        for _ in range(int(WAIT_S / 0.05)):
            if any(name == "retask-predictor" for name, _ in recorded):
                break
            tick.wait(0.05)
        bg = [pace for name, pace in recorded if name == "retask-predictor"]
        assert bg and all(p == s.foreground.pause for p in bg)
        recorded.clear()
        s.refresh_forecast()  # in-line (as ``sync`` mode does on the control loop): someone waits on it
        assert [p for name, p in recorded if name == threading.current_thread().name] == [None]
    finally:
        s.close()


def test_a_telemetry_push_is_foreground_work(make_console, api_client, monkeypatch):
    """Each push to the API's subscribers runs inside a busy section of the session's gate."""
    import console.fanout as fanout

    during: list[bool] = []
    real = fanout.TelemetryFanout._push

    async def push(self, due, version, now):
        during.append(app.session.foreground.is_busy)
        await real(self, due, version, now)

    monkeypatch.setattr(fanout.TelemetryFanout, "_push", push)
    app = make_console(viser=False)
    c = api_client(app)
    c.ok("subscribe", rate_hz=20)
    for _ in range(3):
        c.ok("step", n=1)
    tick = threading.Event()
    for _ in range(int(WAIT_S / 0.05)):
        if len(during) >= 2:
            break
        tick.wait(0.05)
    assert len(during) >= 2 and all(during)
