"""The fleet console's side of the wire (``console.zlink``): ``FleetClient``, usable without a browser (the
page in ``console.fleetpage``, tests, benchmarks, scripts).

It discovers robots by their liveliness tokens, keeps each one's latest state and status, sends requests to
one robot or to all, and run-stops every robot with one query on ``retask/<fleet>/*/stop``. What it holds
about a robot is what it heard, never a guess: ``live`` (state within ``stale_s``), ``stale`` (silent longer:
a partition or a dead process look the same from here and neither is reported as stopped), and the robot's
own mode from its last status. A robot that comes back (restarted: a new incarnation id; or a partition
healed) is live again at once; a client started later gets the liveliness tokens of the robots already
running. How long a request waits for its reply is its declaration's (``console.commands``: a ``SLOW`` op,
a modification, may take Spot seconds).

Security (docs/fleet.md): with ``security`` the client's Zenoh session talks only TLS with mutual
authentication and applies the fleet's access control (``zlink.acl``) to what it receives, so a state, a
liveliness token or a reply reaches it only from the robot whose certificate owns that key; RUN-STOP ALL
counts a robot as stopped only on its own reply.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from console import commands, zlink
from core.errors import RetaskError
from sim2d.robot.stretch import HEADING_NAME, POSITION_NAMES

log = logging.getLogger("retask.fleet")

STALE_S = 1.0
BEAT_S = 0.5
"""The console's heartbeat period (the robots' deadman, ``console.robotwatch.DEADMAN_S``, is 10 beats)."""
QUERY_TIMEOUT_S = 5.0
MODIFY_TIMEOUT_S = 120.0
"""How long a ``SLOW`` op (``console.commands``: a modification) waits for a robot's reply."""


def reply_timeout(op: str) -> float:
    """Seconds a request for ``op`` waits for its reply: its declaration's lane decides (a ``SLOW`` op,
    e.g. a modification, may take seconds of Spot on the robot; an unknown op gets the robot's refusal)."""
    c = commands.COMMANDS.get(op)
    return MODIFY_TIMEOUT_S if c is not None and c.via is commands.Via.SLOW else QUERY_TIMEOUT_S


@dataclass
class RobotView:
    """What this console knows of one robot (mutated only under ``FleetClient._lock``)."""

    name: str
    alive: bool = False
    state: dict | None = None
    status: dict | None = None
    heard_at: float | None = None  # monotonic, last state or status
    inc: str | None = None
    restarts: int = 0
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=5000))


