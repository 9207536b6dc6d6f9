"""The run in 3-D for Foxglove: the robot's frames and the lab as Foxglove's well-known protobuf schemas.

Why: the log's JSON channels (``retask.State``, ...) plot in Foxglove but draw nothing in its 3-D panel,
which understands only its own schemas. This module writes two protobuf channels into the same MCAP file,
beside the JSON ones, with the schemas of ``foxglove-schemas-protobuf`` (Foxglove's published package, not
hand-copied definitions):

    /tf     foxglove.FrameTransforms  world -> base_link (x, y, theta), base_link -> lift (0, 0, z),
                                      lift -> gripper (0, d, 0): the arm extends sideways (theta + pi/2)
    /scene  foxglove.SceneUpdate      floor and walls; each entity (object sphere, depot table, cone) at its
                                      position; the robot's base, arm and fingers in its frames; for each
                                      barrier row of the step whose predicate is a planar distance
                                      (``dist(E) < r``, ``dist(px, py) > r``, or a let for one) the region
                                      h >= 0 as a disc (grey: the goal of a reach; red: a keep-out) and the
                                      barrier ring h = gamma(t), the current safe set's edge (green / amber /
                                      red by the obligation's slack)

Every ``/scene`` message is the whole scene (Foxglove shows the latest message of a topic after a seek), and
ids that vanish are deleted. Both are written every ``period`` seconds of sim time (10 Hz by default) so
logs stay small; timestamps are the messages' log times, so Foxglove finds each frame at each entity's time.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.schema import build_file_descriptor_set

from core import ast as A
from core.parse import resolved_lets
from core.runtime import StepResult
from core.vocabulary import Vocabulary
from sim2d.robot.scenario import Scenario
from sim2d.task import rings
from sim2d.task.rings import rgba

TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
WORLD, BASE, LIFT, GRIPPER = "world", "base_link", "lift", "gripper"
PERIOD_S = 0.1
"""Sim seconds between two scene messages (10 Hz: a 100 s run adds ~1000 of each)."""
RING_SEGMENTS = 32
"""Points of a ring (a ring is ~1 KB of a scene message; the discs are one primitive each)."""
_UNIT = tuple((math.cos(2 * math.pi * k / RING_SEGMENTS), math.sin(2 * math.pi * k / RING_SEGMENTS))
              for k in range(RING_SEGMENTS))

GREY = rgba(rings.GREY)
GOAL = rgba(rings.GREY, 0.25)
KEEP_OUT = rgba(rings.RED, 0.25)
PALETTE = {
    "object": [(0.82, 0.16, 0.16, 1.0), (0.16, 0.35, 0.82, 1.0), (0.59, 0.24, 0.78, 1.0)],
    "depot": [(0.59, 0.43, 0.24, 1.0), (0.43, 0.55, 0.27, 1.0)],
    "cone": [(0.98, 0.47, 0.08, 1.0)],
}


# ---------------------------------------------------------------------------------------------- geometry


# ---------------------------------------------------------------------------------------------- messages


def _ts(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _rgba(c: tuple) -> Color:
    return Color(r=c[0], g=c[1], b=c[2], a=c[3])


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def _tf(stamp: Timestamp, parent: str, child: str, x: float, y: float, z: float, yaw: float = 0.0) -> FrameTransform:
    return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=x, y=y, z=z),
                          rotation=Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def frame_transforms(stamp: Timestamp, x) -> FrameTransforms:
    """The robot's frames for a state vector ``[x, y, theta, d, z, beta]``."""
    px, py, th, d, z = (float(v) for v in x[:5])
    return FrameTransforms(transforms=[
        _tf(stamp, WORLD, BASE, px, py, 0.0, th),
        _tf(stamp, BASE, LIFT, 0.0, 0.0, z),
        _tf(stamp, LIFT, GRIPPER, 0.0, d, 0.0),
    ])


def _ring(line: LinePrimitive, cx: float, cy: float, r: float, z: float, colour: tuple, thickness: float) -> None:
    line.type, line.thickness, line.scale_invariant = LinePrimitive.LINE_LOOP, thickness, True
    line.pose.orientation.w = 1.0
    line.color.CopyFrom(_rgba(colour))
    add = line.points.add  # (filling in place: ~10x faster than building Point3s and copying them in)
    for u, v in _UNIT:
        add(x=cx + r * u, y=cy + r * v, z=z)


def _label(text: str, x: float, y: float, z: float) -> TextPrimitive:
    return TextPrimitive(pose=_pose(x, y, z), billboard=True, font_size=14.0, scale_invariant=True,
                         color=_rgba((1.0, 1.0, 1.0, 1.0)), text=text)


_DARK, _YELLOW, _STEEL = (0.27, 0.27, 0.31, 1.0), (0.94, 0.78, 0.16, 1.0), (0.75, 0.75, 0.78, 1.0)


