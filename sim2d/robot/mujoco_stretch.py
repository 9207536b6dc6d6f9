"""The Stretch in 3-D with real dynamics: MuJoCo, built at start-up from Hello Robot's SE3 URDF.

``MujocoWorld`` implements ``sim2d.robot.interface.RobotBackend`` (``"mujoco"``). The controller's commands go to
actuators and the state comes back from the simulation; the executor, the log and the monitor see the same
state vector and entities as with the pymunk lab (sim2d/robot/pymunk_lab.py), in the same units
(sim2d/robot/stretch.py).

The model (``build_model``):
- The robot is ``hello-robot-stretch-urdf``'s SE3 URDF, compiled with ``discardvisual`` (its ``.dae`` visual
  meshes have no MuJoCo decoder; the collision meshes are STL) and ``fusestatic="false"`` (so ``base_link``
  stays a body that can carry joints). Its masses and inertias are the URDF's (9.7 kg in all).
- Base: a planar base (slide x, slide y, hinge yaw on ``base_link``) driven by velocity servos in the base's
  own frame: a forward drive whose force is limited to what Hello Robot's 0.3 m/s^2 acceleration limit
  needs, a lateral servo holding the no-side-slip condition with at most the tyres' friction force
  (``MujocoConfig.friction`` x weight: beyond that the base slides sideways, which is what wheel slip
  is), and a yaw servo limited to the wheels' acceleration. The URDF's two wheel joints get velocity
  actuators turning them at the rim speeds (v -/+ w track/2)/r, so their inertia is there; they do not touch
  the floor. Why not wheels on the floor: the URDF's base is a single convex collision hull with no caster,
  and a first attempt at wheel contact (free base, tyres on the wheel links, a frictionless caster) moved
  the base 2 mm in 3 s at Hello Robot's torque limit instead of 0.75 m (docs/design.md has the figures).
  ``physics()`` measures slip (the lateral speed the servo could not hold) and the base's lag behind the
  command.
- Lift and telescoping arm: two control joints on the base (``retask_lift`` vertical, 0-1.1 m, and
  ``retask_reach`` along the arm, 0-1.1 m: the controller's idealised reach d, see docs/stretch.md) with
  velocity servos at the published rates; the URDF's ``joint_lift`` follows the lift and its four telescoping
  links ``joint_arm_l3..l0`` share the reach (each 0.13/1.1 of it) through joint equality constraints, so the
  links' masses load the servos (gravity on the lift). Wrist and head joints are held at zero by equality
  constraints.
- Gripper: a slide joint (0-12.5 cm aperture) with a velocity servo at 5 cm/s; the URDF's two finger joints
  (zero range in the URDF) follow it through equality constraints.
- Grasp: a weld constraint, not finger contact. Why: the URDF's finger joints have a zero range, so its
  fingers cannot close on anything. Closing below ``grasp_beta`` with an object within the grasp tolerances
  of the tip (the pymunk world's rule, sim2d/robot/stretch.py) activates a weld between the tip and the object (it
  is pulled onto the tip); while held it is part of the arm and, like the arm's links, touches nothing (a
  held object pushed into a depot's side blocked the base's turn: the spec's ``abs(z - dep1.z) < 0.1`` lets
  the controller carry it up to 10 cm below the top). Opening above ``release_beta`` deactivates the weld and
  the object falls under gravity onto what is below it (from inside a depot's top it is pushed out first).
  ``placed_on`` is the depot (or the floor) the object comes to rest on, from the contacts.
- Entities: objects are free bodies (0.1 kg cylinders) standing on a pedestal at their grasp height,
  depots are tables (cylinders up to their top height), cones and walls are obstacles the base collides
  with, peers (another fleet robot) are cylinders that are obstacles only while stale. Contact classes:
  the base collides with walls, cones and stale peers; objects with the floor, pedestals, depots, walls and
  cones; the arm reaches over everything (the pymunk lab's rule).

Headless: no GL is needed (``mujoco.mj_step`` only). ``import mujoco`` happens when a MujocoWorld is made, so
the pymunk default never loads it; a missing package or a model that does not compile is a ``RetaskError``
naming what to install or fix.
"""

from __future__ import annotations

import importlib.resources
import math
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import RetaskError
from sim2d.robot.interface import (
    KINDS,
    PEER,
    Entity,
    EntitySpec,
    Frame,
    RobotStart,
    Wall,
    arena_walls,
    env_filler,
    seg_point_dist,
)
from sim2d.robot.stretch import (
    DEFAULT_LIMITS,
    StretchLimits,
    arm_direction,
    clip_joint_rates,
    wheel_command,
    wheel_speeds,
)

STRETCH_URDF = "SE3/stretch_description_SE3_eoa_wrist_dw3_tool_sg3.urdf"
INSTALL_HINT = "pip install 'retask[mujoco]' (or: pip install mujoco)"
ARM_JOINTS = ("joint_arm_l3", "joint_arm_l2", "joint_arm_l1", "joint_arm_l0")
HELD_JOINTS = ("joint_wrist_yaw", "joint_wrist_pitch", "joint_wrist_roll", "joint_head_pan", "joint_head_tilt")
FINGERS = ("joint_gripper_finger_left", "joint_gripper_finger_right")
LINK_FRAMES = ("base_link", "link_right_wheel", "link_left_wheel", "link_lift", "link_arm_l4", "link_arm_l3",
               "link_arm_l2", "link_arm_l1", "link_arm_l0", "link_wrist_yaw", "link_gripper_finger_left",
               "link_gripper_finger_right", "link_head_pan")
