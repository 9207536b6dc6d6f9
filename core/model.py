"""Control-affine robot models: the paper's Eqn. 1, x_{t+1} = f(x) + g(x) u, with box bounds on u.

Models are written in continuous time, xdot = drift(x) + input_matrix(x) u; ``discrete`` gives the
paper's discrete form for a step dt (f(x) = x + dt drift(x), g(x) = dt input_matrix(x)). The CBF-QP
uses the continuous form, the simulator integrates it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Model(Protocol):
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    u_min: np.ndarray
    u_max: np.ndarray

    def drift(self, x: np.ndarray) -> np.ndarray: ...

    def input_matrix(self, x: np.ndarray) -> np.ndarray: ...


def control_weights(model: Model) -> np.ndarray:
    """Per-control cost weights of the QP (a model may define ``control_weights``; default all 1)."""
    w = getattr(model, "control_weights", None)
    return np.ones(len(model.control_names)) if w is None else np.asarray(w, float)


def realized_matrix(model: Model, x: np.ndarray) -> np.ndarray | None:
    """How the plant actually turns u into xdot where that differs from ``input_matrix`` (a model may define
    ``realized_input_matrix``, e.g. a differential drive that moves its base only along its heading while
    the controller commands a holonomic reference point); None: exactly as modelled. Safety rows hold for
    both (core/runtime)."""
    f = getattr(model, "realized_input_matrix", None)
    return None if f is None else np.asarray(f(x), float)


def discrete(model: Model, x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's (f(x), g(x)) for one step of length dt (explicit Euler)."""
    return x + dt * model.drift(x), dt * model.input_matrix(x)


@dataclass(frozen=True)
class PointRobot:
    """Single integrator in the plane with |u_i| <= u_max: the paper's running example."""

    speed: float = 1.0
    state_names: tuple[str, ...] = ("x", "y")
    control_names: tuple[str, ...] = ("vx", "vy")

    @property
    def u_min(self) -> np.ndarray:
        return np.full(2, -self.speed)

    @property
    def u_max(self) -> np.ndarray:
        return np.full(2, self.speed)

    def drift(self, x: np.ndarray) -> np.ndarray:
        return np.zeros(2)

    def input_matrix(self, x: np.ndarray) -> np.ndarray:
        return np.eye(2)
