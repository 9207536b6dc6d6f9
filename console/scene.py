"""The 3-D lab in viser: floor, walls, entities (draggable), the Stretch, its trail, goals and CBF level sets.

Update budget (render thread, ``SceneView.update`` at 10-30 Hz): the robot base pose and everything planar
every frame (cheap property writes; viser drops writes of unchanged values); the robot's joints at
``robot_hz`` (<= 15 Hz); the trail and the labels at a few Hz. ``ViserUrdf.update_cfg`` recomputes every
joint of the Stretch (~10-14 ms), so the URDF robot writes only the lift, arm and finger frames itself and
falls back to ``update_cfg`` when ViserUrdf's internals are not what this module expects.

Level sets: for each active proposition whose predicates are planar distances (``dist(E) < r``,
``dist(px, py) > r``, or ``let`` names for them) the zero level set of h is a circle on the floor, drawn
thin and grey; the current time-varying safe set {x : h(x) >= gamma(t)} is a second circle of radius
``r - gamma(t)`` (reach) or ``r + gamma(t)`` (keep-out), coloured by the proposition's slack: green when
there is time to spare, amber when tight, red when negative. Non-planar predicates (d, z, beta) are
listed in a label beside the robot with their current values.
"""

from __future__ import annotations

import concurrent.futures
import importlib.resources
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from viser import transforms as tf

from console.loop import time_slack
from console.meshes import lighten_scene
from core import ast as A
from core.printer import format_formula
from sim2d.robot.pymunk_lab import arena_walls
from sim2d.robot.stretch import DEFAULT_LIMITS, JOINT_NAMES, POSITION_NAMES, STATE_NAMES, StretchLimits
from sim2d.task.rings import AMBER as AMBER
from sim2d.task.rings import FLOOR as FLOOR
from sim2d.task.rings import GREEN as GREEN
from sim2d.task.rings import GREY, planar_circle, slack_colour
from sim2d.task.rings import RED as RED
from sim2d.task.rings import RING_CONTRAST_MIN as RING_CONTRAST_MIN
from sim2d.task.rings import SLACK_TIGHT_S as SLACK_TIGHT_S
from sim2d.task.rings import contrast_ratio as contrast_ratio

log = logging.getLogger("retask.console.scene")

BLUE = (40, 110, 220)
HIGHLIGHT = (200, 40, 200)
"""The ring (and entity) of the obligation selected in the panel, or clicked in the scene."""
RING_HIT = (0.9, 1.1)
"""Inner and outer radius (a share of the ring's) of the clickable band under each barrier ring: viser's
line segments take no clicks, a mesh does."""

ENTITY_COLOURS = {
    "object": [(210, 40, 40), (40, 90, 210), (150, 60, 200), (20, 150, 150)],
    "depot": [(150, 110, 60), (110, 140, 70), (120, 90, 140)],
    "cone": [(250, 120, 20)],
}
CIRCLE_SEGMENTS = 72
LABEL_CLEARANCE_M = 1.2
LABEL_STACK_M = 0.3
"""Entity labels closer than LABEL_CLEARANCE_M on the floor are raised LABEL_STACK_M above each other."""
HANDLE_MIN_SCALE = 0.6
"""Smallest drag handle (m): the old 0.35 m arrows were hard to grab beside a 0.1 m object."""
STRETCH_URDF = "SE3/stretch_description_SE3_eoa_wrist_dw3_tool_sg3.urdf"


def _paint(lines: Any, colour: tuple[int, int, int]) -> None:
    """Recolour line segments with one (3,) uint8 colour, never per vertex. Why: viser's page draws
    per-vertex uint8 colours unnormalised, i.e. white, so a ring recoloured per vertex (red -> amber after a
    fix) vanished on the light floor while the panel said amber."""
    lines.colors = np.array(colour, np.uint8)


def drag_readout(name: str, x: float, y: float) -> str:
    """The label an entity carries while it is dragged: where it would go, in the arena's metres."""
    return f"{name} ({x:.2f}, {y:.2f}) m"


def yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _unit_circle(n: int = CIRCLE_SEGMENTS) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n + 1)
    pts = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    return np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)


def _annulus(inner: float, outer: float, n: int = CIRCLE_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """A flat ring mesh (unit scale) in the floor plane, both faces."""
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    verts = np.concatenate([np.stack([inner * c, inner * s, 0 * a], 1), np.stack([outer * c, outer * s, 0 * a], 1)])
    i = np.arange(n)
    j = (i + 1) % n
    faces = np.concatenate([np.stack([i, n + i, n + j], 1), np.stack([i, n + j, j], 1)])
    return verts.astype(np.float32), faces.astype(np.uint32)


def _cone_mesh(radius: float, height: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], axis=1)
    verts = np.vstack([ring, [[0, 0, height]], [[0, 0, 0]]]).astype(np.float32)
    apex, centre = n, n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces.append((i, j, apex))
        faces.append((j, i, centre))
    return verts, np.array(faces, dtype=np.uint32)


