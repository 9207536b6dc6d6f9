"""The names a spec may use: robot state variables, entities with attributes, and default ``let``s.

Why a separate object: the language is robot-agnostic; a scenario (sim2d) or a test supplies the
vocabulary, and the parser validates names against it. The environment (entities) is passed to
compiled predicates as one flat float vector ``env`` laid out by ``env_index``; gradients are taken
with respect to the robot state only, since entities are not controlled.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Vocabulary:
    state: tuple[str, ...]
    """Robot state variable names, in state-vector order (e.g. ``("x", "y")``)."""
    position: tuple[str, str] = ("x", "y")
    """The state names of the planar base position used by ``dist`` and ``bearing``."""
    heading: str | None = None
    """The state name of the base heading used by ``bearing`` (None: bearing is unavailable)."""
    entities: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """Entity name -> attribute names, e.g. ``(("obj1", ("x", "y", "z")),)``; every entity has x and y."""
    lets: tuple[tuple[str, str], ...] = ()
    """Default definitions as expression text, e.g. ``(("d_obj", "dist(obj1)"),)``; a spec's own ``let``s
    override them."""
    events: tuple[str, ...] | None = None
    """The events the world declares: a spec may use only these (an unknown one is a located error with a
    "did you mean"). None: any name is an event (the built-in point robot and hand-made test vocabularies,
    e.g. the paper's ``alarm``)."""
    _env_index: dict = field(default=None, compare=False, repr=False, hash=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        idx: dict[tuple[str, str], int] = {}
        for ent, attrs in self.entities:
            for a in attrs:
                idx[(ent, a)] = len(idx)
        object.__setattr__(self, "_env_index", idx)

    def to_dict(self) -> dict:
        """JSON-able form (a run log records the vocabulary, so the log alone can be re-checked)."""
        return {"state": list(self.state), "position": list(self.position), "heading": self.heading,
                "entities": [[e, list(a)] for e, a in self.entities], "lets": [list(kv) for kv in self.lets],
                "events": None if self.events is None else list(self.events)}

    @classmethod
    def from_dict(cls, d: Mapping) -> Vocabulary:
        """Inverse of :meth:`to_dict`; raises KeyError/TypeError/ValueError on a malformed record."""
        ev = d.get("events")
        return cls(state=tuple(map(str, d["state"])), position=(str(d["position"][0]), str(d["position"][1])),
                   heading=None if d.get("heading") is None else str(d["heading"]),
                   entities=tuple((str(e), tuple(map(str, a))) for e, a in d.get("entities", ())),
                   lets=tuple((str(n), str(t)) for n, t in d.get("lets", ())),
                   events=None if ev is None else tuple(map(str, ev)))

    @property
    def entity_names(self) -> tuple[str, ...]:
        return tuple(e for e, _ in self.entities)

    def attributes(self, entity: str) -> tuple[str, ...]:
        for e, attrs in self.entities:
            if e == entity:
                return attrs
        raise KeyError(entity)

    def state_index(self, name: str) -> int:
        return self.state.index(name)

    def env_index(self, entity: str, attr: str) -> int:
        """Index of ``entity.attr`` in the flat environment vector."""
        return self._env_index[(entity, attr)]

    @property
    def env_size(self) -> int:
        return len(self._env_index)

    def env_vector(self, values: Mapping[str, Mapping[str, float]]):
        """Flatten ``{"obj1": {"x": 1, "y": 2, "z": 0.5}, ...}`` into the env vector (missing -> 0)."""
        import numpy as np

        out = np.zeros(self.env_size)
        for (ent, attr), i in self._env_index.items():
            out[i] = float(values.get(ent, {}).get(attr, 0.0))
        return out


POINT_ROBOT = Vocabulary(state=("x", "y"))
"""The built-in vocabulary for tests and ``retask check`` without a scenario: a 2-D point robot."""
