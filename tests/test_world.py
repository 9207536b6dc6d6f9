"""The pymunk lab: physical walls and cones, kinematic joints, grasping and release, moves, run-stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.errors import RetaskError
from sim2d.robot.pymunk_lab import EntitySpec, RobotStart, Wall, World
from sim2d.robot.stretch import DEFAULT_LIMITS

L = DEFAULT_LIMITS
S = L.planar_speed


def lab(**kw):
    ents = [
        EntitySpec("obj1", "object", 5.0, 6.0, 0.5, 0.04),
        EntitySpec("dep1", "depot", 2.0, 2.0, 0.7, 0.25),
        EntitySpec("cone1", "cone", 8.0, 5.0, 0.0, 0.1),
    ]
    walls = [Wall((3.0, 8.0), (3.0, 9.5), 0.1)]
    return World((10.0, 10.0), RobotStart(5.0, 5.0, 0.0, 0.1, 0.8, 6.0), ents, walls, **kw)


def drive(w, u, seconds):
    for _ in range(int(round(seconds / w.dt))):
        w.step(u)


def test_state_and_entities_layout():
    w = lab()
    assert w.state().tolist() == [5.0, 5.0, 0.0, 0.1, 0.8, 6.0]
    ents = w.entities()
    assert set(ents) == {"obj1", "dep1", "cone1"}
    assert ents["obj1"] == {
        "kind": "object",
        "x": 5.0,
        "y": 6.0,
        "z": 0.5,
        "radius": 0.04,
        "placed_on": None,
        "held": False,
    }
    assert w.substeps == 10


def test_interior_wall_stops_the_base():
    w = World(
        (10.0, 10.0),
        RobotStart(5.0, 8.8, math.pi),
        [],
        [Wall((3.0, 8.0), (3.0, 9.5), 0.02)],
        accel_limit=False,
    )
    drive(w, [-S, 0, 0, 0, 0, 0], 20.0)
    x = w.state()
    assert x[0] == pytest.approx(3.0 + 0.01 + L.base_radius, abs=0.01)
    assert w.contacts["wall"] == 1


def test_outer_wall_holds():
    w = lab(accel_limit=False)
    drive(w, [0, -S, 0, 0, 0, 0], 40.0)  # down into y = 0
    y = w.state()[1]
    assert y == pytest.approx(L.base_radius + 0.05, abs=0.02)  # radius + half the wall thickness
    assert w.contacts["wall"] == 1 and "wall" in w.in_contact


def test_cone_is_a_physical_obstacle():
    w = lab(accel_limit=False)
    drive(w, [S, 0, 0, 0, 0, 0], 20.0)  # straight at the cone (8, 5)
    x = w.state()
    dist = math.hypot(x[0] - 8.0, x[1] - 5.0)
    assert dist >= L.base_radius + 0.1 - 0.01
    assert w.contacts["cone"] == 1
    assert x[0] < 8.0


def test_joints_are_rate_limited_and_clipped():
    w = lab()
    w.step([0, 0, 0, 10.0, 10.0, 10.0])
    x = w.state()
    assert x[3] == pytest.approx(0.1 + L.arm_speed * w.dt)
    assert x[4] == pytest.approx(0.8 + L.lift_speed * w.dt)
    assert x[5] == pytest.approx(6.0 + L.gripper_speed * w.dt)
    drive(w, [0, 0, 0, 1.0, 1.0, 1.0], 20.0)
    assert w.state()[3:].tolist() == [L.d_max, L.z_max, L.beta_max]
    drive(w, [0, 0, 0, -1.0, -1.0, -9.0], 20.0)
    assert w.state()[3:].tolist() == [L.d_min, L.z_min, L.beta_min]


def _reach(w, d, z):
    """Set the arm/lift with rate commands until they are at (d, z)."""
    for _ in range(400):
        x = w.state()
        ud = np.clip((d - x[3]) / w.dt, -L.arm_speed, L.arm_speed)
        uz = np.clip((z - x[4]) / w.dt, -L.lift_speed, L.lift_speed)
        if abs(ud) < 1e-9 and abs(uz) < 1e-9:
            return
        w.step([0, 0, 0, ud, uz, 0])


def test_grasp_carry_and_release_on_a_depot():
    w = lab()
    # heading 0: the arm points to +y; obj1 is 1.0 m to the left of the base, at (5, 6)
    _reach(w, 1.0, 0.5)
    drive(w, [0, 0, 0, 0, 0, -L.gripper_speed], 1.5)
    assert w.held == "obj1" and w.entities()["obj1"]["held"]
    # retract and lift: the object follows the tip
    _reach(w, 0.15, 0.7)
    tip = w.tip()
    o = w.entities()["obj1"]
    assert (o["x"], o["y"], o["z"]) == pytest.approx(tip)
    # drive so that the tip is over the depot (2, 2): base at (3.0, 2.0) heading pi/2 -> arm points to -x
    w2 = World(
        (10, 10),
        RobotStart(3.0, 2.0, math.pi / 2, 1.0, 0.7, 6.0),
        [EntitySpec("obj1", "object", 2.0, 2.0, 0.7, 0.04), EntitySpec("dep1", "depot", 2.0, 2.0, 0.7, 0.25)],
    )
    drive(w2, [0, 0, 0, 0, 0, -L.gripper_speed], 1.5)
    assert w2.held == "obj1"
    drive(w2, [0, 0, 0, 0, 0, L.gripper_speed], 1.5)
    o = w2.entities()["obj1"]
    assert w2.held is None and not o["held"]
    assert o["placed_on"] == "dep1" and o["z"] == 0.7
    # moving the depot carries the object placed on it
    w2.move("dep1", 1.0, 3.0)
    o = w2.entities()["obj1"]
    assert (o["x"], o["y"]) == pytest.approx((1.0, 3.0), abs=0.05)


def test_release_off_a_depot_drops_to_the_floor():
    w = lab()
    _reach(w, 1.0, 0.5)
    drive(w, [0, 0, 0, 0, 0, -L.gripper_speed], 1.5)
    assert w.held == "obj1"
    drive(w, [0, 0, 0, 0, 0, L.gripper_speed], 1.5)
    o = w.entities()["obj1"]
    assert o["placed_on"] == "floor" and o["z"] == 0.0 and w.held is None


@pytest.mark.parametrize("d,z", [(0.8, 0.5), (1.0, 0.6)])
def test_no_grasp_out_of_tolerance(d, z):
    w = lab()
    _reach(w, d, z)
    drive(w, [0, 0, 0, 0, 0, -L.gripper_speed], 1.5)
    assert w.held is None


def test_closed_gripper_does_not_grasp():
    w = lab()
    drive(w, [0, 0, 0, 0, 0, -L.gripper_speed], 1.5)  # close first
    _reach(w, 1.0, 0.5)
    drive(w, [0, 0, 0, 0, 0, -L.gripper_speed], 1.0)
    assert w.held is None


def test_move_validates_and_moves_cones_physically():
    w = lab(accel_limit=False)
    with pytest.raises(RetaskError, match="outside the arena"):
        w.move("dep1", 11.0, 2.0)
    with pytest.raises(RetaskError, match="inside the wall"):
        w.move("dep1", 3.0, 9.0)
    with pytest.raises(RetaskError, match="unknown entity"):
        w.move("nope", 1.0, 1.0)
    with pytest.raises(RetaskError, match="finite"):
        w.move("dep1", float("nan"), 1.0)
    with pytest.raises(RetaskError, match="overlaps the robot"):
        w.move("cone1", 5.1, 5.0)
    with pytest.raises(RetaskError):
        w.move("robot", 1.0, 1.0)
    w.move("cone1", 6.0, 5.0)
    drive(w, [S, 0, 0, 0, 0, 0], 10.0)
    x = w.state()
    assert math.hypot(x[0] - 6.0, x[1] - 5.0) >= L.base_radius + 0.1 - 0.01
    assert w.contacts["cone"] == 1


def test_held_object_cannot_be_moved():
    w = lab()
    _reach(w, 1.0, 0.5)
    drive(w, [0, 0, 0, 0, 0, -L.gripper_speed], 1.5)
    with pytest.raises(RetaskError, match="held"):
        w.move("obj1", 1.0, 1.0)


def test_nan_control_is_a_runstop():
    w = lab()
    before = w.state()
    with pytest.raises(RetaskError) as e:
        w.step([float("nan"), 0, 0, 0, 0, 0])
    assert e.value.kind == "runstop"
    assert np.array_equal(w.state(), before)


def test_leaving_the_arena_is_a_runstop():
    w = lab()
    w.body.position = (50.0, 5.0)
    with pytest.raises(RetaskError) as e:
        w.step(np.zeros(6))
    assert e.value.kind == "runstop" and "left the arena" in e.value.message


def test_bad_start_and_entities_are_refused():
    with pytest.raises(RetaskError, match="outside the arena"):
        World((10, 10), RobotStart(0.05, 5.0))
    with pytest.raises(RetaskError, match="unknown kind"):
        World((10, 10), RobotStart(5, 5), [EntitySpec("a", "table", 1, 1)])
    with pytest.raises(RetaskError, match="overlaps cone"):
        World((10, 10), RobotStart(5, 5), [EntitySpec("c", "cone", 5.1, 5, 0, 0.1)])
    with pytest.raises(RetaskError, match="dt"):
        World((10, 10), RobotStart(5, 5), dt=0.0)


def test_runs_are_repeatable_and_reset_restores():
    def run():
        w = lab()
        for i in range(200):
            w.step([S * math.cos(i / 30), S * math.sin(i / 17), 0.3, 0.1, -0.05, -1.0])
        return w

    a, b = run(), run()
    assert np.array_equal(a.state(), b.state())
    a.reset()
    assert a.state().tolist() == [5.0, 5.0, 0.0, 0.1, 0.8, 6.0] and a.t == 0.0


def test_env_filler_matches_entities():
    w = lab()
    layout = [("obj1", "x"), ("obj1", "y"), ("obj1", "z"), ("dep1", "z")]
    out = w.env_filler(layout)(np.zeros(4))
    assert out.tolist() == [5.0, 6.0, 0.5, 0.7]