"""The URDF links whose frames ``frames()`` reports (the log's /tf)."""
YAW_OFFSET = math.pi
"""The URDF's arm extends along its base's -y; the model's arm points at heading + pi/2, so heading = URDF
yaw + pi (the scene draws the URDF yawed by pi too, console/scene.py)."""
# contact classes (contype / conaffinity bits)
_BASE, _ITEM = 1, 2
_OBJECT_MASS = 0.1  # kg
SOFT_LIMIT = 0.002
"""m (or 100 cm of aperture) the lift's, arm's and gripper's servos stay inside their joints' ranges."""
_OUTSIDE_TOL = 0.5
_SETTLED = 0.02  # m/s: a released object moving slower than this, touching something, has come to rest
_STILL = np.zeros(6)
_STILL.setflags(write=False)


@dataclass(frozen=True)
class MujocoConfig:
    """The MuJoCo model's physical choices (the robot's masses come from the URDF)."""

    timestep: float = 0.005
    """s per physics step (10 per 50 ms control step); implicit-fast integration keeps the servos stable."""
    servo_tau: float = 0.05
    """s, time constant of every velocity servo (its gain is the joint's inertia / tau)."""
    lift_accel: float = 5.0
    """m/s^2 the lift's servo force allows beyond gravity, i.e. a payload margin of half its own weight
    (assumed: Hello Robot publishes the rate, not the motor force)."""
    arm_accel: float = 3.0
    """m/s^2 the arm's servo force allows, plus 5 N (assumed)."""
    joint_hz: float = 8.0
    """Hz, bandwidth of the lift's, arm's and gripper's position loops (``_joint_servo``)."""
    friction: float = 0.5
    """Tyre-floor friction coefficient: the lateral force the base holds without slipping is this x weight."""


DEFAULT_CONFIG = MujocoConfig()


def _mujoco():
    """The mujoco module, or a RetaskError naming what to install."""
    try:
        import mujoco
    except ImportError as e:
        raise RetaskError(f"the mujoco backend needs the mujoco package ({e}); install it: {INSTALL_HINT}",
                          kind="backend") from None
    return mujoco


def urdf_path() -> Path:
    """The Stretch SE3 URDF of ``hello-robot-stretch-urdf``."""
    try:
        pkg = Path(str(importlib.resources.files("stretch_urdf")))
    except ModuleNotFoundError:
        raise RetaskError("the mujoco backend needs the Stretch URDF: pip install hello-robot-stretch-urdf",
                          kind="backend") from None
    return pkg / STRETCH_URDF


def _urdf_text(path: Path) -> str:
    """The URDF with MuJoCo's compiler element: meshes from the package, visual meshes skipped."""
    try:
        txt = path.read_text(encoding="utf-8")
    except OSError as e:
        raise RetaskError(f"{path}: cannot read the Stretch URDF: {e.strerror or e}", kind="backend") from None
    mesh = path.parent / "meshes"
    txt = txt.replace("./meshes/", "")
    # the fingers' zero range (MuJoCo warns and ignores it): they follow the gripper joint's equality instead
    txt = txt.replace('<limit effort="0" lower="0" upper="0" velocity="0"/>', "")
    i = txt.index(">", txt.index("<robot")) + 1
    comp = (f'<mujoco><compiler meshdir="{mesh}/" discardvisual="true" balanceinertia="true" '
            'fusestatic="false" angle="radian"/></mujoco>')
    return txt[:i] + comp + txt[i:]


def _geom(body, mj, kind, size, pos, bits: int, rgba=(0.6, 0.6, 0.6, 1.0), name: str | None = None, **kw):
    g = body.add_geom(type=kind, size=size, pos=pos, contype=bits, conaffinity=bits, rgba=rgba, **kw)
    if name:
        g.name = name
    return g


def _servo(spec, mj, name: str, target: str, kv: float, force: float, trn=None, gear=None, ctrl: float = 10.0):
    """A velocity servo on a joint (or a site) with gain kv and a force limit (N or N m)."""
    a = spec.add_actuator(name=name, target=target)
    a.trntype = mj.mjtTrn.mjTRN_JOINT if trn is None else trn
    a.set_to_velocity(kv=kv)
    if gear is not None:
        a.gear = gear
    a.forcelimited = mj.mjtLimited.mjLIMITED_TRUE
    a.forcerange = [-force, force]
    a.ctrllimited = mj.mjtLimited.mjLIMITED_TRUE
    a.ctrlrange = [-ctrl, ctrl]
    return a


def _poly(c0: float, c1: float) -> list[float]:
    """A joint equality's data: joint1 = c0 + c1 * joint2 (MuJoCo's polynomial, higher terms zero)."""
    return [c0, c1] + [0.0] * 10


def _joint_servo(spec, mj, name: str, target: str, mass: float, force: float, hz: float, rng):
    """A servo that tracks the integral of its velocity set-point (MuJoCo's ``intvelocity``: a critically
    damped position servo at ``hz`` on the integrated command, its activation held in the joint's range).
    Why not a plain velocity servo: against gravity it settles at a velocity error of load / gain (the lift
    sank at 0.5 m/s); an integrating servo holds a load, as the Stretch's stepper drives do."""
    a = spec.add_actuator(name=name, target=target)
    a.trntype = mj.mjtTrn.mjTRN_JOINT
    w = 2 * math.pi * hz
    a.set_to_intvelocity(kp=mass * w * w, kv=2 * mass * w)
    a.actlimited = mj.mjtLimited.mjLIMITED_TRUE
    # soft limits just inside the joint's stops (as stretch_body keeps its motions): held at a stop, the soft
    # joint limit let the arm sit at d = -1e-6, putting a held object behind the base origin, and its
    # bearing flipped between 0 and pi every few steps (demo2 re-armed its extend trigger 140 times)
    a.actrange = [rng[0] + SOFT_LIMIT, rng[1] - SOFT_LIMIT]
    a.forcelimited = mj.mjtLimited.mjLIMITED_TRUE
    a.forcerange = [-force, force]
    return a


