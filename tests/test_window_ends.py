"""Time is exact at the ends of windows (issue 18 §5): one rule (core.clock) in the executor, the predictor,
the monitor and the log. The samples here carry the times the world's old running sum produced
(t = 16.000000000000092 for the 16 s step), so every case also checks that float noise cannot move a sample
across a window's end; each case runs through the executor and the monitor on the same samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.clock import TIME_EPS, in_window, past, reached, step_time
from core.model import PointRobot
from core.parse import parse
from core.predict import Predictor, PredictorConfig
from core.runtime import Executor
from core.vocabulary import POINT_ROBOT
from sim2d.robot.scenario import load_scenario
from sim2d.task.monitor import Trace, Version, check_records, check_versions
from sim2d.task.runner import _Records
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
DT = 0.05
ENV = np.zeros(0)


def _summed(n: int) -> list[float]:
    """Sample times as a running sum of DT (what the world's clock logged before it counted steps)."""
    out, t = [], 0.0
    for _ in range(n):
        out.append(t)
        t += DT
    return out


def _replay(spec: str, until: float, x_of, modify: dict[int, str] | None = None):
    """The executor on samples at the summed times, state ``x_of(k)`` at step k; ``modify``: step -> spec text.
    Returns the last result, the times, the monitor's verdict on the same samples (with the versions)."""
    ts = _summed(int(round(until / DT)) + 1)
    ex = Executor(parse(spec), POINT_ROBOT, PointRobot(1.0))
    versions = [Version(0.0, parse(spec))]
    xs = np.array([x_of(k) for k in range(len(ts))], float)
    r = None
    for k, (t, x) in enumerate(zip(ts, xs)):
        if modify and k in modify:
            res = ex.modify(modify[k], t)
            versions.append(Version(t, parse(res.spec_text), tuple(res.kinds)))
        r = ex.step(t, x, ENV, ())
    mon = check_versions(versions, POINT_ROBOT, Trace(np.array(ts), xs, ("x", "y"), {}, {}))
    return r, ts, mon


def _at_k(k0: int, here, elsewhere):
    return lambda k: here if k == k0 else elsewhere


def test_the_rule():
    assert in_window(16.000000000000092, 16.0, 16.0) and in_window(15.999999999999998, 16.0, 16.0)
    assert not in_window(16.0 + 2 * TIME_EPS, 16.0, 16.0) and not in_window(16.05, 16.0, 16.0)
    assert past(16.05, 16.0) and not past(16.000000000000092, 16.0) and reached(21.999999999999996, 22.0)
    assert in_window(np.array([15.95, 16.000000000000092, 16.05]), 16.0, 16.0).tolist() == [False, True, False]
    assert step_time(320, DT) == 16.0 and step_time(440, DT) == 22.0


def test_a_point_f_window_met_at_its_sample_is_met():
    ts = _summed(400)
    assert ts[320] == pytest.approx(16.0) and ts[320] != 16.0  # the float noise the old clock logged
    r, ts, mon = _replay("F[16,16](dist(8, 4) < 0.6)", 18.0, _at_k(320, (8.0, 4.0), (0.0, 0.0)))
    (p,) = r.props
    assert p.met_at == ts[320] and not p.violated and r.satisfied_so_far  # main: "missed its deadline"
    (o,) = mon.obligations
    assert o.status == "met" and o.met_at == ts[320] and mon.satisfied


def test_an_impossible_point_g_window_is_violated():
    r, ts, mon = _replay("G[22,22](x > 12)", 23.0, lambda k: (0.0, 0.0))
    (p,) = r.props
    assert p.violated and not r.satisfied_so_far  # main: met (no sample fell inside [22, 22])
    (o,) = mon.obligations
    assert o.status == "violated" and o.violated_at == pytest.approx(22.0) and not mon.satisfied


@pytest.mark.parametrize("spec, k, x, met", [
    ("F[0,5](x > 1)", 100, (2.0, 0.0), True),        # met at the sample on the window's end
    ("F[0,5](x > 1)", 101, (2.0, 0.0), False),       # one sample later: missed
    ("F[3,5](x > 1)", 60, (2.0, 0.0), True),         # at the window's start
    ("F[3,5](x > 1)", 59, (2.0, 0.0), False),        # one sample earlier: not yet
    ("G[2,4](x < 1)", 40, (2.0, 0.0), False),        # broken at the start sample
    ("G[2,4](x < 1)", 80, (2.0, 0.0), False),        # broken at the end sample
    ("G[2,4](x < 1)", 81, (2.0, 0.0), True),         # the sample after the end is free
    ("G[2,4](x < 1)", 39, (2.0, 0.0), True),         # so is the one before the start
    ("(y < 1) U[2,4] (x > 1)", 40, (2.0, 0.0), True),   # reached at the start sample
    ("(y < 1) U[2,4] (x > 1)", 80, (2.0, 0.0), True),   # reached at the end sample
    ("(y < 1) U[2,4] (x > 1)", 81, (2.0, 0.0), False),  # one sample late
])
def test_window_ends_are_exact_for_f_g_u(spec, k, x, met):
    r, ts, mon = _replay(spec, 6.0, _at_k(k, x, (0.0, 0.0)))
    assert r.satisfied_so_far is met, (ts[k], [(p.kind, p.met_at, p.violated) for p in r.props])
    assert mon.satisfied_so_far is met and mon.satisfied is met, mon.obligations


@pytest.mark.parametrize("new, k, met", [
    ("F[0,16](dist(8, 4) < 0.6)", 320, True),    # the new end, met at its sample
    ("F[0,16](dist(8, 4) < 0.6)", 321, False),
    ("F[16,16](dist(8, 4) < 0.6)", 320, True),   # changed to a point window
    ("F[16,16](dist(8, 4) < 0.6)", 319, False),
])
def test_window_ends_are_exact_after_a_timing_modification(new, k, met):
    r, ts, mon = _replay("F[0,30](dist(8, 4) < 0.6)", 31.0, _at_k(k, (8.0, 4.0), (0.0, 0.0)), {100: new})
    assert r.satisfied_so_far is met and mon.satisfied is met, (ts[k], mon.obligations)


@pytest.mark.parametrize("old, new, k, x, met", [
    ("G[0,30](x < 1)", "G[0,16](x < 1)", 320, (2.0, 0.0), False),   # broken at the new end's sample
    ("G[0,30](x < 1)", "G[0,16](x < 1)", 321, (2.0, 0.0), True),    # the sample after it is free
    ("(y < 1) U[0,30] (x > 1)", "(y < 1) U[0,16] (x > 1)", 320, (2.0, 0.0), True),
    ("(y < 1) U[0,30] (x > 1)", "(y < 1) U[0,16] (x > 1)", 321, (2.0, 0.0), False),
])
def test_g_and_u_window_ends_are_exact_after_a_timing_modification(old, new, k, x, met):
    r, ts, mon = _replay(old, 31.0, _at_k(k, x, (0.0, 0.0)), {100: new})
    assert r.satisfied_so_far is met and mon.satisfied_so_far is met, (ts[k], mon.obligations)


def test_a_g_changed_to_an_impossible_point_window_is_violated():
    r, ts, mon = _replay("G[0,30](x > -1)", 23.0, lambda k: (0.0, 0.0), {100: "G[22,22](x > 12)"})
    assert not r.satisfied_so_far and not mon.satisfied_so_far  # main: met by both


def test_the_predictor_judges_a_point_window_by_the_same_rule():
    # the rollout steps 0.2 s from t = 0: ten sums of 0.2 are 1.9999999999999998, the next 2.1999999999999997
    ex = Executor(parse("G[2,2](x > 5)"), POINT_ROBOT, PointRobot(1.0))
    ex.step(0.0, np.zeros(2), ENV, ())
    pr = Predictor(((-10.0, 10.0), (-10.0, 10.0)), lambda x, u, dt: x + dt * np.asarray(u), PredictorConfig())
    fc = pr.forecast(ex, 0.0, np.zeros(2), ENV)
    (o,) = fc.outcomes
    assert o.missed_at == pytest.approx(2.0)  # x reaches 2 m by 2 s: the G breaks (main: "held")
    assert any(w.kind == "deadline" and "break" in w.text for w in fc.warnings)


def test_the_world_counts_steps_and_the_log_holds_exact_times():
    sc = load_scenario(ROOT / "static" / "scenarios" / "lab.toml")
    rec = _Records()
    s = Session(sc, "F[16,16](dist(8, 4) < 0.6)", log=rec)
    s.step(440)
    assert s.t == 22.0 and s.world.steps == 440  # main: 22.000000000000142
    times = [m["t"] for topic, m in rec.messages if topic == "/state"]
    assert times[320] == 16.0 and times == [k * DT for k in range(len(times))]
    (o,) = check_records(rec.messages).obligations
    # the robot drives to (8, 4) and waits there: the point window is met at its sample, in both
    assert o.window == (16.0, 16.0) and (o.status, o.met_at) == ("met", 16.0)
    assert s.last.props[0].met_at == 16.0 and s.last.satisfied_so_far