# ---------------------------------------------------------------------------------------------- geometry


def _names_read(expr: Any, lets: Mapping[str, Any]) -> set[str]:
    """The names ``expr`` reads (state variables, entities), looking through the lets it uses."""
    out: set[str] = set()
    seen: set[str] = set()
    todo = [expr]
    while todo:
        for n in A.walk(todo.pop()):
            if not isinstance(n, A.Name):
                continue
            if n.name not in lets:
                out.add(n.name)
            elif n.name not in seen:
                seen.add(n.name)
                todo.append(lets[n.name])
    return out


def analyse_formula(formula: Any, lets: Mapping[str, Any]) -> tuple[list[dict], list[dict]]:
    """Split a proposition's state formula into planar circles and non-planar gauges.

    circle: ``{"center": ("entity", E) | ("point", x, y), "r": r, "inside": bool, "pred": text, "circle":
    sim2d.task.rings.Circle}`` (``sim2d.task.rings.planar_circle``: the same rings as the Foxglove log);
    gauge: ``{"vars": ["d", ...], "pred": text}`` (the joints it reads). ``lets``: every let in force,
    parsed (``sim2d.task.session.TaskView.lets``); ``pred`` is the predicate as the barriers name it.
    """
    circles, gauges = [], []
    for p in A.predicates(formula):
        text = format_formula(p)
        c = planar_circle(p, lets)
        if c is not None:
            circles.append({"center": c.centre, "r": c.r, "inside": c.inside, "pred": text, "circle": c})
            continue
        names = _names_read(p.left, lets) | _names_read(p.right, lets)
        gauges.append({"vars": [j for j in JOINT_NAMES if j in names], "pred": text})
    return circles, gauges


# ---------------------------------------------------------------------------------------------- robot


class PrimitiveRobot:
    """The Stretch from boxes and cylinders: base, mast, lift carriage, sideways arm, gripper."""

    def __init__(self, server: Any, root: str = "/robot", limits: StretchLimits = DEFAULT_LIMITS):
        s = server.scene
        self.root = root
        s.add_cylinder(
            f"{root}/base", radius=limits.base_radius, height=0.25, color=(70, 70, 80), position=(0, 0, 0.125)
        )
        s.add_box(f"{root}/front", color=(240, 200, 40), dimensions=(0.05, 0.12, 0.02), position=(0.15, 0, 0.26))
        s.add_box(f"{root}/mast", color=(40, 40, 40), dimensions=(0.07, 0.07, 1.3), position=(-0.06, -0.1, 0.9))
        self.carriage = s.add_box(
            f"{root}/carriage",
            color=(200, 200, 210),
            dimensions=(0.12, 0.12, 0.1),
            position=(-0.06, -0.1, 0.5),
        )
        self.arm = s.add_box(
            f"{root}/arm",
            color=(150, 150, 160),
            dimensions=(1.0, 1.0, 1.0),
            scale=(0.05, 0.1, 0.04),
            position=(-0.06, 0.05, 0.5),
        )
        self.gripper = s.add_box(
            f"{root}/gripper", color=(30, 30, 30), dimensions=(0.06, 0.05, 0.05), position=(-0.06, 0.1, 0.5)
        )
        self.finger_l = s.add_box(
            f"{root}/finger_l",
            color=(60, 60, 60),
            dimensions=(0.015, 0.06, 0.03),
            position=(-0.02, 0.13, 0.5),
        )
        self.finger_r = s.add_box(
            f"{root}/finger_r",
            color=(60, 60, 60),
            dimensions=(0.015, 0.06, 0.03),
            position=(-0.10, 0.13, 0.5),
        )

    def set_joints(self, d: float, z: float, beta: float) -> None:
        d = max(0.02, d)
        self.carriage.position = (-0.06, -0.1, z)
        # the arm points along local +y (heading + pi/2); its tip is at distance d from the base origin
        self.arm.scale = (0.05, d + 0.1, 0.04)
        self.arm.position = (-0.06, (d - 0.1) / 2, z)
        self.gripper.position = (-0.06, d - 0.02, z)
        half = 0.0075 + max(0.0, beta) / 200.0  # beta in cm: half the aperture in metres, plus the finger
        self.finger_l.position = (-0.06 + half, d + 0.02, z)
        self.finger_r.position = (-0.06 - half, d + 0.02, z)

    @property
    def yaw_offset(self) -> float:
        return 0.0