def _robot_spec(mj, limits: StretchLimits, cfg: MujocoConfig):
    """The URDF plus the base's, lift's, reach's and gripper's control joints and the coupling equalities."""
    spec = mj.MjSpec.from_string(_urdf_text(urdf_path()))
    spec.option.timestep = cfg.timestep
    spec.option.integrator = mj.mjtIntegrator.mjINT_IMPLICITFAST
    for g in spec.geoms:  # the URDF's hulls: the arm reaches over everything (contact classes above)
        g.contype = g.conaffinity = 0
    base = spec.body("base_link")
    slide, hinge = mj.mjtJoint.mjJNT_SLIDE, mj.mjtJoint.mjJNT_HINGE
    base.add_joint(name="base_x", type=slide, axis=[1, 0, 0])
    base.add_joint(name="base_y", type=slide, axis=[0, 1, 0])
    base.add_joint(name="base_yaw", type=hinge, axis=[0, 0, 1])
    _geom(base, mj, mj.mjtGeom.mjGEOM_CYLINDER, [limits.base_radius, 0.15, 0], [0, 0, 0.16], _BASE,
          (0.2, 0.2, 0.25, 0.3), name="retask_base")
    base.add_site(name="retask_drive", pos=[0, 0, 0.05])
    lim = mj.mjtLimited.mjLIMITED_TRUE
    carriage = base.add_body(name="retask_carriage", mass=0.05, inertia=[1e-4, 1e-4, 1e-4])
    carriage.add_joint(name="retask_lift", type=slide, axis=[0, 0, 1], range=[limits.z_min, limits.z_max],
                       limited=lim)
    tip = carriage.add_body(name="retask_tip", mass=0.05, inertia=[1e-4, 1e-4, 1e-4])
    tip.add_joint(name="retask_reach", type=slide, axis=[0, -1, 0], range=[limits.d_min, limits.d_max],
                  limited=lim)
    tip.add_site(name="retask_tip_site", size=[0.01, 0.01, 0.01])
    fingers = tip.add_body(name="retask_fingers", mass=0.02, inertia=[1e-5, 1e-5, 1e-5])
    fingers.add_joint(name="retask_grip", type=slide, axis=[1, 0, 0],
                      range=[limits.beta_min / 100, limits.beta_max / 100], limited=lim)
    eq = mj.mjtEq.mjEQ_JOINT
    # Why stiff (the shortest time constant MuJoCo keeps at this timestep): at the default 0.02 s the
    # URDF's lift hung 2 cm below its control joint under its 3.85 kg
    stiff = [2 * cfg.timestep, 1.0]
    spec.add_equality(type=eq, name1="joint_lift", name2="retask_lift", data=_poly(0, 1), solref=stiff)
    share = 0.13 / max(limits.d_max, 1e-6)
    for j in ARM_JOINTS:
        spec.add_equality(type=eq, name1=j, name2="retask_reach", data=_poly(0, share), solref=stiff)
    for j in HELD_JOINTS:
        spec.add_equality(type=eq, name1=j, data=_poly(0, 0), solref=stiff)
    for j in FINGERS:
        spec.joint(j).limited = mj.mjtLimited.mjLIMITED_FALSE
        spec.add_equality(type=eq, name1=j, name2="retask_grip", data=_poly(-0.1, 3.0), solref=stiff)
    return spec


def _add_entities(spec, mj, arena, entities: Iterable[EntitySpec], walls: Iterable[Wall]) -> None:
    """Floor, walls, and one body per entity (see the module docstring's contact classes)."""
    w, h = arena
    wb = spec.worldbody
    G = mj.mjtGeom
    _geom(wb, mj, G.mjGEOM_PLANE, [w, h, 0.1], [w / 2, h / 2, 0], _ITEM, (0.9, 0.9, 0.9, 1), name="floor",
          friction=[1.0, 0.005, 0.0001])
    for i, wall in enumerate(arena_walls(arena) + tuple(walls)):
        (ax, ay), (bx, by) = wall.a, wall.b
        ln = math.hypot(bx - ax, by - ay)
        g = _geom(wb, mj, G.mjGEOM_BOX, [ln / 2 + wall.thickness / 2, wall.thickness / 2, 0.5],
                  [(ax + bx) / 2, (ay + by) / 2, 0.5], _BASE | _ITEM, (0.5, 0.5, 0.5, 1), name=f"wall{i}")
        g.quat = [math.cos(math.atan2(by - ay, bx - ax) / 2), 0, 0, math.sin(math.atan2(by - ay, bx - ax) / 2)]
    for e in entities:
        if e.kind == "object":
            stand = wb.add_body(name=f"stand:{e.name}", mocap=True, pos=[e.x, e.y, 0])
            if e.z > 0:
                _geom(stand, mj, G.mjGEOM_CYLINDER, [e.radius * 1.2, e.z / 2, 0], [0, 0, e.z / 2], _ITEM,
                      (0.8, 0.8, 0.7, 1), name=f"stand:{e.name}")
            body = wb.add_body(name=e.name, pos=[e.x, e.y, e.z + e.radius])
            body.add_freejoint(name=f"free:{e.name}")
            _geom(body, mj, G.mjGEOM_CYLINDER, [e.radius, e.radius, 0], [0, 0, 0], _ITEM, (0.8, 0.2, 0.2, 1),
                  name=e.name, mass=_OBJECT_MASS)
        else:
            body = wb.add_body(name=e.name, mocap=True, pos=[e.x, e.y, 0])
            if e.kind == "depot":
                top = max(e.z, 0.01)
                _geom(body, mj, G.mjGEOM_CYLINDER, [e.radius, top / 2, 0], [0, 0, top / 2], _ITEM,
                      (0.3, 0.5, 0.8, 1), name=e.name)
            else:  # cone or peer: an obstacle of the base (a peer only while stale, ``set_peer``)
                hh = (e.height or 0.45) / 2
                bits = 0 if e.kind == PEER else _BASE | _ITEM
                _geom(body, mj, G.mjGEOM_CYLINDER, [e.radius, hh, 0], [0, 0, hh], bits, (1, 0.5, 0, 1),
                      name=e.name)


