"""The 2-D lab in pymunk: a differential-drive Stretch base, walls, cones, objects and depots.

- The base is a dynamic circle driven through ``body.velocity_func`` with the unicycle command from
  :func:`sim2d.robot.stretch.wheel_command`, recomputed every substep (setting ``body.velocity`` from outside the
  step lets the body sink into and tunnel through obstacles). Walls (segments) and cones (static
  circles) collide physically; every contact that begins is counted in ``World.contacts``.
- Arm extension d, lift z and gripper aperture beta are kinematic joints: rates clipped to their speed limits,
  positions clipped to their ranges.
- Objects and depots are entities the arm reaches over; they do not block the base. Closing the gripper
  (beta falling below ``grasp_beta``) with the tip within ``grasp_planar_tol`` (planar) and ``grasp_z_tol``
  (height) of an object attaches it; a held object follows the tip (its z is the lift height). Opening
  (beta rising above ``release_beta``) releases it onto the depot under the tip (its z becomes the depot top,
  ``placed_on`` records the depot) or onto the floor (z = 0, ``placed_on = "floor"``). Moving a depot carries
  the objects placed on it.
- A non-finite control, a non-finite state or a base outside the arena raises ``RetaskError(kind="runstop")``.
- ``halt`` (a ``threading.Event``, owned by the Session's run-stop latch): while it is set the world applies
  u = 0 — checked at every physics substep, so a RUN-STOP pressed while a control step is being computed or
  applied is obeyed without waiting for that step — and reports a zero command (``commanded``, ``unicycle``).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Mapping

import numpy as np
import pymunk

from core.clock import step_time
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

CT_ROBOT, CT_WALL, CT_CONE, CT_PEER = 1, 2, 3, 4
_OUTSIDE_TOL = 0.5  # m the base may be outside the arena (numerically) before a runstop
_STILL = np.zeros(6)
_STILL.setflags(write=False)
_seg_point_dist = seg_point_dist  # (the scenario reader's name for it)


class World:
    """One lab: physics, joints, grasping. Not thread-safe on its own (the Session holds the lock).
    The first implementation of ``sim2d.robot.interface.RobotBackend`` (``"pymunk"``)."""

    name = "pymunk"

    def __init__(
        self,
        arena: tuple[float, float],
        robot: RobotStart,
        entities: Iterable[EntitySpec] = (),
        walls: Iterable[Wall] = (),
        *,
        limits: StretchLimits = DEFAULT_LIMITS,
        dt: float = 0.05,
        substep: float = 1 / 200,
        accel_limit: bool = False,
        halt: threading.Event | None = None,
    ):
        if not (math.isfinite(dt) and dt > 0):
            raise RetaskError(f"dt must be a positive number of seconds, got {dt!r}")
        self.arena = (float(arena[0]), float(arena[1]))
        self.limits = limits
        self.dt = float(dt)
        self.substeps = max(1, int(round(self.dt / substep)))
        self._h = self.dt / self.substeps
        self.accel_limit = accel_limit
        self.halt = halt
        self.walls = tuple(walls)
        self.steps = 0
        """Control steps taken: the clock (``t`` is made from it, core.clock.step_time, so it never drifts)."""
        self.t = 0.0
        self.contacts = {"wall": 0, "cone": 0}
        self.in_contact: set[str] = set()
        self.last_event: str | None = None  # "grasp obj1" / "release obj1 on dep1"
        self._robot_start = robot

        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = 20
        self.space = space
        # arena boundary + interior walls
        self._boundary = arena_walls(self.arena)
        for wall in self._boundary + self.walls:
            seg = pymunk.Segment(space.static_body, wall.a, wall.b, wall.thickness / 2)
            seg.collision_type = CT_WALL
            seg.friction = 0.0
            seg.elasticity = 0.0
            space.add(seg)

        L = limits
        mass = 50.0
        body = pymunk.Body(mass, pymunk.moment_for_circle(mass, 0, L.base_radius))
        shape = pymunk.Circle(body, L.base_radius)
        shape.collision_type = CT_ROBOT
        shape.friction = 0.0
        shape.elasticity = 0.0
        body.velocity_func = self._velocity_func
        space.add(body, shape)
        self.body = body
        self.shape = shape

        self.entities_: dict[str, Entity] = {}
        self._cone_bodies: dict[str, pymunk.Body] = {}
        self._peer_bodies: dict[str, pymunk.Body] = {}
        for e in entities:
            self._add_entity(e)

        space.on_collision(CT_ROBOT, CT_WALL, begin=self._begin, separate=self._separate, data="wall")
        space.on_collision(CT_ROBOT, CT_CONE, begin=self._begin, separate=self._separate, data="cone")
        space.on_collision(CT_ROBOT, CT_PEER, begin=self._begin, separate=self._separate, data="peer")

        self._cmd = np.zeros(6)
        self._v = 0.0
        self._w = 0.0
        self._wheels = [0.0, 0.0]
        self.held: str | None = None
        self._set_robot(robot)
        self._check_start()

    # ------------------------------------------------------------ set-up

    def _add_entity(self, e: EntitySpec) -> None:
        if e.kind not in KINDS and e.kind != PEER:
            raise RetaskError(f"entity {e.name!r}: unknown kind {e.kind!r} (expected one of {', '.join(KINDS)})")
        if e.name in self.entities_ or e.name == "robot":
            raise RetaskError(f"entity {e.name!r} defined twice")
        ent = Entity(e, float(e.x), float(e.y), float(e.z))
        if e.kind != PEER:  # a peer is where the network says it is
            self._check_place(ent, ent.x, ent.y)
        self.entities_[e.name] = ent
        if e.kind == "cone":
            body = pymunk.Body(body_type=pymunk.Body.STATIC)
            body.position = (ent.x, ent.y)
            circ = pymunk.Circle(body, ent.radius)
            circ.collision_type = CT_CONE
            circ.friction = 0.0
            circ.elasticity = 0.0
            self.space.add(body, circ)
            self._cone_bodies[e.name] = body

    def _set_robot(self, r: RobotStart) -> None:
        L = self.limits
        self.body.position = (float(r.x), float(r.y))
        self.body.angle = float(r.theta)
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(self.body)
        self.d = min(L.d_max, max(L.d_min, float(r.d)))
        self.z = min(L.z_max, max(L.z_min, float(r.z)))
        self.beta = min(L.beta_max, max(L.beta_min, float(r.beta)))
        self._v = self._w = 0.0
        self._wheels = [0.0, 0.0]

    def _check_start(self) -> None:
        x, y = self.body.position
        r = self.limits.base_radius
        w, h = self.arena
        if not (r <= x <= w - r and r <= y <= h - r):
            raise RetaskError(f"robot start ({x:g}, {y:g}) is outside the arena {w:g} x {h:g} m")
        for wall in self.walls:
            if _seg_point_dist(wall.a, wall.b, (x, y)) < r + wall.thickness / 2:
                raise RetaskError(f"robot start ({x:g}, {y:g}) overlaps a wall {wall.a}-{wall.b}")
        for e in self.entities_.values():
            if e.kind == "cone" and math.hypot(e.x - x, e.y - y) < r + e.radius:
                raise RetaskError(f"robot start ({x:g}, {y:g}) overlaps cone {e.name!r}")

    def _check_place(self, e: Entity, x: float, y: float) -> None:
        if not (math.isfinite(x) and math.isfinite(y)):
            raise RetaskError(f"{e.name}: position must be finite numbers, got ({x!r}, {y!r})")
        w, h = self.arena
        if not (e.radius <= x <= w - e.radius and e.radius <= y <= h - e.radius):
            raise RetaskError(f"{e.name}: ({x:g}, {y:g}) is outside the arena 0..{w:g} x 0..{h:g} m")
        for wall in self.walls:
            if _seg_point_dist(wall.a, wall.b, (x, y)) < e.radius + wall.thickness / 2:
                raise RetaskError(f"{e.name}: ({x:g}, {y:g}) is inside the wall {wall.a}-{wall.b}")

    # ------------------------------------------------------------ physics callbacks

    def _velocity_func(self, body, gravity, damping, dt) -> None:
        th = body.angle
        body.velocity = (self._v * math.cos(th), self._v * math.sin(th))
        body.angular_velocity = self._w

    def _begin(self, arbiter, space, data) -> None:
        self.contacts[data] = self.contacts.get(data, 0) + 1
        self.in_contact.add(data)

    def _separate(self, arbiter, space, data) -> None:
        self.in_contact.discard(data)

    # ------------------------------------------------------------ stepping

    def step(self, u) -> None:
        """Apply control u = [vx, vy, omega, vd, vz, vbeta] for one control period ``dt`` (u = 0 while halted)."""
        u = np.asarray(u, dtype=float)
        if u.shape != (6,):
            raise RetaskError(f"control must have 6 components, got shape {u.shape}", kind="runstop")
        if not np.all(np.isfinite(u)):
            self._v = self._w = 0.0
            self._wheels = [0.0, 0.0]
            raise RetaskError(f"runstop: non-finite control {u.tolist()}", kind="runstop")
        halt = self.halt
        if halt is not None and halt.is_set():
            u = _STILL
            self._hold_still()
        L = self.limits
        h = self._h
        vx, vy, om = float(u[0]), float(u[1]), float(u[2])
        vd, vz, vb = clip_joint_rates(u, L)  # the predictor's model clips with the same function
        half = L.track / 2
        dw = L.base_accel * h
        beta0 = self.beta
        for _ in range(self.substeps):
            if halt is not None and u is not _STILL and halt.is_set():  # engaged mid-step: still from here on
                u = _STILL
                vx = vy = om = vd = vz = vb = 0.0
                self._hold_still()
            v, w = wheel_command(self.body.angle, vx, vy, om, L)
            if self.accel_limit:
                lt, rt = v - w * half, v + w * half
                wl, wr = self._wheels
                wl += min(dw, max(-dw, lt - wl))
                wr += min(dw, max(-dw, rt - wr))
                self._wheels[0], self._wheels[1] = wl, wr
                v, w = (wl + wr) / 2, (wr - wl) / L.track
            self._v, self._w = v, w
            self.space.step(h)
            self.d = min(L.d_max, max(L.d_min, self.d + vd * h))
            self.z = min(L.z_max, max(L.z_min, self.z + vz * h))
            self.beta = min(L.beta_max, max(L.beta_min, self.beta + vb * h))
        self.steps += 1
        self.t = step_time(self.steps, self.dt)  # Why not t += dt: 320 sums of 0.05 are 16.000000000000092
        self._cmd[:] = u
        self._gripper(beta0)
        if self.held is not None:
            self._follow_tip(self.entities_[self.held])
        self._check_state()

    def _hold_still(self) -> None:
        """Zero the base's velocity before the next substep (pymunk moves a body by the velocity it has
        before ``velocity_func`` runs). With ``accel_limit`` the wheels ramp down at the limit instead."""
        if not self.accel_limit:
            self._v = self._w = 0.0
            self.body.velocity = (0.0, 0.0)
            self.body.angular_velocity = 0.0

    def _gripper(self, beta0: float) -> None:
        L = self.limits
        self.last_event = None
        if self.held is None and beta0 >= L.grasp_beta > self.beta:
            tx, ty, tz = self.tip()
            best, bd = None, math.inf
            for e in self.entities_.values():
                if e.kind != "object":
                    continue
                pd = math.hypot(e.x - tx, e.y - ty)
                if pd <= L.grasp_planar_tol and abs(e.z - tz) <= L.grasp_z_tol and pd < bd:
                    best, bd = e, pd
            if best is not None:
                self.held = best.name
                best.held = True
                best.placed_on = None
                self.last_event = f"grasp {best.name}"
            else:  # closed on nothing: say how far the nearest object was, the run's outcome depends on it
                objs = [(math.hypot(e.x - tx, e.y - ty), e.name) for e in self.entities_.values() if e.kind == "object"]
                near = f" (nearest: {min(objs)[1]}, {min(objs)[0]:.2f} m from the tip)" if objs else ""
                self.last_event = f"grasp-empty: the gripper closed on nothing{near}"
        elif self.held is not None and beta0 <= L.release_beta < self.beta:
            e = self.entities_[self.held]
            self._follow_tip(e)
            e.held = False
            self.held = None
            on = None
            for dep in self.entities_.values():
                if dep.kind == "depot" and math.hypot(dep.x - e.x, dep.y - e.y) <= dep.radius:
                    on = dep
                    break
            if on is not None:
                e.z = on.z
                e.placed_on = on.name
            else:
                e.z = 0.0
                e.placed_on = "floor"
            self.last_event = f"release {e.name} on {e.placed_on}"

    def _follow_tip(self, e: Entity) -> None:
        tx, ty, tz = self.tip()
        e.x, e.y, e.z = tx, ty, tz

    def _check_state(self) -> None:
        x, y = self.body.position
        th = self.body.angle
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            self._v = self._w = 0.0
            raise RetaskError(f"runstop: non-finite base state ({x}, {y}, {th})", kind="runstop")
        w, h = self.arena
        tol = _OUTSIDE_TOL
        if not (-tol <= x <= w + tol and -tol <= y <= h + tol):
            self._v = self._w = 0.0
            raise RetaskError(f"runstop: base ({x:.3f}, {y:.3f}) left the arena {w:g} x {h:g} m", kind="runstop")

    # ------------------------------------------------------------ queries

    def state(self) -> np.ndarray:
        """Robot state ``[x, y, theta, d, z, beta]`` (see sim2d.robot.stretch for units)."""
        x, y = self.body.position
        return np.array([x, y, self.body.angle, self.d, self.z, self.beta], dtype=float)

    def tip(self) -> tuple[float, float, float]:
        x, y = self.body.position
        ax, ay = arm_direction(self.body.angle)
        return x + self.d * ax, y + self.d * ay, self.z

    @property
    def halted(self) -> bool:
        """True while the run-stop latch is engaged: the world applies (and reports) u = 0."""
        return self.halt is not None and self.halt.is_set()

    def commanded(self) -> np.ndarray:
        """The control the world applies now: the last step's u, or zero while halted (read-only array)."""
        return _STILL if self.halted else self._cmd

    def unicycle(self) -> tuple[float, float]:
        """The (v, w) applied in the last substep; (0, 0) while halted (the base is commanded still)."""
        if self.halted and not self.accel_limit:
            return 0.0, 0.0
        return self._v, self._w

    def wheel_speeds(self) -> tuple[float, float]:
        v, w = self.unicycle()
        return wheel_speeds(v, w, self.limits)

    def entities(self) -> dict[str, dict]:
        return {name: e.as_dict() for name, e in self.entities_.items()}

    def entity(self, name: str) -> Entity:
        try:
            return self.entities_[name]
        except KeyError:
            raise RetaskError(f"unknown entity {name!r} (known: {', '.join(self.entities_) or 'none'})") from None

    def env_filler(self, layout: Iterable[tuple[str, str]]):
        """A fast function writing entity attributes into a preallocated env vector laid out as ``layout``."""
        return env_filler(self.entities_, layout)

    def physics(self) -> dict:
        """Nothing beyond the state: the base follows its command exactly (no slip, no inertia)."""
        return {}

    def frames(self) -> tuple[Frame, ...]:
        """No links beyond the state's base, lift and gripper (the lab is planar)."""
        return ()

    # ------------------------------------------------------------ edits while running

    def move(self, name: str, x: float, y: float) -> None:
        """Move an entity (the paper moves depots and places cones while running). Refuses bad places."""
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
            rx, ry = self.body.position
            if math.hypot(rx - x, ry - y) < self.limits.base_radius + e.radius:
                raise RetaskError(f"{name}: ({x:g}, {y:g}) overlaps the robot")
            body = self._cone_bodies[name]
            body.position = (x, y)
            self.space.reindex_shapes_for_body(body)
        dx, dy = x - e.x, y - e.y
        e.x, e.y = x, y
        if e.kind == "depot":
            for o in self.entities_.values():
                if o.placed_on == name:
                    o.x += dx
                    o.y += dy

    def set_peer(self, name: str, x: float, y: float, *, obstacle: bool) -> bool:
        """Place peer robot ``name`` at (x, y); ``obstacle`` makes it a static circle the base collides with.

        Why an obstacle only when asked: a fresh peer drives in its own process and world, and a body here
        moved from outside would shove this robot; a stale one stays put at its last known position, so
        this robot must not drive through it. Returns whether it is an obstacle now (never while it
        overlaps this robot's base: that would throw the base out of the overlap).
        """
        e = self.entity(name)
        if e.kind != PEER:
            raise RetaskError(f"{name} is not a peer robot")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise RetaskError(f"{name}: peer position must be finite, got ({x!r}, {y!r})")
        e.x, e.y = float(x), float(y)
        body = self._peer_bodies.get(name)
        rx, ry = self.body.position
        if obstacle and math.hypot(rx - e.x, ry - e.y) < self.limits.base_radius + e.radius:
            obstacle = False
        if obstacle and body is None:
            body = pymunk.Body(body_type=pymunk.Body.STATIC)
            body.position = (e.x, e.y)
            circ = pymunk.Circle(body, e.radius)
            circ.collision_type = CT_PEER
            circ.friction = circ.elasticity = 0.0
            self.space.add(body, circ)
            self._peer_bodies[name] = body
        elif obstacle and body is not None and tuple(body.position) != (e.x, e.y):
            body.position = (e.x, e.y)
            self.space.reindex_shapes_for_body(body)
        elif not obstacle and body is not None:
            self.space.remove(body, *body.shapes)
            del self._peer_bodies[name]
        return obstacle

    def reset(self, robot: RobotStart | None = None, entities: Mapping[str, Entity] | None = None) -> None:
        """Back to a start: robot pose and joints, entity positions (from a scenario: a fresh World)."""
        self.steps = 0
        self.t = 0.0
        self.contacts = {"wall": 0, "cone": 0}
        self.in_contact.clear()
        self.held = None
        self.last_event = None
        if entities is not None:
            for name, src in entities.items():
                e = self.entities_[name]
                e.x, e.y, e.z, e.placed_on, e.held = src.x, src.y, src.z, src.placed_on, False
                if name in self._cone_bodies:
                    self._cone_bodies[name].position = (e.x, e.y)
                    self.space.reindex_shapes_for_body(self._cone_bodies[name])
        self._set_robot(robot or self._robot_start)
        self._check_start()