class UrdfRobot:
    """The Stretch SE3 from ``hello-robot-stretch-urdf`` through ViserUrdf.

    The URDF's arm extends along its base's -y; the model's arm points at heading + pi/2, so the URDF is
    yawed by pi. The model's reach d (0-1.1 m from the base origin) is idealised; the URDF's telescope
    covers d0 .. d0 + 0.52 m, so the drawn arm saturates outside that and a small sphere marks the model's
    true tip.
    """

    ARM_JOINTS = ("joint_arm_l0", "joint_arm_l1", "joint_arm_l2", "joint_arm_l3")
    FINGERS = ("joint_gripper_finger_left", "joint_gripper_finger_right")

    def __init__(self, server: Any, root: str = "/robot", limits: StretchLimits = DEFAULT_LIMITS):
        # Why here: yourdfpy and trimesh cost ~0.5 s of start-up, paid only when the URDF is drawn
        import yourdfpy
        from viser.extras import ViserUrdf

        pkg = Path(str(importlib.resources.files("stretch_urdf")))
        path = pkg / STRETCH_URDF
        urdf = yourdfpy.URDF.load(
            str(path),
            mesh_dir=str(path.parent / "meshes"),
            build_collision_scene_graph=False,
            load_collision_meshes=False,
        )
        self.root = root
        self.beta_max = limits.beta_max
        self.names = list(urdf.actuated_joint_names)
        cfg = np.zeros(len(self.names))
        urdf.update_cfg(cfg)
        grasp = urdf.get_transform("link_grasp_center", "base_link")[:3, 3]
        self.d0 = float(-grasp[1])  # tip distance at zero extension (arm along -y)
        self.z0 = float(grasp[2])
        self.stroke = sum(float(urdf.joint_map[j].limit.upper) for j in self.ARM_JOINTS)
        self.lift_max = float(urdf.joint_map["joint_lift"].limit.upper)
        self.cfg = cfg
        # Why: the full meshes are 9.3 MB that every client is sent and a stalled one holds (issue 10 §2)
        self.faces_full, self.faces_drawn = lighten_scene(urdf.scene)
        self.vu = ViserUrdf(server, urdf, root_node_name=f"{root}/urdf")
        self.vu.update_cfg(cfg)
        self._fast = self._setup_fast_path()

    def _setup_fast_path(self) -> dict | None:
        """Map the joints we animate to ViserUrdf's frame handles, or None (then ``update_cfg``).

        Why private fields: viser (1.1) has no public handle of a joint's frame and no way to look a scene
        node up by name, and ``update_cfg`` recomputes every joint of the Stretch (10-14 ms at each robot
        update on the render thread); this reads two fields and falls back when they are not as expected."""
        try:
            frames = self.vu._joint_frames
            joints = self.vu._joint_map_values
            if len(frames) != len(joints):
                return None
            out = {}
            for jnt, fr in zip(joints, frames, strict=False):
                if jnt.name in ("joint_lift", *self.ARM_JOINTS, *self.FINGERS):
                    origin = np.asarray(jnt.origin if jnt.origin is not None else np.eye(4), float)
                    axis = np.asarray(jnt.axis if jnt.axis is not None else (1, 0, 0), float)
                    out[jnt.name] = (fr, jnt.type, origin, axis / (np.linalg.norm(axis) or 1.0))
            if "joint_lift" not in out or any(j not in out for j in self.ARM_JOINTS):
                return None
            return out
        except Exception:
            log.info("ViserUrdf internals differ; using update_cfg for the Stretch joints")
            return None

    @property
    def yaw_offset(self) -> float:
        return math.pi

    def set_joints(self, d: float, z: float, beta: float) -> None:
        ext = min(max(d - self.d0, 0.0), self.stroke)
        lift = min(max(z - self.z0, 0.0), self.lift_max)
        finger = 0.35 * (min(max(beta, 0.0), self.beta_max) / self.beta_max) - 0.1  # radians, a visual cue only
        q = {"joint_lift": lift, "joint_gripper_finger_left": finger, "joint_gripper_finger_right": finger}
        for j in self.ARM_JOINTS:
            q[j] = ext / len(self.ARM_JOINTS)
        if self._fast is None:
            for name, v in q.items():
                if name in self.names:
                    self.cfg[self.names.index(name)] = v
            self.vu.update_cfg(self.cfg)
            return
        for name, v in q.items():
            fr, typ, origin, axis = self._fast[name] if name in self._fast else (None, None, None, None)
            if fr is None:
                continue
            if typ == "prismatic":
                fr.position = origin[:3, 3] + origin[:3, :3] @ (axis * v)
            elif typ in ("revolute", "continuous"):
                c, s = math.cos(v / 2), math.sin(v / 2)
                rot = tf.SO3(np.array([c, *(s * axis)]))
                fr.wxyz = (tf.SO3.from_matrix(origin[:3, :3]) @ rot).wxyz


# ---------------------------------------------------------------------------------------------- scene


