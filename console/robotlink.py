"""The fleet robot's Zenoh session (keys in ``console.zlink``): what it declares, publishes and hears.

``RobotLink`` owns the session and everything declared on it: the ``state`` publisher (every step's
snapshot; congestion drops, never blocks the loop) and the ``status`` one (when due or changed), the
liveliness token, the peers' ``state`` and the consoles' heartbeat subscribers, and the ``cmd``/``stop``
queryables whose queries ``console.robotdoor.RobotDoor`` serves (one draining thread each). ``open`` declares
it all (start, or the end of a partition), ``close`` undeclares it (a partition, or the end): the robot's
loop keeps executing its task either way.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from console import zlink
from console.robotdoor import RobotDoor
from core.errors import RetaskError
from sim2d.robot.stretch import STATE_NAMES
from sim2d.task.jsonable import jsonable

log = logging.getLogger("retask.robot")

STATUS_PERIOD_S = 0.25
"""Longest gap between two status messages while nothing in them changes."""


class RobotLink:
    """One robot's Zenoh session; thread-safe (the loop, the heartbeat and Zenoh's threads all use it)."""

    def __init__(self, node: Any, door: RobotDoor):
        self.node = node
        """The robot (``console.robot.RobotNode``): its names, endpoints, security, loop, peers and status."""
        self.door = door
        self._z: zenoh.Session | None = None
        self._zlock = threading.Lock()
        self._decl: list[Any] = []
        self._pub_state: Any = None
        self._pub_status: Any = None
        self._pub_lock = threading.Lock()
        self._seq = 0
        self.published_at = 0.0
        """This process's monotonic clock at the last state message (the heartbeat publishes when it is old)."""
        self._status_at = 0.0
        self._status_key: tuple = ()

    @property
    def connected(self) -> bool:
        return self._z is not None

    def open(self) -> None:
        """Open the Zenoh session and declare everything (start, or the end of a partition)."""
        n = self.node
        with self._zlock:
            if self._z is not None:
                return
            z = zenoh.open(zlink.config(n.listen, n.connect, n.security))
            k = lambda leaf: zlink.key(n.fleet, n.robot, leaf)  # noqa: E731
            self._pub_state = z.declare_publisher(k(zlink.STATE), congestion_control=zenoh.CongestionControl.DROP)
            self._pub_status = z.declare_publisher(k(zlink.STATUS))
            cmd = z.declare_queryable(k(zlink.CMD))
            stop = z.declare_queryable(k(zlink.STOP))
            sub = z.declare_subscriber(f"{zlink.PREFIX}/{n.fleet}/*/{zlink.STATE}", self.on_peer_state)
            beat = z.declare_subscriber(f"{zlink.CONSOLE_PREFIX}/{n.fleet}/*", self.on_console_beat)
            token = z.liveliness().declare_token(k(zlink.ALIVE))
            self._decl = [sub, beat, token, cmd, stop]
            self._z = z
            for name, qable, fn in (("cmd", cmd, self.door.serve_cmd), ("stop", stop, self.door.serve_stop)):
                th = threading.Thread(target=self.door.drain, args=(qable, fn), name=f"retask-robot-{name}",
                                      daemon=True)
                th.start()
            self._status_key = ()  # announce the full status at once
        log.info("robot %s/%s on Zenoh (listen %s, connect %s; %s)", n.fleet, n.robot, n.listen, n.connect,
                 "TLS, mutual authentication, access control" if n.security else "INSECURE plain links")

    def close(self) -> bool:
        """Undeclare everything and close the session; False if it was not open."""
        with self._zlock:
            z, self._z = self._z, None
            decl, self._decl = self._decl, []
        if z is None:
            return False
        for d in decl:
            try:
                d.undeclare()
            except Exception:
                pass
        z.close()
        return True

    # ------------------------------------------------------------------ out: state and status

    def publish(self) -> None:
        """Loop listener (every step's snapshot): state always, status when due or changed."""
        if self._z is None:
            return
        with self._pub_lock:  # the loop thread and the heartbeat/operator threads both refresh
            self._publish_locked()

    def _publish_locked(self) -> None:
        n = self.node
        snap = n.loop.snapshot()
        con = snap.get("console") or {}
        st = snap.get("state") or {}
        self._seq += 1
        self.published_at = time.monotonic()
        state = {
            "robot": n.robot,
            "inc": n.incarnation,
            "seq": self._seq,
            "t": snap.get("t"),
            "wall": time.time(),
            "mode": con.get("mode"),
            "stopped": bool(snap.get("stopped")),
            **{name: st.get(name) for name in STATE_NAMES},
        }
        try:
            self._pub_state.put(zlink.encode(jsonable(state)))
            now = time.monotonic()
            warn = tuple((w.get("kind"), w.get("prop")) for w in snap.get("warnings") or ())
            skey = (state["mode"], snap.get("stopped"), warn, tuple(n.session.peers.stale), snap.get("spec"),
                    len(snap.get("active") or ()), n.busy, str(snap.get("events")))
            if skey != self._status_key or now - self._status_at >= STATUS_PERIOD_S:
                self._status_key, self._status_at = skey, now
                self._pub_status.put(zlink.encode(jsonable(n.status(snap))))
        except zenoh.ZError:  # the session is being closed under us (partition)
            pass

    # ------------------------------------------------------------------ in: peers and consoles

    def on_console_beat(self, sample: Any) -> None:
        """A console's heartbeat (``retask-console/<fleet>/<console>``; with certificates only consoles' pass)."""
        self.node.deadman.beat()

    def on_peer_state(self, sample: Any) -> None:
        """A peer's state message: where it is, for this robot's world (``PeerTracker.heard``)."""
        n = self.node
        name = zlink.robot_of(sample.key_expr, n.fleet)
        if name is None or name == n.robot:
            return
        try:
            msg = zlink.decode_request(sample.payload)
            n.session.peers.heard(name, float(msg["x"]), float(msg["y"]))
        except (RetaskError, KeyError, TypeError, ValueError):
            log.debug("ignoring a malformed state message from %s", name)