def build_model(arena, entities: Iterable[EntitySpec], walls: Iterable[Wall], limits: StretchLimits,
                cfg: MujocoConfig = DEFAULT_CONFIG):
    """(mujoco, MjModel) of the lab: the robot (``_robot_spec``), the entities, the actuators.

    Compiled twice: once to read the inertia each servo drives (the joint-space mass matrix's diagonal at
    the start), then with the servos' gains (inertia / tau) and force limits set from it."""
    mj = _mujoco()
    entities = tuple(entities)
    try:
        spec = _robot_spec(mj, limits, cfg)
        _add_entities(spec, mj, arena, entities, walls)
        m0 = spec.compile()
    except (ValueError, RuntimeError, KeyError) as e:
        raise RetaskError(f"the MuJoCo model of the Stretch does not compile: {e} "
                          f"(URDF {urdf_path()}; check hello-robot-stretch-urdf and mujoco versions)",
                          kind="backend") from None
    d0 = mj.MjData(m0)
    mj.mj_forward(m0, d0)
    full = np.zeros((m0.nv, m0.nv))
    mj.mj_fullM(m0, d0, full)

    def inertia(joint: str) -> float:
        return float(full[m0.joint(joint).dofadr[0], m0.joint(joint).dofadr[0]])

    mass = inertia("base_x")
    tau = cfg.servo_tau
    weight = mass * 9.81
    site = mj.mjtTrn.mjTRN_SITE
    _servo(spec, mj, "drive", "retask_drive", mass / tau, mass * limits.base_accel, site, [1, 0, 0, 0, 0, 0])
    _servo(spec, mj, "no_slip", "retask_drive", mass / tau, cfg.friction * weight, site, [0, 1, 0, 0, 0, 0])
    iz = inertia("base_yaw")
    _servo(spec, mj, "turn", "base_yaw", iz / tau, iz * limits.base_accel / (limits.track / 2))
    for j in ("joint_right_wheel", "joint_left_wheel"):
        iw = inertia(j)
        _servo(spec, mj, j, j, iw / tau, 10.0, ctrl=100.0)
    lift_m = m0.body_subtreemass[m0.body("link_lift").id] + inertia("retask_lift")
    hz = cfg.joint_hz
    _joint_servo(spec, mj, "lift", "retask_lift", lift_m, lift_m * (9.81 + cfg.lift_accel), hz,
                 (limits.z_min, limits.z_max))
    arm_m = m0.body_subtreemass[m0.body("link_arm_l3").id] + inertia("retask_reach")
    _joint_servo(spec, mj, "reach", "retask_reach", arm_m, arm_m * cfg.arm_accel + 5.0, hz,
                 (limits.d_min, limits.d_max))
    _joint_servo(spec, mj, "grip", "retask_grip", 0.05, 20.0, hz, (limits.beta_min / 100, limits.beta_max / 100))
    for e in entities:
        if e.kind == "object":
            spec.add_equality(type=mj.mjtEq.mjEQ_WELD, name=f"grasp:{e.name}", name1="retask_tip", name2=e.name,
                              active=False, objtype=mj.mjtObj.mjOBJ_BODY, solref=[2 * cfg.timestep, 1.0])
    try:
        return mj, spec.compile(), mass
    except (ValueError, RuntimeError) as e:
        raise RetaskError(f"the MuJoCo model of the Stretch does not compile: {e}", kind="backend") from None