class SceneView:
    """Builds the lab once, then ``update(snapshot)`` moves what moved.

    Threads: ``update`` and ``set_light`` hold one lock, so any thread may call them (the console's render
    thread, a GUI callback, a test). Why: two threads drawing a new ring both added ``/levelsets/<key>``;
    viser replaces a node of the same name and (1.1.1) raises RuntimeError on a write or callback to the
    handle it replaced, so the render thread's frame failed."""

    def __init__(
        self,
        server: Any,
        session: Any,
        *,
        urdf: bool = True,
        robot_hz: float = 15.0,
        on_move: Callable[[str, float, float, Any], None] | None = None,
        may_move: Callable[[Any], bool] | None = None,
    ):
        self.server = server
        self.session = session
        self._lock = threading.RLock()
        self.robot_period = 0.95 / robot_hz  # a little under, so 30 Hz frames give 15 Hz (every other)
        self.on_move = on_move
        self.may_move = may_move
        self.refused_drags = 0
        self._moves = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="retask-drag")  # in order
        self._last_notice: dict[Any, float] = {}
        self._last_robot = -1.0
        self._last_slow = -1.0
        self.frames = 0
        self.robot_updates = 0
        world = getattr(session, "world", None)
        scen = getattr(session, "scenario", None)
        self.arena = tuple(getattr(world, "arena", None) or getattr(scen, "arena", None) or (10.0, 10.0))
        self._entity_specs = {e.name: e for e in getattr(scen, "entities", ())}
        self.limits: StretchLimits = getattr(scen, "limits", None) or DEFAULT_LIMITS
        self._build_static(world)
        self.entities: dict[str, dict] = {}
        ents = {}
        try:
            ents = world.entities() if world is not None else {}
        except Exception:
            log.exception("cannot read entities")
        for i, (name, e) in enumerate(ents.items()):
            self._add_entity(name, e, i)
        self.robot_kind = "primitives"
        self.robot: Any = None
        self.robot_root = server.scene.add_frame("/robot", show_axes=False)
        if urdf:
            t0 = time.perf_counter()
            try:
                self.robot = UrdfRobot(server, limits=self.limits)
                self.robot_kind = "urdf"
                log.info("Stretch URDF loaded in %.1f s", time.perf_counter() - t0)
            except Exception as e:
                log.warning("Stretch URDF unavailable (%s: %s); drawing primitives", type(e).__name__, e)
                try:
                    server.scene.remove_by_name("/robot/urdf")
                except Exception:
                    pass
        if self.robot is None:
            self.robot = PrimitiveRobot(server, limits=self.limits)
        self._full_robot = self.robot if self.robot_kind == "urdf" else None
        self._light_robot: PrimitiveRobot | None = None
        self.light = False
        self.tip = server.scene.add_icosphere("/tip", radius=0.025, color=(250, 220, 0))
        self.gauge = server.scene.add_label("/robot_gauges", "", position=(0, 0, 1.7), font_screen_scale=0.8)
        self.trail_pts: deque[tuple[float, float]] = deque(maxlen=1500)
        self.trail = server.scene.add_line_segments(
            "/trail", np.zeros((1, 2, 3), np.float32), BLUE, thickness=2.0, thickness_units="screen"
        )
        self._unit = _unit_circle()
        self.props: dict[str, dict] = {}
        self.highlight: str | None = None  # a proposition's name selected in the panel: rings and entity magenta
        self.on_pick: Callable[[str | None, str | None, Any], None] | None = None
        """(entity, proposition, client) of a click on an entity or a ring in the scene (ConsoleGui sets it)."""
        self._entity_props: dict[str, list[str]] = {}
        self._marked: str | None = None  # the entity drawn HIGHLIGHT now
        self._band = _annulus(*RING_HIT)
        self._geom_task: Any = None  # the TaskView the geometry below was built from
        self._ring_colour: dict[str, tuple] = {}  # what each barrier ring was last painted in
        self._geom: dict[str, tuple[list, list]] = {}
        self._poses: deque = deque(maxlen=4)  # (wall, t, state) for interpolation
        self._last_t: float | None = None

    def set_light(self, on: bool) -> None:
        """Light render mode (issue 14 §6), for browsers without a GPU: no shadows from the default lights,
        the robot from a few primitives instead of the URDF's meshes (and no URDF joint updates); the
        console also lowers its scene rate (``ConsoleApp``). Off restores both."""
        with self._lock:
            self._set_light(bool(on))

    def _set_light(self, on: bool) -> None:
        if on == self.light:
            return
        self.light = on
        s = self.server.scene
        s.configure_default_lights(enabled=True, cast_shadow=not on)
        if self._full_robot is None:
            return  # already primitives
        if on and self._light_robot is None:
            self._light_frame = s.add_frame("/robot/light", show_axes=False)
            self._light_robot = PrimitiveRobot(self.server, root="/robot/light", limits=self.limits)
        self._full_robot.vu.show_visual = not on
        if self._light_robot is not None:
            self._light_frame.visible = on
        self.robot = self._light_robot if on else self._full_robot
        self.robot_kind = "primitives (light mode)" if on else "urdf"
        self._last_robot = -1.0

    # ------------------------------------------------------------------ static lab

    def _build_static(self, world: Any) -> None:
        s = self.server.scene
        w, h = self.arena
        s.set_up_direction("+z")
        # no HDRI environment map: its prefiltering costs a software-WebGL page ~4 s at every load;
        # a hemisphere light keeps the sides of things readable instead
        s.configure_environment_map(hdri=None)
        s.add_light_hemisphere(
            "/lights/hemisphere", sky_color=(255, 255, 255), ground_color=(120, 120, 130), intensity=1.2
        )
        cam = self.server.initial_camera
        cam.look_at = (w / 2, h / 2, 0.0)
        cam.position = (w / 2, -0.3 * h, 0.6 * max(w, h))  # the whole arena, filling the view
        cam.up = (0.0, 0.0, 1.0)
        # floor lines every 0.5 m (darker every metre) as plain line segments: viser's shader grid makes
        # software-WebGL browsers (headless, GPU-less laptops) unresponsive for many seconds
        fine, major = [], []
        for k in range(int(w / 0.5) + 1):
            (major if k % 2 == 0 else fine).append([[k * 0.5, 0, 0.002], [k * 0.5, h, 0.002]])
        for k in range(int(h / 0.5) + 1):
            (major if k % 2 == 0 else fine).append([[0, k * 0.5, 0.002], [w, k * 0.5, 0.002]])
        for name, segs, colour in (("grid_fine", fine, (215, 215, 215)), ("grid", major, (170, 170, 170))):
            if segs:
                s.add_line_segments(
                    f"/floor/{name}", np.array(segs, np.float32), colour, thickness=1.0, thickness_units="screen"
                )
        s.add_box(
            "/floor/plane",
            color=FLOOR,
            dimensions=(w, h, 0.01),
            position=(w / 2, h / 2, -0.006),
            receive_shadow=0.3,
            cast_shadow=False,
        )
        walls = arena_walls(self.arena) + tuple(getattr(world, "walls", ()))
        for i, wall in enumerate(walls):
            (ax, ay), (bx, by) = wall.a, wall.b
            length = math.hypot(bx - ax, by - ay)
            th = float(getattr(wall, "thickness", 0.1))
            s.add_box(
                f"/walls/{i}",
                color=(160, 160, 170),
                dimensions=(length + th, th, 0.5),
                position=((ax + bx) / 2, (ay + by) / 2, 0.25),
                wxyz=yaw_wxyz(math.atan2(by - ay, bx - ax)),
            )
        s.add_label("/floor/origin", "(0, 0)", position=(0, 0, 0.05), font_screen_scale=0.6)
        s.add_label("/floor/extent", f"({w:g}, {h:g}) m", position=(w, h, 0.05), font_screen_scale=0.6)

    def _add_entity(self, name: str, e: dict, i: int) -> None:
        s = self.server.scene
        kind = e.get("kind", "object")
        spec = self._entity_specs.get(name)
        r = float(e.get("radius", getattr(spec, "radius", 0.05)) or 0.05)
        z = float(e.get("z", 0.0) or 0.0)
        height = float(getattr(spec, "height", 0.0) or 0.0)
        same_kind = [n for n, v in self.entities.items() if v["kind"] == kind]
        palette = ENTITY_COLOURS.get(kind, [(128, 128, 128)])
        colour = palette[len(same_kind) % len(palette)]
        base = f"/entities/{name}"
        ctrl = s.add_transform_controls(
            base,
            scale=max(HANDLE_MIN_SCALE, 3.5 * r),  # big enough to grab on a laptop screen
            active_axes=(True, True, False),
            disable_rotations=True,
            disable_sliders=False,
            depth_test=False,
            position=(float(e["x"]), float(e["y"]), 0.0),
        )
        body = disc = None
        if kind in ("object", "cone"):  # a floor disc, so that small things are visible from afar
            disc = s.add_cylinder(
                f"{base}/disc",
                radius=max(0.15, 1.5 * r),
                height=0.006,
                color=colour,
                opacity=0.45,
                position=(0, 0, 0.004),
                cast_shadow=False,
                receive_shadow=False,
            )
        if kind == "object":
            s.add_cylinder(
                f"{base}/stand",
                radius=0.01,
                height=max(z - 0.03, 0.01),
                color=(180, 180, 180),
                position=(0, 0, max(z - 0.03, 0.01) / 2),
            )
            body = s.add_box(f"{base}/body", color=colour, dimensions=(2 * r, 2 * r, 0.06), position=(0, 0, z))
        elif kind == "depot":
            hh = height or z or 0.5
            body = s.add_cylinder(
                f"{base}/body", radius=r, height=hh, color=colour, position=(0, 0, hh / 2), opacity=0.85
            )
        elif kind == "cone":
            verts, faces = _cone_mesh(r, height or 0.45)
            body = s.add_mesh_simple(f"{base}/body", verts, faces, color=colour)
        label_z0 = max(z, height, 0.3) + 0.2
        label = s.add_label(f"{base}/label", name, position=(0, 0, label_z0), font_screen_scale=0.8)
        mark = disc if disc is not None else body  # what turns HIGHLIGHT when its obligation is selected
        self.entities[name] = {
            "kind": kind,
            "ctrl": ctrl,
            "body": body,
            "mark": mark,
            "mark_colour": colour,
            "mark_opacity": getattr(mark, "opacity", None),
            "label": label,
            "drag_until": 0.0,
            "label_z0": label_z0,
            "level": 0,
            "z": z,
            "last_sent": 0.0,
            "x": float(e["x"]),
            "y": float(e["y"]),
        }

        self._stack_labels()

        @ctrl.on_update
        async def _(event: Any, name: str = name) -> None:
            self._gate_drag(name, event)

        for h in (disc, body):
            if h is not None:
                h.on_click(self._clicked(entity=name))

    def _stack_labels(self) -> None:
        """Neighbours' labels stacked, not drawn over each other (cone1 and cone2 stand 0.6 m apart; a moved
        entity may land beside another): in creation order, each label takes the lowest level that no earlier
        entity within LABEL_CLEARANCE_M holds."""
        placed: list[dict] = []
        for v in self.entities.values():
            taken = {u["level"] for u in placed
                     if math.hypot(u["x"] - v["x"], u["y"] - v["y"]) < LABEL_CLEARANCE_M}
            level = next(k for k in range(len(taken) + 1) if k not in taken)
            if level != v["level"]:
                v["label"].position = (0.0, 0.0, v["label_z0"] + LABEL_STACK_M * level)
            v["level"] = level
            placed.append(v)

    def _clicked(self, entity: str | None = None, prop: str | None = None) -> Callable[[Any], Any]:
        """A scene node's click callback: tells ``on_pick`` which entity or obligation was clicked (on viser's
        loop, in click order)."""

        async def cb(event: Any) -> None:
            if self.on_pick is not None:
                self.on_pick(entity, prop, getattr(event, "client", None))

        return cb

    def props_at(self, entity: str) -> list[str]:
        """Active propositions whose rings are drawn around ``entity`` (spec order), for a click on it."""
        return list(self._entity_props.get(entity, ()))

    def _gate_drag(self, name: str, event: Any) -> None:
        """On viser's loop, after viser applied a client's drag to the shared handle and before it is
        broadcast to the other viewers: a client that may not move things gets the handle put back where
        the Session has the entity (so the broadcast carries the true position); others' drags go on
        to ``op_move`` in order on one worker thread."""
        client = getattr(event, "client", None)
        if self.may_move is None or self.may_move(client):
            self._moves.submit(self._on_drag, name, event)
            return
        self.refused_drags += 1
        ent = self.entities.get(name)
        if ent is not None:
            event.target.position = (ent["x"], ent["y"], 0.0)
        key = getattr(client, "client_id", None)
        now = time.monotonic()
        if client is not None and now - self._last_notice.get(key, -1e9) > 2.0:
            self._last_notice[key] = now
            try:
                client.add_notification(
                    "Locked",
                    "Enter the operator token under 'Operator access' first; nothing moved.",
                    auto_close_seconds=5.0,
                    color="red",
                )
            except Exception:
                pass

    def _on_drag(self, name: str, event: Any) -> None:
        ent = self.entities.get(name)
        if ent is None:
            return
        ent["drag_until"] = time.monotonic() + 1.0
        phase = getattr(event, "phase", "update")
        now = time.monotonic()
        x, y = float(event.target.position[0]), float(event.target.position[1])
        label = ent.get("label")
        if label is not None:  # the coordinates under the handle while it moves; the plain name after
            label.text = name if phase == "end" else drag_readout(name, x, y)
        if phase != "end" and now - ent["last_sent"] < 0.1:  # at most 10 moves a second while dragging
            return
        ent["last_sent"] = now
        if self.on_move is not None:
            self.on_move(name, x, y, getattr(event, "client", None))
        if phase == "end":
            ent["drag_until"] = time.monotonic() + 0.3

    # ------------------------------------------------------------------ geometry of propositions

    def _geometry(self) -> dict[str, tuple[list, list]]:
        """Circles and gauges per proposition of the task the Session published (``Session.task``, replaced
        whole at every modification: read without its lock), rebuilt only when that task changes."""
        task = getattr(self.session, "task", None)
        if task is None or task is self._geom_task:
            return self._geom
        out: dict[str, tuple[list, list]] = {}
        try:
            for name, formula in task.props:
                out[name] = analyse_formula(formula, task.lets)
        except Exception:  # a drawing aid: a failure leaves the rings out, never the scene
            log.exception("proposition geometry failed")
        self._geom_task, self._geom = task, out
        return out

    # ------------------------------------------------------------------ per frame

    def _state(self, snap: dict) -> dict | None:
        st = snap.get("state")
        if isinstance(st, dict):
            return st
        if isinstance(st, (list, tuple)) and len(st) >= len(STATE_NAMES):
            return dict(zip(STATE_NAMES, st, strict=False))
        return None

    def _interp(self, snap: dict) -> dict | None:
        """Base pose at (now - one control period), interpolated between snapshots, for smooth motion."""
        st = self._state(snap)
        if st is None:
            return None
        t = snap.get("t")
        wall = (snap.get("console") or {}).get("wall") or time.monotonic()
        if not self._poses or self._poses[-1][1] != t:
            if self._poses and t is not None and self._poses[-1][1] is not None and t < self._poses[-1][1]:
                self._poses.clear()  # reset: time went backwards
            self._poses.append((wall, t, st))
        if len(self._poses) < 2 or (snap.get("console") or {}).get("mode") != "running":
            return st
        dt = float((snap.get("console") or {}).get("dt") or 0.05)
        target = time.monotonic() - dt
        (w0, _, s0), (w1, _, s1) = self._poses[-2], self._poses[-1]
        if w1 <= w0 or target >= w1:
            return s1
        a = max(0.0, min(1.0, (target - w0) / (w1 - w0)))
        out = dict(s1)
        for k in (*POSITION_NAMES, *JOINT_NAMES):
            try:
                out[k] = float(s0[k]) + a * (float(s1[k]) - float(s0[k]))
            except (KeyError, TypeError, ValueError):
                pass
        try:
            dth = math.remainder(float(s1["theta"]) - float(s0["theta"]), 2 * math.pi)
            out["theta"] = float(s0["theta"]) + a * dth
        except (KeyError, TypeError, ValueError):
            pass
        return out

    def update(self, snap: dict) -> None:
        """Move what moved since the last snapshot (under the scene's lock: see the class)."""
        if not snap:
            return
        with self._lock:
            self._update(snap)

    def _update(self, snap: dict) -> None:
        self.frames += 1
        now = time.monotonic()
        st = self._interp(snap)
        t = snap.get("t")
        if t is not None and self._last_t is not None and t < self._last_t:
            self.trail_pts.clear()
        self._last_t = t
        if st is not None:
            x, y, th = float(st.get("x", 0)), float(st.get("y", 0)), float(st.get("theta", 0))
            d, z, beta = float(st.get("d", 0)), float(st.get("z", 0)), float(st.get("beta", 0))
            self.robot_root.position = (x, y, 0.0)
            self.robot_root.wxyz = yaw_wxyz(th + self.robot.yaw_offset)
            ax, ay = -math.sin(th), math.cos(th)
            self.tip.position = (x + d * ax, y + d * ay, z)
            self.gauge.position = (x, y, 1.75)
            if now - self._last_robot >= self.robot_period:
                self._last_robot = now
                self.robot.set_joints(d, z, beta)
                self.robot_updates += 1
            logged = getattr(self.session, "trail", None)  # a replay: the log's path up to the time shown
            if logged is not None:
                self.trail_pts = deque(logged, maxlen=self.trail_pts.maxlen)
            elif not self.trail_pts or math.hypot(x - self.trail_pts[-1][0], y - self.trail_pts[-1][1]) > 0.03:
                self.trail_pts.append((x, y))
        self._update_entities(snap, now)
        slow = now - self._last_slow >= 0.25
        if slow:
            self._last_slow = now
            self._update_trail()
        self._update_props(snap, st, slow)

    def _update_entities(self, snap: dict, now: float) -> None:
        ents = snap.get("entities")
        if not isinstance(ents, dict):
            return
        moved = False
        for name, e in ents.items():
            v = self.entities.get(name)
            if v is None or not isinstance(e, dict):
                continue
            try:
                x, y = float(e["x"]), float(e["y"])
            except (KeyError, TypeError, ValueError):
                continue
            moved = moved or (x, y) != (v["x"], v["y"])
            v["x"], v["y"] = x, y  # where the Session has it: what a refused drag is put back to
            if now < v["drag_until"]:
                continue
            v["ctrl"].position = (x, y, 0.0)
            if v["kind"] == "object" and v["body"] is not None:
                z = float(e.get("z", v["z"]) or 0.0)
                v["body"].position = (0.0, 0.0, z)
        if moved:
            self._stack_labels()

    def _update_trail(self) -> None:
        pts = list(self.trail_pts)
        if len(pts) < 2:
            self.trail.visible = False
            return
        arr = np.array(pts, np.float32)
        seg = np.zeros((len(arr) - 1, 2, 3), np.float32)
        seg[:, 0, :2] = arr[:-1]
        seg[:, 1, :2] = arr[1:]
        seg[:, :, 2] = 0.01
        self.trail.points = seg
        _paint(self.trail, BLUE)
        self.trail.visible = True

    def _centre(self, c: tuple, ents: dict) -> tuple[float, float] | None:
        if c[0] == "point":
            return c[1], c[2]
        e = ents.get(c[1]) if isinstance(ents, dict) else None
        if not isinstance(e, dict):
            return None
        try:
            return float(e["x"]), float(e["y"])
        except (KeyError, TypeError, ValueError):
            return None

    def _circle(self, key: str, colour: tuple, thickness: float) -> Any:
        return self.server.scene.add_line_segments(
            f"/levelsets/{key}", self._unit, colour, thickness=thickness, thickness_units="screen"
        )

    def _ring(self, key: str, name: str, colour: tuple) -> dict:
        """The two circles of a planar predicate (zero level set, barrier) and the clickable band under the
        barrier ring (a click on it selects the obligation in the panel)."""
        band = self.server.scene.add_mesh_simple(
            f"/levelsets/{key}/hit", *self._band, color=colour, opacity=0.1, side="double",
            cast_shadow=False, receive_shadow=False,
        )
        band.on_click(self._clicked(prop=name))
        return {"zero": self._circle(f"{key}/zero", GREY, 1.5), "safe": self._circle(f"{key}/safe", colour, 3.5),
                "hit": band}

    def _draw_rings(self, name: str, circles: list, colour: tuple, ents: dict, gammas: dict, seen: set,
                    at: dict[str, list[str]]) -> None:
        """The rings of one proposition; ``gammas``: gamma(t) per (proposition, predicate text) this step."""
        thick = 6.0 if colour == HIGHLIGHT else 3.5  # the selected obligation's ring stands out by width too
        for i, c in enumerate(circles):
            centre = self._centre(c["center"], ents)
            if centre is None:
                continue
            key = f"{name}_{i}"
            seen.add(key)
            v = self.props.get(key)
            if v is None:
                v = self.props[key] = self._ring(key, name, colour)
            r = c["r"]
            r_safe = c["circle"].safe_radius(gammas.get((name, c["pred"])))
            cx, cy = centre
            v["zero"].position = (cx, cy, 0.015)
            v["zero"].scale = (max(r, 0.01), max(r, 0.01), 1.0)
            v["safe"].position = v["hit"].position = (cx, cy, 0.02)
            v["safe"].scale = v["hit"].scale = (r_safe, r_safe, 1.0)
            v["safe"].thickness = thick
            if self._ring_colour.get(key) != colour:
                _paint(v["safe"], colour)
                v["hit"].color = colour
                self._ring_colour[key] = colour
            for h in v.values():
                h.visible = True
            if c["center"][0] == "entity" and name not in at.setdefault(c["center"][1], []):
                at[c["center"][1]].append(name)

    def _mark_entity(self) -> None:
        """The entity around which the selected obligation's ring is drawn turns HIGHLIGHT (one at a time)."""
        want = next((e for e, names in self._entity_props.items() if self.highlight in names), None)
        if want == self._marked:
            return
        for name, on in ((self._marked, False), (want, True)):
            v = self.entities.get(name) if name is not None else None
            if v is None or v["mark"] is None:
                continue
            v["mark"].color = HIGHLIGHT if on else v["mark_colour"]
            if v["mark_opacity"] is not None:
                v["mark"].opacity = 0.9 if on else v["mark_opacity"]
        self._marked = want

    def _update_props(self, snap: dict, st: dict | None, slow: bool) -> None:
        geom = self._geometry()
        # gamma(t) per (proposition, predicate) from the published step's barriers (StepResult.barriers)
        gammas = {(b.get("prop"), b.get("pred")): b.get("gamma") for b in snap.get("barriers") or ()
                  if isinstance(b, dict)}
        ents = snap.get("entities") or {}
        seen: set[str] = set()
        gauge_lines: list[str] = []
        at: dict[str, list[str]] = {}  # entity -> propositions with a ring around it
        for p in snap.get("active") or snap.get("active_props") or []:
            if not isinstance(p, dict):
                continue
            name = str(p.get("name"))
            circles, gauges = geom.get(name, ([], []))
            slack, rob = time_slack(p), p.get("robustness")
            colour = HIGHLIGHT if name == self.highlight else slack_colour(slack, rob)
            self._draw_rings(name, circles, colour, ents, gammas, seen, at)
            # the label beside the robot: only what is still to do (not met, not already violated)
            if gauges and st is not None and slow and p.get("met_at") is None and not p.get("violated"):
                for g in gauges:
                    vals = ", ".join(f"{k} = {float(st.get(k, float('nan'))):.2f}" for k in g["vars"])
                    sl = f"{slack:.1f} s to spare" if slack is not None else ""
                    h = f"h = {rob:.2f}" if isinstance(rob, (int, float)) else ""
                    extra = "  ".join(x for x in (f"[{vals}]" if vals else "", h, sl) if x)
                    gauge_lines.append(f"{g['pred']}   {extra}")
        for key, v in self.props.items():
            if key not in seen:
                for h in v.values():
                    h.visible = False
        self._entity_props = at  # one assignment: a click on viser's loop reads a whole map
        self._mark_entity()
        if slow and st is not None:
            head = (
                f"d {float(st.get('d', 0)):.2f} m | z {float(st.get('z', 0)):.2f} m | "
                f"beta {float(st.get('beta', 0)):.1f} cm"
            )
            self.gauge.text = "\n".join([head, *gauge_lines[:4]])