def _robot_base() -> SceneEntity:
    """Base, heading mark and mast, in base_link (frame-locked: they move with /tf)."""
    return SceneEntity(frame_id=BASE, id="robot/base", frame_locked=True,
                       cylinders=[CylinderPrimitive(pose=_pose(z=0.125), size=Vector3(x=0.34, y=0.34, z=0.25),
                                                    bottom_scale=1.0, top_scale=1.0, color=_rgba(_DARK))],
                       cubes=[CubePrimitive(pose=_pose(0.15, 0, 0.26), size=Vector3(x=0.05, y=0.12, z=0.02),
                                            color=_rgba(_YELLOW)),
                              CubePrimitive(pose=_pose(-0.07, 0, 0.8), size=Vector3(x=0.06, y=0.06, z=1.1),
                                            color=_rgba(_DARK))])


def _robot_arm(d: float) -> SceneEntity:
    """The arm from the mast out to the gripper, d m sideways, in the lift frame."""
    d = max(0.0, d)
    return SceneEntity(frame_id=LIFT, id="robot/arm", frame_locked=True,
                       cubes=[CubePrimitive(pose=_pose(0, d / 2, 0), size=Vector3(x=0.05, y=max(d, 0.01), z=0.05),
                                            color=_rgba(_STEEL))])


def _robot_gripper(beta: float) -> SceneEntity:
    """Two fingers beta cm apart, in the gripper frame."""
    gap = min(max(0.0, beta), 12.5) / 100.0
    fingers = [CubePrimitive(pose=_pose(0, 0, s * (gap / 2 + 0.01)), size=Vector3(x=0.02, y=0.06, z=0.02),
                             color=_rgba(_YELLOW)) for s in (-1, 1)]
    return SceneEntity(frame_id=GRIPPER, id="robot/gripper", frame_locked=True, cubes=fingers)


def _entity(name: str, kind: str, x: float, y: float, z: float, radius: float, height: float,
            colour: tuple) -> SceneEntity:
    e = SceneEntity(frame_id=WORLD, id=f"entity/{name}")
    if kind == "object":
        e.spheres.append(SpherePrimitive(pose=_pose(x, y, z), size=Vector3(x=2 * radius, y=2 * radius, z=2 * radius),
                                         color=_rgba(colour)))
    else:
        h = max(height, 0.02)
        e.cylinders.append(CylinderPrimitive(pose=_pose(x, y, h / 2), size=Vector3(x=2 * radius, y=2 * radius, z=h),
                                             bottom_scale=1.0, top_scale=0.0 if kind == "cone" else 1.0,
                                             color=_rgba(colour)))
    e.texts.append(_label(name, x, y, max(z, height) + 0.25))
    return e


def _lab(arena: tuple[float, float], walls) -> SceneEntity:
    """The floor and the walls."""
    w, h = arena
    lab = SceneEntity(frame_id=WORLD, id="lab/floor")
    lab.cubes.append(CubePrimitive(pose=_pose(w / 2, h / 2, -0.01), size=Vector3(x=w, y=h, z=0.02),
                                   color=_rgba(rgba(rings.FLOOR))))
    for wall in walls:
        (ax, ay), (bx, by) = wall.a, wall.b
        mid = _pose((ax + bx) / 2, (ay + by) / 2, 0.25, math.atan2(by - ay, bx - ax))
        size = Vector3(x=math.hypot(bx - ax, by - ay) + wall.thickness, y=wall.thickness, z=0.5)
        lab.cubes.append(CubePrimitive(pose=mid, size=size, color=_rgba((0.55, 0.55, 0.58, 1.0))))
    return lab


# ---------------------------------------------------------------------------------------------- writer


