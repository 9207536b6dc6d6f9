"""What a fleet robot (``console.robot``) watches besides its task: its peers and the consoles.

- ``PeerTracker``: every other ``[[robot]]`` of the scenario is a ``peer`` entity of this robot's world,
  placed from its ``state`` messages before each control step (``FleetSession.step``). One silent for
  ``stale_s`` seconds is held at its last known position as an obstacle, with a ``peer-stale`` warning
  until it is heard again.
- ``Deadman``: once a console has been heard, no console heartbeat for ``deadman_s`` seconds and the robot
  run-stops itself (held, u = 0, latched until an operator's resume) — the operator who could stop it over
  the network can no longer, so it takes the safe direction itself.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from sim2d.task.session import Session

log = logging.getLogger("retask.robot")

STALE_S = 1.0
"""Seconds without a peer's state after which it is stale (an obstacle at its last position)."""
DEADMAN_S = 5.0
"""Seconds without any console heartbeat after which a robot that has heard a console run-stops itself."""



@dataclass(frozen=True)
class PeerFix:
    """A peer's last position and when (this process's monotonic clock) it was heard."""

    x: float
    y: float
    at: float


class PeerTracker:
    """Peer positions from the network, applied to the world before a step; staleness with warnings.

    ``heard`` runs on Zenoh's threads, ``apply`` on the control thread under the session lock; a dict
    assignment of an immutable ``PeerFix`` is the whole hand-over.
    """

    def __init__(self, names: Sequence[str], stale_s: float = STALE_S, clock: Callable[[], float] = time.monotonic):
        self.names = tuple(names)
        self.stale_s = float(stale_s)
        self.clock = clock
        self.started = clock()
        self._fix: dict[str, PeerFix] = {}
        self.stale: dict[str, str] = {}  # name -> warning text, while stale

    def heard(self, name: str, x: float, y: float) -> None:
        if name in self.names and math.isfinite(x) and math.isfinite(y):
            self._fix[name] = PeerFix(x, y, self.clock())

    def apply(self, world: Any, on_change: Callable[[str, str | None], None] | None = None) -> None:
        """Place every peer; a stale one becomes an obstacle. ``on_change(name, text|None)`` on transitions."""
        now = self.clock()
        for name in self.names:
            fix = self._fix.get(name)
            age = now - (fix.at if fix else self.started)
            stale = age > self.stale_s
            e = world.entity(name)
            x, y = (fix.x, fix.y) if fix else (e.x, e.y)
            world.set_peer(name, x, y, obstacle=stale)
            if stale and name not in self.stale:
                where = "its last known position" if fix else "its scenario start (never heard)"
                text = f"peer {name} silent for {age:.1f} s: held at ({x:.2f}, {y:.2f}), {where}, as an obstacle"
                self.stale[name] = text
                if on_change:
                    on_change(name, text)
            elif not stale and name in self.stale:
                del self.stale[name]
                if on_change:
                    on_change(name, None)


class FleetSession(Session):
    """A Session whose every step first places the peers (under the session lock, at a step boundary)."""

    peers: PeerTracker | None = None
    on_peer_change: Callable[[str, str | None], None] | None = None

    def step(self, n: int = 1):
        with self.lock:
            if self.peers is not None:
                self.peers.apply(self.world, self.on_peer_change)
            return super().step(n)



class Deadman:
    """Run-stop once when every console has been silent for ``deadman_s`` (armed by the first one heard).

    ``beat`` runs on Zenoh's threads (a console's heartbeat), ``check`` on the robot's heartbeat thread;
    ``fire(reason)`` is the robot's RUN-STOP. ``deadman_s <= 0`` turns it off.
    """

    def __init__(self, deadman_s: float, fire: Callable[[str], None], clock: Callable[[], float] = time.monotonic):
        self.deadman_s = float(deadman_s)
        self._fire = fire
        self._clock = clock
        self._lock = threading.Lock()
        self.heard_at: float | None = None
        """This process's monotonic clock when a console's heartbeat was last heard (None: never)."""
        self._fired = False

    def beat(self) -> None:
        """A console's heartbeat (``retask-console/<fleet>/<console>``; with certificates only consoles' pass)."""
        with self._lock:
            self.heard_at = self._clock()
            self._fired = False

    def check(self, robot: str) -> bool:
        """Fire if the consoles have been silent too long (once per silence); True if it fired now.

        Why a run-stop and not a pause or nothing: a robot no console can reach can no longer be stopped
        from one, so it holds itself (u = 0, latched). It does not release itself when a console is heard
        again: resuming is the operator's act (``resume``, with the token)."""
        with self._lock:
            at = self.heard_at
            if self.deadman_s <= 0 or at is None or self._fired:
                return False
            silent = self._clock() - at
            if silent <= self.deadman_s:
                return False
            self._fired = True
        reason = f"deadman: no console heard for {silent:.1f} s (limit {self.deadman_s:g} s)"
        log.warning("robot %s: %s", robot, reason)
        self._fire(reason)
        return True
