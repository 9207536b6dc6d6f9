"""The robot interface (sim2d/robot/interface.py) on both backends, and what must hold on MuJoCo (issue 22).

MuJoCo's tests share one module-scoped world per scenario (the model compiles once) and run a few short
simulated motions, so they stay well inside CI's time on a loaded 2-core box."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import ApiClient, console_process, free_port

from console.replay import ReplayLoop, ReplaySource
from console.startup import build_parser
from core.errors import RetaskError
from sim2d.robot.interface import EntitySpec, RobotBackend, RobotStart
from sim2d.robot.mujoco_stretch import MujocoWorld
from sim2d.robot.pymunk_lab import World
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import read_log
from sim2d.task.monitor import check_file
from sim2d.task.runner import _physical, run
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parent.parent
LAB = ROOT / "static" / "scenarios" / "lab.toml"
STOP_DISTANCE_M = 0.17
"""RUN-STOP's stated stopping distance of the MuJoCo base from its top speed (0.3 m/s): the drive's force
limit allows Hello Robot's 0.3 m/s^2, so v^2 / 2a = 0.15 m, plus one physics step (docs/design.md)."""
ARM_STOP_M = 0.03
"""The arm's stated stopping distance from 0.4 m/s: measured 1.6 cm (its integrating servo's set-point stops
at once; the servo's lag and the links' inertia carry it on). The lift's from 0.15 m/s: 0.6 cm."""
LIFT_STOP_M = 0.015


def _mujoco():
    pytest.importorskip("mujoco", reason="the mujoco backend's tests need pip install 'retask[mujoco]'")


@pytest.fixture(scope="module")
def mj_world():
    _mujoco()
    sc = load_scenario(LAB)
    return MujocoWorld(sc.arena, sc.robot, sc.entities, sc.walls, limits=sc.limits, halt=threading.Event())


@pytest.fixture(params=["pymunk", "mujoco"])
def world(request, mj_world):
    if request.param == "mujoco":
        mj_world.halt.clear()
        mj_world.reset()
        return mj_world
    sc = load_scenario(LAB)
    return World(sc.arena, sc.robot, sc.entities, sc.walls, limits=sc.limits, halt=threading.Event())


def test_both_backends_implement_the_interface(world):
    assert isinstance(world, RobotBackend)
    x = world.state()
    assert x.shape == (6,) and np.allclose(x, load_scenario(LAB).robot.vector(), atol=1e-6)
    with pytest.raises(RetaskError) as e:
        world.step(np.zeros(5))
    assert e.value.kind == "runstop"
    with pytest.raises(RetaskError) as e:
        world.step(np.array([math.nan, 0, 0, 0, 0, 0]))
    assert e.value.kind == "runstop"
    t0 = world.t
    for _ in range(4):  # 0.2 s: d +0.04 m, z +0.01 m, beta -0.4 cm when followed exactly
        world.step(np.array([0.2, 0.0, 0.0, 0.2, 0.05, -2.0]))
    assert world.t == pytest.approx(t0 + 4 * world.dt)
    x1 = world.state()
    assert x1[3] > x[3] + 0.02 and x1[4] > x[4] + 0.004 and x1[5] < x[5] - 0.2  # the joints moved their way
    with pytest.raises(RetaskError):
        world.move("obj1", -5.0, 1.0)  # outside the arena
    world.move("dep2", 1.0, 6.0)
    assert (world.entities_["dep2"].x, world.entities_["dep2"].y) == (1.0, 6.0)


def test_run_stop_set_before_a_step_commands_zero(world):
    world.halt.set()
    world.step(np.array([0.2, 0.2, 0.0, 0.4, 0.1, 5.0]))
    assert not np.any(world.commanded()) and world.unicycle() == (0.0, 0.0)
    x0 = world.state()
    for _ in range(10):
        world.step(np.array([0.2, 0.2, 0.0, 0.4, 0.1, 5.0]))
    assert np.allclose(world.state()[:2], x0[:2], atol=1e-3)
    world.halt.clear()


class _StopsInside(threading.Event):
    """A run-stop latch that engages itself at its ``at``-th poll: RUN-STOP pressed while a control step is
    being applied (the backend polls the latch before the step and at every physics step)."""

    def __init__(self, at: int):
        super().__init__()
        self.at, self.polls = at, 0

    def is_set(self) -> bool:
        self.polls += 1
        if self.polls == self.at:
            self.set()
        return super().is_set()