class FoxgloveScene:
    """Writes ``/tf`` and ``/scene`` into an open :class:`sim2d.task.mcap_log.McapLog` every ``period`` sim seconds.

    ``write(world, result, spec)`` is called by the Session after each logged step; it returns at once
    between two scene times, so the control loop pays only on the steps that draw.
    """

    def __init__(self, log, scenario: Scenario, period: float = PERIOD_S):
        self.log = log
        self.period = float(period)
        self.vocab: Vocabulary = scenario.vocabulary
        self.arena = scenario.arena
        self.walls = scenario.walls
        self.specs = {e.name: e for e in scenario.entities}
        counts: dict[str, int] = {}
        self.colours: dict[str, tuple] = {}
        for e in scenario.entities:
            pal = PALETTE.get(e.kind, [GREY])
            self.colours[e.name] = pal[counts.get(e.kind, 0) % len(pal)]
            counts[e.kind] = counts.get(e.kind, 0) + 1
        for topic, cls in ((TF_TOPIC, FrameTransforms), (SCENE_TOPIC, SceneUpdate)):
            fds = build_file_descriptor_set(cls).SerializeToString()
            log.add_channel(topic, cls.DESCRIPTOR.full_name, "protobuf", fds, "protobuf")
        self._next: float | None = None
        self._last_t = -math.inf
        self._ids: set[str] = set()
        self._lets_key: object = None
        self._lets: dict[str, A.Expr] = {}
        self._lab, self._base = _lab(self.arena, self.walls), _robot_base()
        self._built: dict[str, tuple[object, SceneEntity]] = {}

    def due(self, t: float) -> bool:
        return self._next is None or t + 1e-9 >= self._next or t < self._last_t  # (a reset goes back in time)

    def write(self, world, result: StepResult, spec: A.Spec) -> bool:
        """Write the frames and the scene of ``world`` now (``world.t``) if one is due; True when written.

        Called right after a step: the robot and the entities are the world's at ``world.t``, the rings
        are the barriers of the step just taken (50 ms earlier), ``spec`` the running spec."""
        t = world.t
        if not self.due(t):
            return False
        self._next, self._last_t = t + self.period, t
        x = world.state()
        stamp = _ts(self.log.log_time_ns(t))
        tf = frame_transforms(stamp, x)
        for f in world.frames():  # the links the backend measures beyond the state (the URDF's, on MuJoCo)
            (px, py, pz), (qw, qx, qy, qz) = f.position, f.wxyz
            tf.transforms.add(timestamp=stamp, parent_frame_id=f.parent, child_frame_id=f.child,
                              translation=Vector3(x=px, y=py, z=pz), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))
        self.log.write_bytes(TF_TOPIC, t, tf.SerializeToString())
        upd = SceneUpdate()
        for e in self._scene(world, x, result, spec):
            m = upd.entities.add()
            m.CopyFrom(e)
            m.timestamp.CopyFrom(stamp)
        ids = {e.id for e in upd.entities}
        for i in sorted(self._ids - ids):
            upd.deletions.add(timestamp=stamp, type=SceneEntityDeletion.MATCHING_ID, id=i)
        self._ids = ids
        self.log.write_bytes(SCENE_TOPIC, t, upd.SerializeToString())
        return True

    def _memo(self, eid: str, key: object, build: Callable[[], SceneEntity]) -> SceneEntity:
        """The entity ``eid`` built again only when ``key`` (what it depends on) changed."""
        hit = self._built.get(eid)
        if hit is None or hit[0] != key:
            hit = self._built[eid] = (key, build())
        return hit[1]

    def _scene(self, world, x, result: StepResult, spec: A.Spec) -> list[SceneEntity]:
        d, beta = round(float(x[3]), 4), round(float(x[5]), 2)  # (sub-mm, sub-0.1 mm changes are not redrawn)
        out = [self._lab, self._base, self._memo("robot/arm", d, lambda: _robot_arm(d)),
               self._memo("robot/gripper", beta, lambda: _robot_gripper(beta))]
        for name, e in world.entities_.items():
            sp = self.specs.get(name)
            args = (name, e.kind, e.x, e.y, e.z, e.radius, sp.height if sp is not None else 0.0,
                    self.colours.get(name, GREY))
            out.append(self._memo(f"entity/{name}", args, lambda a=args: _entity(*a)))
        return out + self._rings(world, result, spec)

    def _spec_lets(self, spec: A.Spec) -> dict[str, A.Expr]:
        if self._lets_key is not spec:
            self._lets_key, self._lets = spec, resolved_lets(spec, self.vocab)
        return self._lets

    def _rings(self, world, result: StepResult, spec: A.Spec) -> list[SceneEntity]:
        """Goal ring, barrier ring and keep-out disc of each planar barrier row of the step."""
        lets = self._spec_lets(spec)
        status = {p.name: p for p in result.active}
        out, seen, per_prop = [], set(), {}
        for b in result.barriers:
            circle = rings.planar_circle(b.pred, lets)
            if circle is None:
                continue
            centre, r, c = circle.centre, circle.r, circle.sign
            cxy = _centre(centre, world)
            key = (b.prop, centre, r, c * b.sign)
            if cxy is None or key in seen:
                continue
            seen.add(key)
            k = per_prop[b.prop] = per_prop.get(b.prop, -1) + 1
            p = status.get(b.prop)
            colour = rgba(rings.obligation_colour(p) if p is not None else rings.GREY)
            out.append(_ring_entity(f"ring/{b.prop}/{k}", cxy, r, c * b.sign, b.gamma, colour))
        return out


def _centre(centre: tuple, world) -> tuple[float, float] | None:
    if centre[0] == "point":
        return centre[1], centre[2]
    e = world.entities_.get(centre[1])
    return None if e is None else (e.x, e.y)


def _ring_entity(eid: str, cxy: tuple[float, float], r: float, sc: int, gamma: float, colour: tuple) -> SceneEntity:
    """h = sc * (dist - r) >= gamma: sc < 0 is a reach (goal disc r, barrier ring r - gamma), sc > 0 a
    keep-out (red disc r, barrier ring r + gamma)."""
    cx, cy = cxy
    safe = rings.Circle(("point", cx, cy), r, sc).safe_radius(gamma)
    e = SceneEntity(frame_id=WORLD, id=eid)
    e.cylinders.append(CylinderPrimitive(pose=_pose(cx, cy, 0.005), size=Vector3(x=2 * r, y=2 * r, z=0.01),
                                         bottom_scale=1.0, top_scale=1.0, color=_rgba(KEEP_OUT if sc > 0 else GOAL)))
    _ring(e.lines.add(), cx, cy, safe, 0.02, colour, 3.5)
    return e