class FleetClient:
    """The console side of a fleet on Zenoh. Thread-safe; Zenoh callbacks only store what arrives."""

    def __init__(
        self,
        fleet: str,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        stale_s: float = STALE_S,
        token: str | None = None,
        security: zlink.Security | None = None,
    ):
        self.fleet = zlink.check_name(fleet, "fleet")
        if token and security is None:
            # Why: over plain links the token would cross the network in clear to whoever listens
            raise RetaskError("an operator token needs the fleet's certificates (--certs): over --insecure it "
                              "would cross the network in clear", kind="bad_request")
        self.token = token
        self.security = security
        self.name = security.name if security else "console"
        self.roster: tuple[str, ...] = security.robots if security else ()
        self.stale_s = float(stale_s)
        self._lock = threading.Lock()
        self.robots: dict[str, RobotView] = {}
        self._changed = threading.Condition(self._lock)
        self.z = zenoh.open(zlink.config(listen, connect, security))
        self._beat = self.z.declare_publisher(zlink.console_key(self.fleet, self.name))
        self._closed = threading.Event()
        threading.Thread(target=self._heartbeat, name="retask-fleet-beat", daemon=True).start()
        base = f"{zlink.PREFIX}/{self.fleet}/*/"
        self._subs = [
            self.z.declare_subscriber(base + zlink.STATE, self._on_state),
            self.z.declare_subscriber(base + zlink.STATUS, self._on_status),
            self.z.liveliness().declare_subscriber(base + zlink.ALIVE, self._on_alive, history=True),
        ]

    def _heartbeat(self) -> None:
        """Every ``BEAT_S``: this console is here (the robots' deadman counts the silence)."""
        while not self._closed.wait(BEAT_S):
            try:
                self._beat.put(b"{}")
            except zenoh.ZError:
                return

    def close(self) -> None:
        self._closed.set()
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.z.close()

    # ------------------------------------------------------------------ incoming

    def _view(self, name: str) -> RobotView:
        v = self.robots.get(name)
        if v is None:
            v = self.robots[name] = RobotView(name)
        return v

    def _decode(self, sample: Any) -> tuple[str, dict] | None:
        name = zlink.robot_of(sample.key_expr, self.fleet)
        if name is None:
            return None
        try:
            return name, zlink.decode_request(sample.payload)
        except RetaskError:
            return None

    def _on_state(self, sample: Any) -> None:
        got = self._decode(sample)
        if got is None:
            return
        now_wall = time.time()
        name, msg = got
        with self._changed:
            v = self._view(name)
            self._heard(v, msg)
            v.state = msg
            wall = msg.get("wall")
            if isinstance(wall, (int, float)):
                v.latency_ms.append((now_wall - wall) * 1e3)
            self._changed.notify_all()

    def _on_status(self, sample: Any) -> None:
        got = self._decode(sample)
        if got is None:
            return
        name, msg = got
        with self._changed:
            v = self._view(name)
            self._heard(v, msg)
            v.status = msg
            self._changed.notify_all()

    def _heard(self, v: RobotView, msg: dict) -> None:
        v.heard_at = time.monotonic()
        v.alive = True
        inc = msg.get("inc")
        if isinstance(inc, str) and inc != v.inc:
            if v.inc is not None:
                v.restarts += 1
                log.warning("robot %s restarted (incarnation %s -> %s)", v.name, v.inc, inc)
            v.inc = inc

    def _on_alive(self, sample: Any) -> None:
        name = zlink.robot_of(sample.key_expr, self.fleet)
        if name is None:
            return
        with self._changed:
            v = self._view(name)
            v.alive = sample.kind == zenoh.SampleKind.PUT
            if not v.alive:
                log.warning("robot %s: liveliness lost (partition or process gone)", name)
            self._changed.notify_all()

    # ------------------------------------------------------------------ what the console shows

    def condition(self, name: str) -> str:
        """``live``, ``stale`` (no word for ``stale_s``, or its liveliness lost) or ``unknown``."""
        with self._lock:
            v = self.robots.get(name)
            if v is None or v.heard_at is None:
                return "unknown"
            if not v.alive or time.monotonic() - v.heard_at > self.stale_s:
                return "stale"
            return "live"

    def overview(self) -> list[dict]:
        """One row per robot: condition, age, mode, phase, banner, warnings, pose (a console's list)."""
        rows = []
        with self._lock:
            views = sorted(self.robots.values(), key=lambda v: v.name)
        for v in views:
            st, su = v.state or {}, v.status or {}
            age = None if v.heard_at is None else time.monotonic() - v.heard_at
            rows.append(
                {
                    "robot": v.name,
                    "condition": self.condition(v.name),
                    "age_s": age,
                    "alive": v.alive,
                    "restarts": v.restarts,
                    "inc": v.inc,
                    "t": st.get("t"),
                    "mode": st.get("mode") or su.get("mode"),
                    "phase": su.get("phase"),
                    "banner": su.get("banner"),
                    "warnings": su.get("warnings") or [],
                    "pose": [st.get(k) for k in (*POSITION_NAMES, HEADING_NAME)],
                }
            )
        return rows

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self.robots)

    def view(self, name: str) -> RobotView | None:
        with self._lock:
            return self.robots.get(name)

    def wait_for(self, pred, timeout: float) -> bool:
        """Wait until ``pred(client)`` holds (re-checked on every message and every 0.1 s)."""
        deadline = time.monotonic() + timeout
        while True:
            if pred(self):
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            with self._changed:
                self._changed.wait(min(0.1, left))

    # ------------------------------------------------------------------ outgoing

    def request(self, robot: str, op: str, timeout: float | None = None, **args: Any) -> zlink.Reply:
        """One robot's reply to ``op`` (raises RetaskError if it does not answer within ``timeout``)."""
        zlink.check_name(robot, "robot")
        timeout = timeout or reply_timeout(op)
        replies = zlink.query(self.z, zlink.key(self.fleet, robot, zlink.CMD), self._msg(op, args), timeout, self.fleet)
        if not replies:
            raise RetaskError(f"robot {robot} did not answer {op} within {timeout:g} s", kind="unreachable")
        return replies[0]

    def send_raw(self, robot: str, payload: bytes, timeout: float = QUERY_TIMEOUT_S) -> list[zlink.Reply]:
        return zlink.query(self.z, zlink.key(self.fleet, robot, zlink.CMD), payload, timeout, self.fleet)

    def request_all(self, op: str, timeout: float | None = None, **args: Any) -> dict[str, zlink.Reply]:
        """``op`` to every robot at once (one query on ``retask/<fleet>/*/cmd``): replies by robot."""
        timeout = timeout or reply_timeout(op)
        key_expr = zlink.key(self.fleet, "*", zlink.CMD)
        return {r.robot: r for r in zlink.query(self.z, key_expr, self._msg(op, args), timeout, self.fleet)}

    def _msg(self, op: str, args: dict) -> dict:
        return self._signed({"op": op, **args})

    def _signed(self, body: dict) -> dict:
        """``body`` with this console's token (every ``cmd`` request; only over authenticated links)."""
        return {**body, **({"token": self.token} if self.token else {})}

    def run_stop_all(self, reason: str = "operator pressed RUN-STOP (fleet console)", timeout: float = 2.0) -> dict:
        """Run-stop every robot with one query; ``{"stopped": [...], "missing": [...], "authenticated"}``.

        A robot counts as stopped only on its own ``ok`` reply: the name is read from the key the reply came
        on (``zlink.parse_reply``), and with certificates the access control lets only robot rN's session
        reply on rN's key, so another party's answer never confirms rN. ``missing`` ("not confirmed"): every
        robot of the roster (the certificates' ``fleet.json``) or heard from that did not confirm. No token:
        stopping is the safe direction, every console may (releasing it needs the token)."""
        key_expr = zlink.key(self.fleet, "*", zlink.STOP)
        replies = zlink.query(self.z, key_expr, {"reason": reason}, timeout, self.fleet)
        stopped = sorted({r.robot for r in replies if r.ok})
        expected = set(self.roster) | set(self.names())
        return {"stopped": stopped, "missing": sorted(expected - set(stopped)), "replies": replies,
                "authenticated": self.security is not None}

    def latency_ms(self) -> list[float]:
        with self._lock:
            return [x for v in self.robots.values() for x in v.latency_ms]