class MujocoWorld:
    """One lab in MuJoCo: ``sim2d.robot.interface.RobotBackend`` for the 3-D Stretch (see the module docstring).
    Not thread-safe on its own (the Session holds the lock); ``halt`` is polled at every physics step."""

    name = "mujoco"

    def __init__(
        self,
        arena: tuple[float, float],
        robot: RobotStart,
        entities: Iterable[EntitySpec] = (),
        walls: Iterable[Wall] = (),
        *,
        limits: StretchLimits = DEFAULT_LIMITS,
        dt: float = 0.05,
        accel_limit: bool = False,
        halt: threading.Event | None = None,
        config: MujocoConfig = DEFAULT_CONFIG,
    ):
        if not (math.isfinite(dt) and dt > 0):
            raise RetaskError(f"dt must be a positive number of seconds, got {dt!r}")
        self.arena = (float(arena[0]), float(arena[1]))
        self.limits = limits
        self.dt = float(dt)
        self.accel_limit = accel_limit
        self.halt = halt
        self.walls = tuple(walls)
        self.config = config
        entities = tuple(entities)
        self.entities_: dict[str, Entity] = {}
        for e in entities:
            if e.kind not in KINDS and e.kind != PEER:
                raise RetaskError(f"entity {e.name!r}: unknown kind {e.kind!r} (expected one of {', '.join(KINDS)})")
            if e.name in self.entities_ or e.name == "robot":
                raise RetaskError(f"entity {e.name!r} defined twice")
            ent = Entity(e, float(e.x), float(e.y), float(e.z))
            if e.kind != PEER:
                self._check_place(ent, ent.x, ent.y)
            self.entities_[e.name] = ent
        mj, m, self._mass = build_model(self.arena, entities, self.walls, limits, config)
        self._mj, self.model = mj, m
        self.data = mj.MjData(m)
        self.substeps = max(1, int(round(self.dt / m.opt.timestep)))
        self._index()
        self._robot_start = robot
        self.reset()

    # ------------------------------------------------------------ set-up

    def _index(self) -> None:
        m = self.model
        q = lambda j: int(m.joint(j).qposadr[0])  # noqa: E731
        v = lambda j: int(m.joint(j).dofadr[0])  # noqa: E731
        self._q = {j: q(j) for j in ("base_x", "base_y", "base_yaw", "retask_lift", "retask_reach", "retask_grip")}
        self._v = {j: v(j) for j in self._q}
        self._act = {m.actuator(i).name: i for i in range(m.nu)}
        self._ctrl_index = tuple(self._act[a] for a in ("drive", "no_slip", "turn", "joint_right_wheel",
                                                         "joint_left_wheel", "lift", "reach", "grip"))
        self._base_geom = m.geom("retask_base").id
        self._tip_body = m.body("retask_tip").id
        self._wheel_r = float(m.geom_size[m.body_geomadr[m.body("link_right_wheel").id]][0]) or 0.0508
        kinds = {}
        for i in range(m.ngeom):
            nm = m.geom(i).name
            if nm.startswith("wall"):
                kinds[i] = "wall"
            elif nm in self.entities_ and self.entities_[nm].kind in ("cone", PEER):
                kinds[i] = self.entities_[nm].kind
        self._obstacle_kind = kinds
        self._depot_geom = {m.geom(n).id: n for n, e in self.entities_.items() if e.kind == "depot"}
        self._floor_geoms = {m.geom("floor").id} | {m.geom(f"stand:{n}").id for n, e in self.entities_.items()
                                                    if e.kind == "object" and e.spec.z > 0}
        self._obj_qpos = {n: int(m.joint(f"free:{n}").qposadr[0]) for n, e in self.entities_.items()
                          if e.kind == "object"}
        self._obj_dof = {n: int(m.joint(f"free:{n}").dofadr[0]) for n in self._obj_qpos}
        self._obj_geom = {n: m.geom(n).id for n in self._obj_qpos}
        self._weld = {n: m.equality(f"grasp:{n}").id for n in self._obj_qpos}
        self._mocap = {n: int(m.body_mocapid[m.body(n).id]) for n, e in self.entities_.items() if e.kind != "object"}
        self._stand = {n: int(m.body_mocapid[m.body(f"stand:{n}").id]) for n in self._obj_qpos}
        self._peer_obstacle: dict[str, bool] = {n: False for n, e in self.entities_.items() if e.kind == PEER}
        self._links = tuple((n, m.body(n).id) for n in LINK_FRAMES)

    def _check_place(self, e: Entity, x: float, y: float) -> None:
        if not (math.isfinite(x) and math.isfinite(y)):
            raise RetaskError(f"{e.name}: position must be finite numbers, got ({x!r}, {y!r})")
        w, h = self.arena
        if not (e.radius <= x <= w - e.radius and e.radius <= y <= h - e.radius):
            raise RetaskError(f"{e.name}: ({x:g}, {y:g}) is outside the arena 0..{w:g} x 0..{h:g} m")
        for wall in self.walls:
            if seg_point_dist(wall.a, wall.b, (x, y)) < e.radius + wall.thickness / 2:
                raise RetaskError(f"{e.name}: ({x:g}, {y:g}) is inside the wall {wall.a}-{wall.b}")

    def _check_start(self, r: RobotStart) -> None:
        rad = self.limits.base_radius
        w, h = self.arena
        x, y = float(r.x), float(r.y)
        if not (rad <= x <= w - rad and rad <= y <= h - rad):
            raise RetaskError(f"robot start ({x:g}, {y:g}) is outside the arena {w:g} x {h:g} m")
        for wall in self.walls:
            if seg_point_dist(wall.a, wall.b, (x, y)) < rad + wall.thickness / 2:
                raise RetaskError(f"robot start ({x:g}, {y:g}) overlaps a wall {wall.a}-{wall.b}")
        for e in self.entities_.values():
            if e.kind == "cone" and math.hypot(e.x - x, e.y - y) < rad + e.radius:
                raise RetaskError(f"robot start ({x:g}, {y:g}) overlaps cone {e.name!r}")

    def reset(self, robot: RobotStart | None = None, entities: Mapping[str, Entity] | None = None) -> None:
        """Back to a start: robot pose and joints, entity positions (from a scenario: a fresh world)."""
        r = robot or self._robot_start
        self._check_start(r)
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        L = self.limits
        self.t = 0.0
        self.contacts = {"wall": 0, "cone": 0}
        self.in_contact: set[str] = set()
        self.held: str | None = None
        self.last_event: str | None = None
        self._falling: set[str] = set()
        self._cmd = np.zeros(6)
        self._vw = (0.0, 0.0)
        self._wheels = [0.0, 0.0]
        self._slip = 0.0  # m the base slid sideways (integrated lateral speed)
        self._lag = 0.0  # m the base is behind its command over the last step
        self._lag_max = 0.0
        self._slip_step = 0.0
        q = self._q
        d.qpos[q["base_x"]], d.qpos[q["base_y"]] = float(r.x), float(r.y)
        d.qpos[q["base_yaw"]] = float(r.theta) - YAW_OFFSET
        d.qpos[q["retask_lift"]] = min(L.z_max, max(L.z_min, float(r.z)))
        d.qpos[q["retask_reach"]] = min(L.d_max, max(L.d_min, float(r.d)))
        d.qpos[q["retask_grip"]] = min(L.beta_max, max(L.beta_min, float(r.beta))) / 100
        for i in self._weld.values():
            d.eq_active[i] = 0
        for g in self._obj_geom.values():
            m.geom_contype[g] = m.geom_conaffinity[g] = _ITEM
        for a, j in (("lift", "retask_lift"), ("reach", "retask_reach"), ("grip", "retask_grip")):
            d.act[int(m.actuator_actadr[self._act[a]])] = d.qpos[q[j]]  # the servos hold the start
        src = entities or {}
        for name, e in self.entities_.items():
            s = src.get(name)
            e.x, e.y = (s.x, s.y) if s is not None else (e.spec.x, e.spec.y)
            e.z = s.z if s is not None else e.spec.z
            e.placed_on = s.placed_on if s is not None else None
            e.held = False
            self._place(name, e.x, e.y, e.z)
        mj.mj_forward(m, d)
        self._couple()
        mj.mj_forward(m, d)
        self._read_entities()

    def _couple(self) -> None:
        """Put the URDF's joints where the equality constraints want them (so a start does not spring)."""
        m, d = self.model, self.data
        lift, reach = d.qpos[self._q["retask_lift"]], d.qpos[self._q["retask_reach"]]
        d.qpos[int(m.joint("joint_lift").qposadr[0])] = lift
        for j in ARM_JOINTS:
            d.qpos[int(m.joint(j).qposadr[0])] = reach * 0.13 / max(self.limits.d_max, 1e-6)
        for j in FINGERS:
            d.qpos[int(m.joint(j).qposadr[0])] = -0.1 + 3.0 * d.qpos[self._q["retask_grip"]]

    def _place(self, name: str, x: float, y: float, z: float) -> None:
        """Put an entity's body at (x, y) (an object at rest at grasp height z, on its stand)."""
        d = self.data
        kind = self.entities_[name].kind
        if kind == "object":
            a = self._obj_qpos[name]
            d.qpos[a:a + 7] = [x, y, z + self.entities_[name].radius, 1, 0, 0, 0]
            b = self._obj_dof[name]
            d.qvel[b:b + 6] = 0.0
            d.mocap_pos[self._stand[name]] = [x, y, 0.0]
        else:
            d.mocap_pos[self._mocap[name]] = [x, y, 0.0]

    # ------------------------------------------------------------ stepping

    def step(self, u) -> None:
        """Apply u = [vx, vy, omega, vd, vz, vbeta] for one control period ``dt`` (u = 0 while halted).

        The base's (vx, vy, omega) becomes a unicycle command (v, w) with the pymunk world's feedback
        linearisation (``sim2d.robot.stretch.wheel_command``, recomputed at every physics step from the measured
        heading); (v, w) and the joint rates are the servos' set-points; the servos' force limits and the
        robot's inertia decide what happens."""
        u = np.asarray(u, dtype=float)
        if u.shape != (6,):
            raise RetaskError(f"control must have 6 components, got shape {u.shape}", kind="runstop")
        if not np.all(np.isfinite(u)):
            self._hold_still()
            raise RetaskError(f"runstop: non-finite control {u.tolist()}", kind="runstop")
        halt = self.halt
        if halt is not None and halt.is_set():
            u = _STILL
        mj, m, d = self._mj, self.model, self.data
        L = self.limits
        h = m.opt.timestep
        vx, vy, om = float(u[0]), float(u[1]), float(u[2])
        vd, vz, vb = clip_joint_rates(u, L)
        ctrl = d.ctrl
        a_drive, a_slip, a_turn, a_right, a_left, a_lift, a_reach, a_grip = self._ctrl_index
        half = L.track / 2
        dw = L.base_accel * h
        beta0 = self.beta
        x0, y0, th0 = self._pose()
        cmd_x, cmd_y, cmd_th = x0, y0, th0  # where the command alone would take the base
        slip = 0.0
        qyaw = self._q["base_yaw"]
        vbx, vby = self._v["base_x"], self._v["base_y"]
        for _ in range(self.substeps):
            if halt is not None and u is not _STILL and halt.is_set():  # engaged mid-step: still from here on
                u = _STILL
                vx = vy = om = vd = vz = vb = 0.0
            th = float(d.qpos[qyaw]) + YAW_OFFSET
            v, w = wheel_command(th, vx, vy, om, L)
            if self.accel_limit:
                wl, wr = self._wheels
                wl += min(dw, max(-dw, v - w * half - wl))
                wr += min(dw, max(-dw, v + w * half - wr))
                self._wheels[0], self._wheels[1] = wl, wr
                v, w = (wl + wr) / 2, (wr - wl) / L.track
            self._vw = (v, w)
            ctrl[a_drive] = -v  # the URDF's forward is the model's backward (YAW_OFFSET)
            ctrl[a_slip] = 0.0
            ctrl[a_turn] = w
            # rim speeds (the URDF's right wheel is the model's left: the base is turned round)
            ctrl[a_right] = -(v - w * half) / self._wheel_r
            ctrl[a_left] = -(v + w * half) / self._wheel_r
            ctrl[a_lift] = vz
            ctrl[a_reach] = vd
            ctrl[a_grip] = vb / 100.0
            mj.mj_step(m, d)
            cmd_x += h * v * math.cos(cmd_th)
            cmd_y += h * v * math.sin(cmd_th)
            cmd_th += h * w
            th = float(d.qpos[qyaw]) + YAW_OFFSET
            slip += h * abs(-math.sin(th) * d.qvel[vbx] + math.cos(th) * d.qvel[vby])
        self.t += self.dt
        self._cmd[:] = u
        x1, y1, _ = self._pose()
        self._lag = math.hypot(cmd_x - x1, cmd_y - y1)
        self._lag_max = max(self._lag_max, self._lag)
        self._slip_step = slip
        self._slip += slip
        self._read_entities()
        self._contacts()
        self._gripper(beta0)
        self._check_state()

    def _hold_still(self) -> None:
        self._vw = (0.0, 0.0)
        self._wheels = [0.0, 0.0]
        self.data.ctrl[:] = 0.0

    def _pose(self) -> tuple[float, float, float]:
        q, qp = self._q, self.data.qpos
        return float(qp[q["base_x"]]), float(qp[q["base_y"]]), float(qp[q["base_yaw"]]) + YAW_OFFSET

    @property
    def beta(self) -> float:
        return float(self.data.qpos[self._q["retask_grip"]]) * 100.0

    def _read_entities(self) -> None:
        """Entities from the simulation: an object's (x, y) and z = the bottom of its body (its grasp height
        on its stand, the top it rests on, the tip's height while held)."""
        d = self.data
        for name, a in self._obj_qpos.items():
            e = self.entities_[name]
            e.x, e.y = float(d.qpos[a]), float(d.qpos[a + 1])
            e.z = float(d.qpos[a + 2]) - e.radius

    def _contacts(self) -> None:
        """Which obstacle kinds the base touches now; a kind newly touched counts one contact begun."""
        d = self.data
        base, kinds = self._base_geom, self._obstacle_kind
        now = set()
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            other = g2 if g1 == base else g1 if g2 == base else None
            if other is not None and other in kinds:
                now.add(kinds[other])
        for k in now - self.in_contact:
            self.contacts[k] = self.contacts.get(k, 0) + 1
        self.in_contact = now
        if self._falling:
            self._settle()

    def _settle(self) -> None:
        """A released object that has come to rest is placed on what it touches (a depot, else the floor)."""
        d = self.data
        for name in list(self._falling):
            b = self._obj_dof[name]
            if float(np.linalg.norm(d.qvel[b:b + 3])) > _SETTLED:
                continue
            g = self._obj_geom[name]
            on = None
            for i in range(d.ncon):
                c = d.contact[i]
                g1, g2 = int(c.geom1), int(c.geom2)
                other = g2 if g1 == g else g1 if g2 == g else None
                if other is None:
                    continue
                if other in self._depot_geom:
                    on = self._depot_geom[other]
                    break
                if other in self._floor_geoms:
                    on = "floor"
            if on is not None:
                self.entities_[name].placed_on = on
                self._falling.discard(name)

    def _gripper(self, beta0: float) -> None:
        """The grasp constraint: a weld on closure within the grasp tolerances, released on opening."""
        L = self.limits
        self.last_event = None
        beta = self.beta
        if self.held is None and beta0 >= L.grasp_beta > beta:
            tx, ty, tz = self.tip()
            best, bd = None, math.inf
            for e in self.entities_.values():
                if e.kind != "object":
                    continue
                pd = math.hypot(e.x - tx, e.y - ty)
                if pd <= L.grasp_planar_tol and abs(e.z - tz) <= L.grasp_z_tol and pd < bd:
                    best, bd = e, pd
            if best is not None:
                self._weld_on(best)
                self.last_event = f"grasp {best.name}"
            else:
                objs = [(math.hypot(e.x - tx, e.y - ty), e.name) for e in self.entities_.values() if e.kind == "object"]
                near = f" (nearest: {min(objs)[1]}, {min(objs)[0]:.2f} m from the tip)" if objs else ""
                self.last_event = f"grasp-empty: the gripper closed on nothing{near}"
        elif self.held is not None and beta0 <= L.release_beta < beta:
            e = self.entities_[self.held]
            self.data.eq_active[self._weld[e.name]] = 0
            g = self._obj_geom[e.name]
            self.model.geom_contype[g] = self.model.geom_conaffinity[g] = _ITEM
            e.held = False
            self.held = None
            self._falling.add(e.name)
            self.last_event = f"release {e.name}"

    def _weld_on(self, e: Entity) -> None:
        """Weld object ``e`` to the tip: its body's centre one radius above the tip, upright."""
        m, d = self.model, self.data
        i = self._weld[e.name]
        # weld data: anchor (3), relative position of body2 in body1's frame (3), relative quaternion (4), torque
        m.eq_data[i, :10] = [0, 0, 0, 0, 0, e.radius, 1, 0, 0, 0]
        m.eq_data[i, 10] = 1.0
        d.eq_active[i] = 1
        g = self._obj_geom[e.name]
        m.geom_contype[g] = m.geom_conaffinity[g] = 0  # held, it is part of the arm (no contacts, see above)
        e.held = True
        e.placed_on = None
        self._falling.discard(e.name)
        self.held = e.name

    def _check_state(self) -> None:
        x, y, th = self._pose()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            self._hold_still()
            raise RetaskError(f"runstop: non-finite base state ({x}, {y}, {th})", kind="runstop")
        w, h = self.arena
        tol = _OUTSIDE_TOL
        if not (-tol <= x <= w + tol and -tol <= y <= h + tol):
            self._hold_still()
            raise RetaskError(f"runstop: base ({x:.3f}, {y:.3f}) left the arena {w:g} x {h:g} m", kind="runstop")

    # ------------------------------------------------------------ queries

    def state(self) -> np.ndarray:
        """Robot state ``[x, y, theta, d, z, beta]`` measured in the simulation (sim2d.robot.stretch units)."""
        x, y, th = self._pose()
        q, qp = self._q, self.data.qpos
        return np.array([x, y, th, qp[q["retask_reach"]], qp[q["retask_lift"]], qp[q["retask_grip"]] * 100.0])

    def tip(self) -> tuple[float, float, float]:
        x, y, th = self._pose()
        q, qp = self._q, self.data.qpos
        ax, ay = arm_direction(th)
        dd = float(qp[q["retask_reach"]])
        return x + dd * ax, y + dd * ay, float(qp[q["retask_lift"]])

    @property
    def halted(self) -> bool:
        return self.halt is not None and self.halt.is_set()

    def commanded(self) -> np.ndarray:
        return _STILL if self.halted else self._cmd

    def unicycle(self) -> tuple[float, float]:
        """The (v, w) set-point of the last physics step; (0, 0) while halted."""
        if self.halted and not self.accel_limit:
            return 0.0, 0.0
        return self._vw

    def wheel_speeds(self) -> tuple[float, float]:
        v, w = self.unicycle()
        return wheel_speeds(v, w, self.limits)

    def base_speed(self) -> float:
        """The base's measured planar speed (m/s)."""
        d = self.data
        return math.hypot(float(d.qvel[self._v["base_x"]]), float(d.qvel[self._v["base_y"]]))

    def physics(self) -> dict:
        """What MuJoCo measured beyond the state: slip (m the base slid sideways, in all and in the last
        step), the base's lag behind its command (m, the last step's and the largest), its speed, and the
        obstacle kinds it touches now."""
        return {
            "slip_m": float(self._slip),
            "slip_step_m": float(self._slip_step),
            "base_lag_m": self._lag,
            "base_lag_max_m": self._lag_max,
            "base_speed_mps": self.base_speed(),
            "blocked_by": sorted(self.in_contact),
        }

    def frames(self) -> tuple[Frame, ...]:
        """The URDF's moving links (``LINK_FRAMES``) in the world, as the simulation has them now: the
        log's /tf draws the real lift, telescope, wrist, fingers and wheels (``urdf/<link>``)."""
        d = self.data
        self._mj.mj_kinematics(self.model, d)  # Why: after mj_step xpos is the step's start (one physics step old)
        return tuple(Frame("world", f"urdf/{name}", tuple(map(float, d.xpos[i])), tuple(map(float, d.xquat[i])))
                     for name, i in self._links)

    def entities(self) -> dict[str, dict]:
        return {name: e.as_dict() for name, e in self.entities_.items()}

    def entity(self, name: str) -> Entity:
        try:
            return self.entities_[name]
        except KeyError:
            raise RetaskError(f"unknown entity {name!r} (known: {', '.join(self.entities_) or 'none'})") from None

    def env_filler(self, layout: Iterable[tuple[str, str]]):
        return env_filler(self.entities_, layout)

    # ------------------------------------------------------------ edits while running

    def move(self, name: str, x: float, y: float) -> None:
        """Move an entity (a depot carries what rests on it). Refuses bad places, as the pymunk world does."""
        if name == "robot":
            raise RetaskError("the robot cannot be moved; reset the session with another start instead")
        e = self.entity(name)
        if e.kind == PEER:
            raise RetaskError(f"{name} is another robot of the fleet; its position comes from that robot")
        try:
            x, y = float(x), float(y)
        except (TypeError, ValueError):
            raise RetaskError(f"{name}: position must be numbers, got ({x!r}, {y!r})") from None
        self._check_place(e, x, y)
        if e.held:
            raise RetaskError(f"{name} is held by the gripper; open the gripper first")
        if e.kind == "cone":
            rx, ry, _ = self._pose()
            if math.hypot(rx - x, ry - y) < self.limits.base_radius + e.radius:
                raise RetaskError(f"{name}: ({x:g}, {y:g}) overlaps the robot")
        dx, dy = x - e.x, y - e.y
        d = self.data
        if e.kind == "object":
            a = self._obj_qpos[name]
            d.qpos[a], d.qpos[a + 1] = x, y
            d.qvel[self._obj_dof[name]:self._obj_dof[name] + 6] = 0.0
            d.mocap_pos[self._stand[name]] = [x, y, 0.0]
        else:
            d.mocap_pos[self._mocap[name]] = [x, y, 0.0]
        e.x, e.y = x, y
        if e.kind == "depot":
            for o in self.entities_.values():
                if o.placed_on == name and o.kind == "object":
                    a = self._obj_qpos[o.name]
                    d.qpos[a] += dx
                    d.qpos[a + 1] += dy
                    o.x += dx
                    o.y += dy
        self._mj.mj_forward(self.model, d)

    def set_peer(self, name: str, x: float, y: float, *, obstacle: bool) -> bool:
        """Place peer robot ``name`` at (x, y); ``obstacle`` makes its body collide with the base (see
        ``sim2d.robot.pymunk_lab.World.set_peer`` for why only when stale, and never while it overlaps the base)."""
        e = self.entity(name)
        if e.kind != PEER:
            raise RetaskError(f"{name} is not a peer robot")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise RetaskError(f"{name}: peer position must be finite, got ({x!r}, {y!r})")
        e.x, e.y = float(x), float(y)
        rx, ry, _ = self._pose()
        if obstacle and math.hypot(rx - e.x, ry - e.y) < self.limits.base_radius + e.radius:
            obstacle = False
        self.data.mocap_pos[self._mocap[name]] = [e.x, e.y, 0.0]
        g = self.model.geom(name).id
        bits = _BASE | _ITEM if obstacle else 0
        self.model.geom_contype[g] = self.model.geom_conaffinity[g] = bits
        self._peer_obstacle[name] = obstacle
        return obstacle
