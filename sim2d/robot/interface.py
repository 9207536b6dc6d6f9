"""The robot interface: what the task (session, executor, log, monitor, API, page) needs of the thing that moves.

One control step of the paper's Algo. 1 reads the robot's state vector and the entities, computes u, and
hands u to whatever moves for one control period. :class:`RobotBackend` is that boundary; the pymunk lab
(``sim2d.robot.pymunk_lab.World``, ``"pymunk"``) and the 3-D Stretch in MuJoCo
(``sim2d.robot.mujoco_stretch.MujocoWorld``,
``"mujoco"``) implement it, and nothing above it (``sim2d.task.session``, the runner, the console) knows which one
runs. A third backend (a real Stretch through ``hello-robot-stretch-body``, a ROS 2 driver) implements the
same members; docs/design.md lists what each must guarantee.

The frozen value types a backend is built from (``EntitySpec``, ``Wall``, ``RobotStart``) and the running
``Entity`` it reports live here, so a backend imports this module, ``sim2d.robot.stretch`` and ``core`` only.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from sim2d.robot.stretch import StretchLimits

BACKENDS = ("pymunk", "mujoco")
"""The backends a session, ``retask sim``, ``retask console`` and ``retask robot`` take by name."""
DEFAULT_BACKEND = "pymunk"
KINDS = ("object", "depot", "cone")
PEER = "peer"
"""Kind of another fleet robot seen from this one: its position comes over the network (console.robot), it is
not declared in a scenario's entities, and it is a physical obstacle only while its position is stale."""


@dataclass(frozen=True)
class EntitySpec:
    """A named thing of the lab as a scenario declares it (where it starts). ``z`` is the grasp height
    (objects) or top height (depots) in metres."""

    name: str
    kind: str
    x: float
    y: float
    z: float = 0.0
    radius: float = 0.05
    height: float = 0.0
    """Drawn height (m): a depot's table, a cone's height; an object's z is its grasp height."""


@dataclass(eq=False)
class Entity:
    """An entity in the running world: where it is now, what it was put on, whether it is held. What it
    is (name, kind, radius) is its declaration's (``spec``)."""

    spec: EntitySpec
    x: float
    y: float
    z: float
    placed_on: str | None = None
    held: bool = False

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def kind(self) -> str:
        return self.spec.kind

    @property
    def radius(self) -> float:
        return self.spec.radius

    def as_dict(self) -> dict:
        return {
            "kind": self.kind,
            "x": self.x,
            "y": self.y,
            "z": self.z,
            "radius": self.radius,
            "placed_on": self.placed_on,
            "held": self.held,
        }


@dataclass(frozen=True)
class Wall:
    a: tuple[float, float]
    b: tuple[float, float]
    thickness: float = 0.1


@dataclass(frozen=True)
class RobotStart:
    x: float
    y: float
    theta: float = 0.0
    d: float = 0.1
    z: float = 0.5
    beta: float = 6.0

    def vector(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta, self.d, self.z, self.beta], dtype=float)


@dataclass(frozen=True)
class Frame:
    """A link frame of the robot as a backend measures it: ``child``'s pose in ``parent`` (metres, and a
    unit quaternion w, x, y, z). The log's /tf carries them beside the state's base, lift and gripper."""

    parent: str
    child: str
    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float]


def arena_walls(arena: tuple[float, float]) -> tuple[Wall, ...]:
    """The four walls around a ``(width, height)`` arena with its origin at (0, 0)."""
    w, h = arena
    return (
        Wall((0.0, 0.0), (w, 0.0)),
        Wall((w, 0.0), (w, h)),
        Wall((w, h), (0.0, h)),
        Wall((0.0, h), (0.0, 0.0)),
    )


def seg_point_dist(a, b, p) -> float:
    """Distance from point p to the segment a-b (all planar)."""
    ax, ay = a
    bx, by = b
    px, py = p
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / ll))
    return math.hypot(px - ax - t * dx, py - ay - t * dy)


@runtime_checkable
class RobotBackend(Protocol):
    """The thing that moves, as the task sees it. Not thread-safe on its own: the Session holds its lock
    around every call except reading ``halt`` (the run-stop latch), which the backend polls by itself.

    Guarantees every backend gives (tests/test_backends.py checks them on each):
    - ``step(u)`` applies u = [vx, vy, omega, vd, vz, vbeta] for one control period ``dt`` and advances
      ``t`` by ``dt``; a control of the wrong shape or a non-finite one, a non-finite state or a base
      outside the arena raises ``RetaskError(kind="runstop")``.
    - RUN-STOP: while ``halt`` is set the backend commands u = 0, checked at every physics substep (or
      every driver cycle), so a latch engaged during a step is obeyed inside it; ``commanded()`` and
      ``unicycle()`` then report zero.
    - ``state()`` is the measured state vector (sim2d.robot.stretch units), ``entities_`` the measured entities;
      ``held`` / ``Entity.placed_on`` / ``last_event`` ("grasp obj1", "release obj1 on dep1",
      "grasp-empty: ...") report grasping; ``contacts`` counts contacts begun per obstacle kind and
      ``in_contact`` holds the kinds touched now; ``limits`` are the joint ranges and rates it enforces.
    - ``physics()``: what the backend measured beyond the state (slip, tracking errors); {} if nothing.
    - ``frames()``: the robot's link frames it measures beyond the state's (the URDF's links on MuJoCo);
      () when the state is all there is.
    """

    name: str
    """The backend's name (one of ``BACKENDS``)."""
    arena: tuple[float, float]
    walls: tuple[Wall, ...]
    limits: StretchLimits
    dt: float
    t: float
    halt: threading.Event | None
    held: str | None
    contacts: dict[str, int]
    in_contact: set[str]
    last_event: str | None
    entities_: dict[str, Entity]

    def step(self, u) -> None: ...

    def state(self) -> np.ndarray: ...

    def tip(self) -> tuple[float, float, float]: ...

    @property
    def halted(self) -> bool: ...

    def commanded(self) -> np.ndarray: ...

    def unicycle(self) -> tuple[float, float]: ...

    def wheel_speeds(self) -> tuple[float, float]: ...

    def entities(self) -> dict[str, dict]: ...

    def entity(self, name: str) -> Entity: ...

    def env_filler(self, layout: Iterable[tuple[str, str]]) -> Callable[[np.ndarray], np.ndarray]: ...

    def move(self, name: str, x: float, y: float) -> None: ...

    def set_peer(self, name: str, x: float, y: float, *, obstacle: bool) -> bool: ...

    def reset(self, robot: RobotStart | None = None, entities: Mapping[str, Entity] | None = None) -> None: ...

    def physics(self) -> dict: ...

    def frames(self) -> tuple[Frame, ...]: ...


def env_filler(entities: Mapping[str, Entity], layout: Iterable[tuple[str, str]]):
    """A fast function writing entity attributes into a preallocated env vector laid out as ``layout``
    (the backends' ``env_filler``: the entities are read at the instant the executor observes)."""
    slots = [(entities[n], a) for n, a in layout]

    def fill(out: np.ndarray) -> np.ndarray:
        for i, (e, a) in enumerate(slots):
            out[i] = getattr(e, a)
        return out

    return fill
