"""The 3-D lab in viser: floor, walls, entities (draggable), the Stretch, its trail, goals and CBF level sets.

Update budget (render thread, ``SceneView.update`` at 10-30 Hz): the robot base pose and everything planar
every frame (cheap property writes; viser drops writes of unchanged values); the robot's joints at
``robot_hz`` (<= 15 Hz); the trail and the labels at a few Hz. ``ViserUrdf.update_cfg`` recomputes every
joint of the Stretch (~10-14 ms), so the URDF robot writes only the lift, arm and finger frames itself
(found through console.viser_adapter; ``update_cfg`` only for a URDF without those joints).

Level sets: for each active proposition whose predicates are planar distances (``dist(E) < r``,
``dist(px, py) > r``, or ``let`` names for them) the zero level set of h is a circle on the floor, drawn
thin and grey; the current time-varying safe set {x : h(x) >= gamma(t)} is a second circle of radius
``r - gamma(t)`` (reach) or ``r + gamma(t)`` (keep-out), coloured by the proposition's slack: green when
there is time to spare, amber when tight, red when negative. Non-planar predicates (d, z, beta) are
listed in a label beside the robot with their current values.

``SceneView`` composes the scene: the static lab (console.scene.lab), the entities (console.scene.entities),
the rings (console.scene.rings), the robot (console.scene.robots) and what it owns itself: the robot's
pose, the tip, the trail, the gauge label and light mode.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from console.scene.entities import EntityLayer
from console.scene.lab import build_lab
from console.scene.rings import RingLayer
from console.scene.robots import PrimitiveRobot, UrdfRobot
from console.scene.shapes import BLUE, paint, yaw_wxyz
from console.viser_adapter import ViserMismatch
from sim2d.robot.stretch import DEFAULT_LIMITS, JOINT_NAMES, POSITION_NAMES, STATE_NAMES, StretchLimits

log = logging.getLogger("retask.console.scene")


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
        """What the scene draws from: ``world``, ``scenario``, ``task`` (and ``trail`` in a replay)."""
        self._lock = threading.RLock()
        self.robot_period = 0.95 / robot_hz  # a little under, so 30 Hz frames give 15 Hz (every other)
        self._last_robot = -1.0
        self._last_slow = -1.0
        self.frames = 0
        self.robot_updates = 0
        world = getattr(session, "world", None)
        scen = getattr(session, "scenario", None)
        self.arena = tuple(getattr(world, "arena", None) or getattr(scen, "arena", None) or (10.0, 10.0))
        self.limits: StretchLimits = getattr(scen, "limits", None) or DEFAULT_LIMITS
        self.highlight: str | None = None  # a proposition's name selected in the panel: rings and entity magenta
        self.on_pick: Callable[[str | None, str | None, Any], None] | None = None
        """(entity, proposition, client) of a click on an entity or a ring in the scene (ConsoleGui sets it)."""
        build_lab(server, self.arena, world)
        self.entity_layer = EntityLayer(server, {e.name: e for e in getattr(scen, "entities", ())}, self._clicked,
                                        on_move=on_move, may_move=may_move)
        ents = {}
        try:
            ents = world.entities() if world is not None else {}
        except Exception:
            log.exception("cannot read entities")
        for name, e in ents.items():
            self.entity_layer.add(name, e)
        self._add_robot(urdf)
        self.tip = server.scene.add_icosphere("/tip", radius=0.025, color=(250, 220, 0))
        self.gauge = server.scene.add_label("/robot_gauges", "", position=(0, 0, 1.7), font_screen_scale=0.8)
        self.trail_pts: deque[tuple[float, float]] = deque(maxlen=1500)
        self.trail = server.scene.add_line_segments(
            "/trail", np.zeros((1, 2, 3), np.float32), BLUE, thickness=2.0, thickness_units="screen"
        )
        self.rings = RingLayer(server, self._clicked)
        self._poses: deque = deque(maxlen=4)  # (wall, t, state) for interpolation
        self._last_t: float | None = None

    def _add_robot(self, urdf: bool) -> None:
        """The Stretch from its URDF (primitives when that is unavailable), and light mode's state."""
        server = self.server
        self.robot_kind = "primitives"
        self.robot: Any = None
        self.robot_root = server.scene.add_frame("/robot", show_axes=False)
        if urdf:
            t0 = time.perf_counter()
            try:
                self.robot = UrdfRobot(server, limits=self.limits)
                self.robot_kind = "urdf"
                log.info("Stretch URDF loaded in %.1f s", time.perf_counter() - t0)
            except ViserMismatch:
                raise  # the installed viser is not the one the console was written against: refuse to start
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

    # ------------------------------------------------------------------ what the layers own

    @property
    def entities(self) -> dict[str, dict]:
        """Each entity's scene nodes and where the Session has it (console.scene.entities)."""
        return self.entity_layer.entities

    @property
    def props(self) -> dict[str, dict]:
        """Each ring's handles, by '<proposition>_<i>' (console.scene.rings)."""
        return self.rings.props

    @property
    def refused_drags(self) -> int:
        return self.entity_layer.refused_drags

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

    # ------------------------------------------------------------------ clicks

    def _clicked(self, entity: str | None = None, prop: str | None = None) -> Callable[[Any], Any]:
        """A scene node's click callback: tells ``on_pick`` which entity or obligation was clicked (on viser's
        loop, in click order)."""

        async def cb(event: Any) -> None:
            if self.on_pick is not None:
                self.on_pick(entity, prop, getattr(event, "client", None))

        return cb

    def props_at(self, entity: str) -> list[str]:
        """Active propositions whose rings are drawn around ``entity`` (spec order), for a click on it."""
        return list(self.rings.entity_props.get(entity, ()))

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
        self.entity_layer.update(snap, now)
        slow = now - self._last_slow >= 0.25
        if slow:
            self._last_slow = now
            self._update_trail()
        gauge_lines = self.rings.update(snap, getattr(self.session, "task", None), st, slow, self.highlight)
        self.entity_layer.mark(self.rings.entity_of(self.highlight))
        if slow and st is not None:
            head = (
                f"d {float(st.get('d', 0)):.2f} m | z {float(st.get('z', 0)):.2f} m | "
                f"beta {float(st.get('beta', 0)):.1f} cm"
            )
            self.gauge.text = "\n".join([head, *gauge_lines[:4]])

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
        paint(self.trail, BLUE)
        self.trail.visible = True