def test_mujoco_run_stop_within_the_stated_distance(mj_world):
    """Full speed (0.3 m/s base, 0.4 m/s arm), then RUN-STOP engaged inside a control step: the base stops
    within STOP_DISTANCE_M and the arm within ARM_STOP_M of where they were when it was pressed."""
    w = mj_world
    w.halt.clear()
    w.reset(RobotStart(6.0, 4.0, math.pi / 4, d=0.1, z=0.5, beta=6.0))
    s = w.limits.planar_speed
    u = np.array([s, s, 0.0, 0.4, 0.15, 0.0])
    for _ in range(30):  # 1.5 s: the base is at speed (0.3 m/s needs 1 s at 0.3 m/s^2)
        w.step(u)
    assert w.base_speed() > 0.29
    x0 = w.state()
    halt, w.halt = w.halt, _StopsInside(at=4)
    try:
        w.step(u)
        assert w.halt.is_set() and not np.any(w.commanded())
        assert w.base_speed() < 0.295  # braking from inside that step (8 of its 10 physics steps at 0.3 m/s^2)
        for _ in range(60):  # 3 s to come to rest, the controller still asking for full speed
            w.step(u)
    finally:
        w.halt = halt
    x1 = w.state()
    base = math.hypot(x1[0] - x0[0], x1[1] - x0[1])
    assert w.base_speed() < 0.01
    assert base <= STOP_DISTANCE_M, f"base stopped {base:.3f} m after RUN-STOP"
    assert abs(x1[3] - x0[3]) <= ARM_STOP_M, f"arm stopped {abs(x1[3] - x0[3]):.3f} m after RUN-STOP"
    assert abs(x1[4] - x0[4]) <= LIFT_STOP_M, f"lift stopped {abs(x1[4] - x0[4]):.3f} m after RUN-STOP"


def test_mujoco_grasps_carries_and_places_on_a_depot():
    """Close at the object: welded (held, follows the tip); lift and reach over a depot; open: it falls and
    rests on the depot's top, placed_on from the contact."""
    _mujoco()
    sc = load_scenario(LAB)
    ents = (EntitySpec("obj1", "object", 3.0, 3.0, 0.5, 0.04), EntitySpec("dep1", "depot", 3.0, 3.6, 0.6, 0.25, 0.6))
    w = MujocoWorld(sc.arena, RobotStart(3.0, 2.5, 0.0, d=0.5, z=0.5, beta=6.0), ents, (), limits=sc.limits)
    events = []
    for _ in range(40):  # close at 5 cm/s: below 1.5 cm after ~0.9 s
        w.step(np.array([0, 0, 0, 0, 0, -5.0]))
        events.append(w.last_event)
    assert "grasp obj1" in events and w.held == "obj1"
    for _ in range(30):  # up 0.15 m, out 0.6 m
        w.step(np.array([0, 0, 0, 0.4, 0.1, 0]))
    o = w.entities_["obj1"]
    tip = w.tip()
    assert math.hypot(o.x - tip[0], o.y - tip[1]) < 0.02 and abs(o.z - tip[2]) < 0.03
    assert o.z > 0.62  # carried above the depot's top
    for _ in range(60):
        w.step(np.array([0, 0, 0, 0, 0, 5.0]))
    assert w.held is None and o.placed_on == "dep1"
    assert o.z == pytest.approx(0.6, abs=0.01)


