"""The Stretch model: limits in one place, the control-affine view the core sees, feedback linearisation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.model import Model
from sim2d.robot.pymunk_lab import RobotStart, World
from sim2d.robot.stretch import (
    CONTROL_NAMES,
    DEFAULT_LIMITS,
    STATE_NAMES,
    StretchLimits,
    StretchModel,
    fl_weight,
    reference_point,
    saturate_unicycle,
    tip_position,
    wheel_command,
    wheel_speeds,
)

L = DEFAULT_LIMITS


def test_model_is_a_core_model_with_paper_layout():
    m = StretchModel()
    assert isinstance(m, Model)
    assert m.state_names == STATE_NAMES == ("x", "y", "theta", "d", "z", "beta")
    assert m.control_names == CONTROL_NAMES == ("vx", "vy", "omega", "vd", "vz", "vbeta")
    x = np.array([1.0, 2.0, 0.3, 0.5, 0.6, 4.0])
    assert np.array_equal(m.drift(x), np.zeros(6))
    assert np.array_equal(m.input_matrix(x), np.eye(6))
    assert np.array_equal(m.u_min, -m.u_max)
    assert m.u_max.tolist() == pytest.approx([0.3 / math.sqrt(2), 0.3 / math.sqrt(2), 1.6, 0.4, 0.15, 5.0])


def test_limits_are_consistent():
    # yaw cap a bit below what the wheels allow turning in place
    assert L.yaw_rate < 2 * L.wheel_speed / L.track
    # the controller's planar box lies inside the 0.3 m/s disc
    assert math.hypot(L.planar_speed, L.planar_speed) == pytest.approx(L.base_speed)
    with pytest.raises(dataclasses.FrozenInstanceError):
        L.base_speed = 1.0  # frozen


def test_tip_is_on_the_arm_line_where_the_paper_bearing_is_zero():
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = np.array([rng.uniform(0, 5), rng.uniform(0, 5), rng.uniform(-4, 4), rng.uniform(0.1, 1.1), 0.5, 3])
        tx, ty, tz = tip_position(x)
        assert math.hypot(tx - x[0], ty - x[1]) == pytest.approx(x[3])
        assert tz == x[4]
        bearing = abs(math.remainder(x[2] - math.atan2(ty - x[1], tx - x[0]) + math.pi / 2, 2 * math.pi))
        assert bearing == pytest.approx(0.0, abs=1e-9)
    # heading 0: the arm points to +y
    assert tip_position([0, 0, 0.0, 1.0, 0.2, 0]) == pytest.approx((0.0, 1.0, 0.2))


@pytest.mark.parametrize("seed", range(5))
def test_saturation_respects_every_limit(seed):
    rng = np.random.default_rng(seed)
    for _ in range(500):
        th = rng.uniform(-math.pi, math.pi)
        vx, vy, om = rng.uniform(-2, 2, 3)
        v, w = wheel_command(th, vx, vy, om)
        assert abs(v) <= L.base_speed + 1e-12
        assert abs(w) <= L.yaw_rate + 1e-12
        left, right = wheel_speeds(v, w)
        assert max(abs(left), abs(right)) <= L.wheel_speed + 1e-12
    assert saturate_unicycle(float("nan"), 1.0) == (0.0, 0.0)


def test_small_commands_pass_unsaturated():
    v, w = wheel_command(0.0, 0.1, 0.0, 0.0)
    assert (v, w) == pytest.approx((0.1, 0.0))
    v, w = wheel_command(0.0, 0.0, 0.0, 0.5)
    assert (v, w) == pytest.approx((0.0, 0.5))


def test_feedback_linearisation_fades_in_with_speed():
    assert fl_weight(0.0) == 0.0 and fl_weight(L.fl_speed_lo) == 0.0
    assert fl_weight(L.fl_speed_hi) == 1.0 and fl_weight(L.planar_speed) == 1.0
    ws = [fl_weight(s) for s in np.linspace(0, 0.3, 61)]
    assert all(b >= a for a, b in zip(ws, ws[1:], strict=False))
    # a slow sideways command does not swing the heading (the arm points sideways) ...
    v, w = wheel_command(0.0, 0.0, 0.1, 0.0)
    assert (v, w) == pytest.approx((0.0, 0.0))
    v, w = wheel_command(0.0, 0.05, 0.1, 0.2)
    assert (v, w) == pytest.approx((0.05, 0.2))  # forward part and the controller's own omega only
    # ... a driving command is feedback-linearised
    v, w = wheel_command(0.0, 0.0, L.planar_speed, 0.0)
    assert v == pytest.approx(0.0) and w > 1.0


def test_slow_commands_keep_the_heading_while_the_arm_works():
    w = _free_world(theta=0.5)
    for _ in range(60):
        w.step([0.06, -0.08, 0.0, 0.4, 0.0, 0.0])
    assert w.state()[2] == pytest.approx(0.5, abs=1e-9)


def _free_world(theta=0.0, accel=False):
    return World((20.0, 20.0), RobotStart(10.0, 10.0, theta), accel_limit=accel)


@pytest.mark.parametrize("direction", [0.0, 0.7, 2.0, -2.5, math.pi])
@pytest.mark.parametrize("accel", [False, True])
def test_feedback_linearisation_tracks_holonomic_velocity(direction, accel):
    """The reference point ahead of the axle moves with the commanded (v_x, v_y) after a short turn."""
    w = _free_world(theta=0.3, accel=accel)
    s = L.planar_speed
    cmd = np.array([s * math.cos(direction), s * math.sin(direction), 0, 0, 0, 0])
    for _ in range(100 if accel else 40):  # transient: turn and accelerate
        w.step(cmd)
    p0 = np.array(reference_point(w.state()))
    n = 60
    for _ in range(n):
        w.step(cmd)
    p1 = np.array(reference_point(w.state()))
    vel = (p1 - p0) / (n * w.dt)
    assert vel == pytest.approx(cmd[:2], abs=0.01 * s + 1e-3)
    # the axle follows within the look-ahead distance of the reference path, heading along the motion
    x = w.state()
    assert abs(math.remainder(x[2] - direction, 2 * math.pi)) < 0.05


def test_feedback_linearisation_from_rest_reaches_a_point():
    w = _free_world(theta=math.pi / 2)
    goal = np.array([12.0, 9.0])
    for _ in range(400):
        p = np.array(reference_point(w.state()))
        e = goal - p
        u = np.clip(1.0 * e, -L.planar_speed, L.planar_speed)
        w.step([u[0], u[1], 0, 0, 0, 0])
    assert np.linalg.norm(np.array(reference_point(w.state())) - goal) < 0.02


def test_pure_turn_keeps_the_base_origin():
    w = _free_world()
    for _ in range(20):
        w.step([0, 0, 1.0, 0, 0, 0])
    x = w.state()
    assert x[:2] == pytest.approx([10.0, 10.0], abs=1e-9)
    assert x[2] > 0.8  # turned (accel limit off: 1 rad/s for 1 s)


def test_turn_rate_is_capped():
    w = _free_world()
    for _ in range(20):
        w.step([0, 0, 10.0, 0, 0, 0])
    # pymunk integrates positions before velocities: the command acts one 5 ms substep late
    assert w.state()[2] == pytest.approx(L.yaw_rate * 1.0, rel=0.01)
    assert w.unicycle()[1] == pytest.approx(L.yaw_rate)


def test_custom_limits_flow_into_the_model():
    lim = StretchLimits(base_speed=0.2, arm_speed=0.1)
    m = StretchModel(lim)
    assert m.u_max[0] == pytest.approx(0.2 / math.sqrt(2))
    assert m.u_max[3] == 0.1