def test_default_path_never_imports_mujoco():
    code = ("import sys\nfrom sim2d.robot.scenario import load_scenario\nfrom sim2d.task.session import Session\n"
            f"s = Session(load_scenario({str(LAB)!r}))\ns.step(3)\n"
            "import sim2d.task.runner, sim2d.robot.mujoco_stretch\n"
            "print(json.dumps([s.world.name, 'mujoco' in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", "import json\n" + code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == ["pymunk", False]


def test_missing_mujoco_is_an_error_naming_what_to_install():
    code = ("import sys\nsys.modules['mujoco'] = None  # as if not installed\n"
            "from core.errors import RetaskError\nfrom sim2d.task.runner import run\n"
            f"try:\n    run({str(LAB)!r}, until=0.1, backend='mujoco', predict='off')\n"
            "except RetaskError as e:\n    print(e.kind, '|', e.message)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    kind, msg = out.stdout.strip().splitlines()[-1].split(" | ")
    assert kind == "backend" and "pip install" in msg and "mujoco" in msg


def test_unknown_backend_is_refused_naming_the_choices(tmp_path):
    bad = tmp_path / "lab.toml"
    text = LAB.read_text().replace('spec_file = "../specs/collect.stl"', 'spec = "G(pick -> F[0,30](d_obj < 1))"')
    bad.write_text(text.replace('name = "lab"', 'name = "lab"\nbackend = "gazebo"'))
    with pytest.raises(RetaskError, match="backend: unknown backend 'gazebo'.*pymunk, mujoco"):
        load_scenario(bad)
    with pytest.raises(RetaskError, match="pymunk, mujoco"):
        load_scenario(LAB).with_backend("gazebo")


# ---------------------------------------------------------------------------------------------- the demos on MuJoCo

SCRIPTS = ROOT / "static" / "scripts"
DELIVERED = {1: ("obj1", {"dep1"}), 2: ("obj2", {"dep1"}), 3: ("obj1", {"dep1"}), 4: ("obj1", {"dep1", "dep2"})}


@pytest.fixture(scope="module", params=[1, 2, 3, 4])
def mj_demo(request, tmp_path_factory):
    """The paper's four modifications (static/scripts/demo1-4) on MuJoCo, logged. The predictor is off
    (it triples a run's time; the pymunk demos test its warnings): the verdict is the monitor's."""
    _mujoco()
    n = request.param
    log = tmp_path_factory.mktemp(f"mjdemo{n}") / "run.mcap"
    scenario = ROOT / "static" / "scenarios" / ("lab_far.toml" if n == 1 else "lab.toml")
    sm = run(scenario, script=SCRIPTS / f"demo{n}.toml", log_path=str(log), backend="mujoco", predict="off")
    return n, sm, log


def test_the_demos_hold_on_mujoco_by_the_same_monitor(mj_demo):
    n, sm, log = mj_demo
    assert sm["backend"] == "mujoco" and sm["runstop"] is None
    assert [m["ok"] for m in sm["modifications"]] == [True]
    bad = [(o["prop"], o["status"], o.get("physical")) for o in sm["obligations"] if o["status"] == "violated"
           and not o["branch"]]
    assert sm["satisfied"], bad
    assert check_file(log).satisfied  # the monitor again, from the log file alone
    obj, depots = DELIVERED[n]
    assert sm["final"]["placed_on"].get(obj) in depots, sm["world_events"]
    logged = read_log(log)
    assert logged["/run"][-1]["backend"] == "mujoco"
    if n == 3:  # Ψ_avoid against real contact: never within 0.3 m of a moved cone, never touching one
        st = logged["/state"]
        gap = min(math.dist((m["state"]["x"], m["state"]["y"]), m["entities"][c][:2]) for m in st
                  for c in ("cone1", "cone2") if m["t"] >= 2.0)
        assert gap > 0.3 and sm["final"]["contacts"]["cone"] == 0


@pytest.mark.parametrize("mj_demo", [3], indirect=True)
def test_a_mujoco_log_replays_like_a_pymunk_one(mj_demo):
    _, _, log = mj_demo
    states = read_log(log)["/state"]
    loop = ReplayLoop(ReplaySource(log))
    for k in (0, len(states) // 2, len(states) - 1):
        assert loop.seek(states[k]["t"]) == states[k]["t"]
        snap = loop.snapshot()
        assert snap["state"] == states[k]["state"] and snap["tip"] == states[k]["tip"]


def test_a_violation_on_a_backend_that_measures_physics_names_it():
    ob = {"status": "violated", "violated_at": 10.0, "prop": "F[0,5](d_obj < 1)"}
    physics = [(t / 20, {"slip_step_m": 0.002, "base_lag_m": 0.06 if t == 190 else 0.01, "blocked_by": []})
               for t in range(1, 201)]
    physics[-3][1]["blocked_by"] = ["cone"]
    out = _physical(ob, physics)
    assert out["physical_slip_m"] == pytest.approx(0.002 * 100)  # the 5 s before t = 10: 100 steps
    assert out["physical_lag_m"] == pytest.approx(0.06)
    assert "slipped 20.0 cm" in out["physical"] and "6.0 cm" in out["physical"] and "touched cone" in out["physical"]
    assert _physical(ob, []) == ob  # pymunk measures nothing: nothing is claimed
    assert _physical({"status": "met", "violated_at": None}, physics) == {"status": "met", "violated_at": None}


def test_the_console_runs_the_lab_on_mujoco(make_console, api_client):
    """`retask console --backend mujoco`'s stack: the same API on the MuJoCo Session; a step moves the
    simulated robot, RUN-STOP holds it, the telemetry carries the backend's measured state."""
    _mujoco()
    app = make_console(session=Session(load_scenario(LAB), backend="mujoco"))
    c = api_client(app)
    c.ok("event", name="pick")
    last = c.ok("step", n=40)["last"]
    assert last["satisfied_so_far"] and last["t"] == pytest.approx(1.95)
    st = c.ok("state")
    assert app.session.world.name == "mujoco"
    x0 = load_scenario(LAB).robot
    assert math.dist((st["state"]["x"], st["state"]["y"]), (x0.x, x0.y)) > 0.05  # it drove
    c.ok("run_stop", reason="test")
    assert app.session.world.halted and not np.any(app.session.world.commanded())


def test_console_cli_refuses_an_unknown_backend(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--backend", "gazebo"])
    assert "invalid choice: 'gazebo'" in capsys.readouterr().err


def test_retask_console_backend_mujoco_serves_the_lab(tmp_path):
    """The command itself: ``retask console --backend mujoco`` starts, its API answers with the MuJoCo
    Session's state, and its run log names the backend."""
    _mujoco()
    log = tmp_path / "console.mcap"
    args = ["--backend", "mujoco", "--no-urdf", "--paused", "--port", str(free_port()), "--api-port",
            str(free_port()), "--log", str(log)]
    with console_process(args) as p:
        c = ApiClient(re.search(r"websocket API at (\S+)", p.output).group(1))
        try:
            st = c.ok("state")
            assert st["t"] == 0.0 and st["state"]["x"] == pytest.approx(load_scenario(LAB).robot.x)
        finally:
            c.close()
    assert read_log(log)["/run"][0]["backend"] == "mujoco"
