"""``retask robot``: one robot of a fleet as a process — its Session and control loop, its MCAP log, Zenoh I/O.

The robot runs exactly what the single-robot console runs: a ``sim2d.task.session.Session`` stepped by a
``console.loop.ControlLoop`` at real time. Zenoh only carries requests in and state out (keys in
``console.zlink``), so a modification sent over Zenoh goes through ``Session.modify`` — validated, switched
in at a step boundary and written to the log — and the reply leaves only after that call has returned.

Threads: the control loop; one thread per queryable (``cmd`` and ``stop``) draining Zenoh's channel, so a
run-stop never queues behind anything; a modification worker (Spot can take seconds; events, moves and
pause keep being served meanwhile); Zenoh's own threads for the peer subscriber.

Peers: every other ``[[robot]]`` of the scenario is a ``peer`` entity of this robot's world, placed from
its ``state`` messages before each control step. One silent for ``stale_s`` seconds is held at its last
known position as an obstacle, and the robot warns (``peer-stale``) until it is heard again.

The robot never needs a console to start: with no one connected it executes its task. Once a console has
been heard, the robot keeps its own deadman: no console heartbeat for ``deadman_s`` (default 5 s) and it
run-stops itself (held, u = 0, latched until an operator's resume) — the operator who could stop it over the
network can no longer, so it takes the safe direction itself. SIGUSR1 closes its Zenoh session (a network
partition, for tests and drills), SIGUSR2 opens it again; SIGTERM/SIGINT end it cleanly (the MCAP log is
finished).

Security (docs/fleet.md): with ``security`` (``--certs DIR``, the default) the session talks only TLS with
mutual authentication under the fleet's CA, and Zenoh's access control (``zlink.acl``) lets in only what a
peer's certificate allows; ``--insecure`` is plain TCP, announced in the log (a ``/warning`` record) and on
every console page.
"""

from __future__ import annotations

import argparse
import hmac
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from console import commands, fleetcerts, zlink
from console.commands import Right, Via
from console.loop import ControlLoop, time_slack
from console.wire import error_dict, fleet_token
from core.errors import RetaskError
from retask_static import resolve
from sim2d.robot.interface import BACKENDS, PEER
from sim2d.robot.scenario import Scenario, load_scenario
from sim2d.robot.stretch import STATE_NAMES
from sim2d.task.jsonable import jsonable
from sim2d.task.mcap_log import McapLog
from sim2d.task.session import Session

log = logging.getLogger("retask.robot")

STALE_S = 1.0
"""Seconds without a peer's state after which it is stale (an obstacle at its last position)."""
STATUS_PERIOD_S = 0.25
HEARTBEAT_S = 0.2
"""Longest gap between two state messages while the loop is not stepping (paused, run-stopped)."""
DEADMAN_S = 5.0
"""Seconds without any console heartbeat after which a robot that has heard a console run-stops itself."""


# ---------------------------------------------------------------------------------------------- peers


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


# ---------------------------------------------------------------------------------------------- the node


class RobotNode:
    """One robot: ``start()`` opens Zenoh and starts the loop; ``close()``; ``partition()``/``rejoin()``."""

    def __init__(
        self,
        scenario: Scenario,
        robot: str,
        fleet: str,
        *,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        log_path: str | None = None,
        dt: float = 0.05,
        stale_s: float = STALE_S,
        paused: bool = False,
        token: str | None = None,
        security: zlink.Security | None = None,
        deadman_s: float = DEADMAN_S,
    ):
        self.robot = zlink.check_name(robot, "robot")
        if token and security is None:
            # Why: over plain links the token every console sends would cross in clear to whoever listens
            raise RetaskError("an operator token needs the fleet's certificates (--certs): over --insecure it "
                              "would cross the network in clear", kind="bad_request")
        if security is not None and security.name != robot:
            raise RetaskError(f"robot {robot} given the certificate of {security.name!r}", kind="bad_request")
        self.token = token
        self.security = security
        self.deadman_s = float(deadman_s)
        self._console_at: float | None = None  # monotonic: the last console heartbeat heard
        self._deadman_fired = False
        self.fleet = zlink.check_name(fleet, "fleet")
        self.scenario = scenario.for_robot(robot)
        self.listen, self.connect = tuple(listen), tuple(connect)
        zlink.config(self.listen, self.connect, security)  # endpoint errors now, not in a thread
        self.incarnation = uuid.uuid4().hex[:12]
        self.mcap = McapLog(log_path) if log_path else None
        self.session = FleetSession(self.scenario, dt=dt, log=self.mcap)
        peers = [e.name for e in self.scenario.entities if e.kind == PEER]
        self.session.peers = PeerTracker(peers, stale_s)
        self.session.on_peer_change = self._peer_changed
        # a snapshot (and a state message) after every step: the loop throttles refreshes to telemetry_hz
        self.loop = ControlLoop(self.session, paused=paused, realtime=True, telemetry_hz=2.0 / dt)
        self._modify_lock = threading.Lock()
        self._modq: queue.Queue = queue.Queue()
        self._z: zenoh.Session | None = None
        self._zlock = threading.Lock()
        self._decl: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._seq = 0
        self._published_at = 0.0
        self._pub_lock = threading.Lock()
        self._status_at = 0.0
        self._status_key: tuple = ()
        self.busy: str | None = None
        self._closed = False
        self.loop.add_listener(self._publish)
        if security is None:
            self._announce_insecure()

    def _announce_insecure(self) -> None:
        text = ("INSECURE: plain Zenoh links (--insecure): nothing a peer says is authenticated, anyone on the "
                "network can publish, answer or listen")
        log.warning("robot %s: %s", self.robot, text)
        if self.mcap is not None:
            with self.session.lock:
                self.mcap.write("/warning", self.session.t, {"kind": "insecure", "text": text, "prop": None,
                                                             "suggestion": "retask fleet certs DIR; --certs DIR"})

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> RobotNode:
        self.rejoin()
        threading.Thread(target=self._modify_worker, name="retask-robot-modify", daemon=True).start()
        threading.Thread(target=self._heartbeat, name="retask-robot-heartbeat", daemon=True).start()
        self.loop.start()
        return self

    def _heartbeat(self) -> None:
        """Paused or run-stopped, the loop takes no snapshot: publish anyway, so consoles see a stopped
        robot as stopped and its peers do not take it for a stale one. Also the deadman's clock."""
        while not self._closed:
            time.sleep(HEARTBEAT_S / 2)
            self._check_deadman()
            if self._z is not None and time.monotonic() - self._published_at > HEARTBEAT_S:
                try:
                    self.loop.refresh()
                except Exception:
                    log.exception("heartbeat refresh failed")

    def _console_beat(self, sample: Any) -> None:
        """A console's heartbeat (``retask-console/<fleet>/<console>``; with certificates only consoles' pass)."""
        self._console_at = time.monotonic()
        self._deadman_fired = False

    def _check_deadman(self) -> None:
        """Run-stop once when every console has been silent for ``deadman_s`` (armed by the first one heard).

        Why a run-stop and not a pause or nothing: a robot no console can reach can no longer be stopped
        from one, so it holds itself (u = 0, latched). It does not release itself when a console is heard
        again: resuming is the operator's act (``resume``, with the token)."""
        at = self._console_at
        if self.deadman_s <= 0 or at is None or self._deadman_fired or self._closed:
            return
        silent = time.monotonic() - at
        if silent > self.deadman_s:
            self._deadman_fired = True
            reason = f"deadman: no console heard for {silent:.1f} s (limit {self.deadman_s:g} s)"
            log.warning("robot %s: %s", self.robot, reason)
            self.loop.run_stop(reason)

    def close(self) -> None:
        self._closed = True
        self.loop.close()
        self._modq.put(None)
        self.partition()
        if self.mcap is not None:
            with self.session.lock:
                self.mcap.close()

    def rejoin(self) -> None:
        """Open the Zenoh session and declare everything (start, or the end of a partition)."""
        with self._zlock:
            if self._z is not None:
                return
            z = zenoh.open(zlink.config(self.listen, self.connect, self.security))
            k = lambda leaf: zlink.key(self.fleet, self.robot, leaf)  # noqa: E731
            self._pub_state = z.declare_publisher(k(zlink.STATE), congestion_control=zenoh.CongestionControl.DROP)
            self._pub_status = z.declare_publisher(k(zlink.STATUS))
            cmd = z.declare_queryable(k(zlink.CMD))
            stop = z.declare_queryable(k(zlink.STOP))
            sub = z.declare_subscriber(f"{zlink.PREFIX}/{self.fleet}/*/{zlink.STATE}", self._peer_state)
            beat = z.declare_subscriber(f"{zlink.CONSOLE_PREFIX}/{self.fleet}/*", self._console_beat)
            token = z.liveliness().declare_token(k(zlink.ALIVE))
            self._decl = [sub, beat, token, cmd, stop]
            self._z = z
            for name, qable, fn in (("cmd", cmd, self._serve_cmd), ("stop", stop, self._serve_stop)):
                th = threading.Thread(target=self._drain, args=(qable, fn), name=f"retask-robot-{name}", daemon=True)
                th.start()
            self._status_key = ()  # announce the full status at once
        log.info("robot %s/%s on Zenoh (listen %s, connect %s; %s)", self.fleet, self.robot, self.listen, self.connect,
                 "TLS, mutual authentication, access control" if self.security else "INSECURE plain links")

    def partition(self) -> None:
        """Close the Zenoh session; the loop keeps executing the task (a partition, or part of close)."""
        with self._zlock:
            z, self._z = self._z, None
            decl, self._decl = self._decl, []
        if z is None:
            return
        for d in decl:
            try:
                d.undeclare()
            except Exception:
                pass
        z.close()
        if not self._closed:
            log.warning("robot %s: Zenoh session closed (partition); still executing", self.robot)

    @property
    def connected(self) -> bool:
        return self._z is not None

    # ------------------------------------------------------------------ out: state and status

    def _publish(self) -> None:
        """Loop listener (every step's snapshot): state always, status when due or changed."""
        if self._z is None:
            return
        with self._pub_lock:  # the loop thread and the heartbeat/operator threads both refresh
            self._publish_locked()

    def _publish_locked(self) -> None:
        snap = self.loop.snapshot()
        con = snap.get("console") or {}
        st = snap.get("state") or {}
        self._seq += 1
        self._published_at = time.monotonic()
        state = {
            "robot": self.robot,
            "inc": self.incarnation,
            "seq": self._seq,
            "t": snap.get("t"),
            "wall": time.time(),
            "mode": con.get("mode"),
            "stopped": bool(snap.get("stopped")),
            **{n: st.get(n) for n in STATE_NAMES},
        }
        try:
            self._pub_state.put(zlink.encode(jsonable(state)))
            now = time.monotonic()
            warn = tuple((w.get("kind"), w.get("prop")) for w in snap.get("warnings") or ())
            skey = (state["mode"], snap.get("stopped"), warn, tuple(self.session.peers.stale), snap.get("spec"),
                    len(snap.get("active") or ()), self.busy, str(snap.get("events")))
            if skey != self._status_key or now - self._status_at >= STATUS_PERIOD_S:
                self._status_key, self._status_at = skey, now
                self._pub_status.put(zlink.encode(jsonable(self.status(snap))))
        except zenoh.ZError:  # the session is being closed under us (partition)
            pass

    def status(self, snap: dict | None = None) -> dict:
        """What a console lists for this robot: banner, phase, warnings, obligations, spec, events."""
        snap = snap if snap is not None else self.loop.snapshot()
        con = snap.get("console") or {}
        warnings = [
            {"kind": w.get("kind"), "text": w.get("text"), "t": w.get("t"), "suggestion": w.get("suggestion")}
            for w in snap.get("warnings") or []
        ]
        peers = self.session.peers
        warnings += [{"kind": "peer-stale", "text": text, "t": snap.get("t")} for text in peers.stale.values()]
        active = [
            {"name": p.get("name"), "text": p.get("text"), "slack": time_slack(p), "deadline": p.get("deadline")}
            for p in snap.get("active") or []
        ]
        phase, banner = _phase(snap, con, warnings, active, self.busy)
        last = snap.get("last_modification")
        return {
            "robot": self.robot,
            "fleet": self.fleet,
            "inc": self.incarnation,
            "t": snap.get("t"),
            "wall": time.time(),
            "mode": con.get("mode"),
            "run_stop_reason": con.get("run_stop_reason"),
            "stopped": snap.get("stopped"),
            "phase": phase,
            "banner": banner,
            "warnings": warnings,
            "active": active,
            "spec": snap.get("spec"),
            "events": snap.get("events"),
            "entities": {
                n: {k: e.get(k) for k in ("kind", "x", "y", "z")} for n, e in (snap.get("entities") or {}).items()
            },
            "last_modification": {k: last.get(k) for k in ("t", "text", "ok", "kinds")} if last else None,
            "modifications": len(snap.get("history") or []),
            "step_ms_median": con.get("step_ms_median"),
            "step_ms_p99": (snap.get("step_ms") or {}).get("p99"),
            "step_rate_hz": con.get("step_rate_hz"),
            "overruns": con.get("overruns"),
            "peers_stale": sorted(peers.stale),
            "log": self.mcap.path if self.mcap else None,
        }

    def info(self) -> dict:
        sc = self.scenario
        w = self.session.world
        return {
            "robot": self.robot,
            "fleet": self.fleet,
            "inc": self.incarnation,
            "scenario": sc.name,
            "arena": list(sc.arena),
            "walls": [{"a": list(x.a), "b": list(x.b), "thickness": x.thickness} for x in sc.walls],
            "entities": w.entities(),
            "robots": [f.name for f in sc.fleet],
            "dt": self.session.dt,
            "listen": list(self.listen),
            "connect": list(self.connect),
        }

    # ------------------------------------------------------------------ in: peers

    def _peer_state(self, sample: Any) -> None:
        name = zlink.robot_of(sample.key_expr, self.fleet)
        if name is None or name == self.robot:
            return
        try:
            msg = zlink.decode_request(sample.payload)
            self.session.peers.heard(name, float(msg["x"]), float(msg["y"]))
        except (RetaskError, KeyError, TypeError, ValueError):
            log.debug("ignoring a malformed state message from %s", name)

    def _peer_changed(self, name: str, text: str | None) -> None:
        """Called under the session lock when a peer turns stale (text) or is heard again (None)."""
        if text is not None:
            log.warning("robot %s: %s", self.robot, text)
        if self.mcap is not None:
            payload = {"kind": "peer-stale" if text else "peer-fresh", "prop": name, "suggestion": None}
            payload["text"] = text or f"peer {name} heard again"
            self.mcap.write("/warning", self.session.t, payload)

    # ------------------------------------------------------------------ in: queries

    def _drain(self, qable: Any, fn: Callable[[Any], None]) -> None:
        while True:
            try:
                q = qable.recv()
            except Exception:  # undeclared (partition or close): this thread ends, rejoin starts a new one
                return
            try:
                fn(q)
            except Exception:
                log.exception("query handler failed")

    def _reply(self, q: Any, op: Any, result: Any = None, error: BaseException | None = None) -> None:
        body: dict = {"robot": self.robot, "op": op if isinstance(op, str) else None}
        # Why this robot's own key, not the query's: a fleet-wide query (retask/<fleet>/*/stop) is answered
        # on retask/<fleet>/<me>/stop, the one key the access control lets only this robot reply on, and the
        # key a console reads the replier's name from
        own = zlink.key(self.fleet, self.robot, zlink.STOP if op == "run_stop" else zlink.CMD)
        try:
            if error is None:
                body |= {"ok": True, "result": jsonable(result)}
                q.reply(own, zlink.encode(body))
            else:
                err = error_dict(error)
                if getattr(error, "field", None):
                    err["field"] = error.field  # type: ignore[attr-defined]
                body |= {"ok": False, "error": err}
                q.reply_err(zlink.encode(body))
        except Exception:
            log.exception("cannot send a reply")
        finally:
            q.drop()

    def _serve_stop(self, q: Any) -> None:
        """RUN-STOP over Zenoh: the safe-direction act, so no token (with certificates, the access control
        lets only the fleet's consoles query ``stop``; releasing it, ``resume``, needs the operator's token).
        It stops even when the request is malformed: refusing a stop over a typo is the wrong way round."""
        bad: RetaskError | None = None
        try:
            msg = zlink.decode_request(q.payload)
        except RetaskError as e:
            msg, bad = {}, e
        msg.pop("token", None)  # an older console still sends it: not needed, never an error
        try:
            if bad is not None:
                raise bad
            req = commands.decode("run_stop", {k: v for k, v in msg.items() if k != "op"}, commands.ZENOH)
        except RetaskError as e:
            self.loop.run_stop("RUN-STOP (malformed request)")
            self._reply(q, "run_stop", error=e)
            return
        self._reply(q, "run_stop", commands.execute(self, req))

    def _serve_cmd(self, q: Any) -> None:
        """A request on ``.../cmd``: decoded by the command layer; a ``SLOW`` one (a modification: Spot can
        take seconds) goes to the modification worker, the rest are answered on this thread."""
        op = None
        try:
            msg = zlink.decode_request(q.payload)
            op = msg.get("op")
            cmd = commands.command(op, commands.ZENOH)
            if cmd.safety and cmd.via is Via.NOW:  # RUN-STOP: its own key and thread, never behind a query here
                raise zlink.bad_field("op", f"{op} has its own key .../{zlink.STOP}")
            self._authorise(cmd, msg)
            req = commands.decode(op, {k: v for k, v in msg.items() if k != "op"}, commands.ZENOH)
            if cmd.via is Via.SLOW:
                self._modq.put((q, req))  # the worker replies
                return
            result = commands.execute(self, req)
        except Exception as e:  # every failure is a reply; the robot carries on
            self._reply(q, op, error=e)
            return
        self._reply(q, op, result)

    def _authorise(self, cmd: commands.Command, msg: dict) -> None:
        """With a token, every operator op needs it (the consoles' API rule: the same rights whatever the way
        in); reading (info, status) does not, nor does RUN-STOP (its own key, ``Right.VIEWER``)."""
        given = msg.pop("token", None)
        if self.token is None or cmd.right is not Right.OPERATOR:
            return
        if not isinstance(given, str) or not hmac.compare_digest(given.encode(), self.token.encode()):
            raise zlink.bad_field("token", f"{cmd.name} needs the operator token of this robot", "unauthorized")

    # ------------------------------------------------------------------ the ops (console.commands' handlers)

    def op_run_stop(self, reason: str | None = None) -> dict:
        reason = reason if reason is not None else "operator pressed RUN-STOP (fleet console)"
        self.loop.run_stop(reason)
        return {"mode": self.loop.mode, "t": self.session.t, "reason": reason}

    def op_event(self, name: str, value: bool | None = None) -> dict:
        self.session.event(name, value)
        self.loop.refresh()
        return {"t": self.session.t, "event": name, "value": value}

    def op_move(self, entity: str, x: float, y: float) -> dict:
        self.session.move(entity, x, y)
        self.loop.refresh()
        return {"entity": entity, "x": x, "y": y}

    def op_pause(self) -> dict:
        self.loop.pause()
        return {"mode": self.loop.mode, "t": self.session.t}

    def op_resume(self) -> dict:
        if self.session.stopped:
            raise RetaskError(f"the simulator run-stopped ({self.session.stopped}); restart the robot", kind="state")
        self.loop.resume()
        return {"mode": self.loop.mode, "t": self.session.t}

    def op_info(self) -> dict:
        return self.info()

    def op_status(self) -> dict:
        return self.status()

    def op_modify(self, spec: str, dry_run: bool = False, give_way: tuple[str, ...] = ()) -> dict:
        return self.modify(spec, dry_run, give_way)

    def _modify_worker(self) -> None:
        while True:
            item = self._modq.get()
            if item is None:
                return
            q, req = item
            try:
                res = commands.execute(self, req)
            except Exception as e:
                self._reply(q, commands.name_of(req), error=e)
            else:
                self._reply(q, commands.name_of(req), res)

    def modify(self, spec: str, dry_run: bool = False, give_way: tuple[str, ...] = ()) -> dict:
        """``Session.modify`` as the console does it; returns after the result is in the log (if applied)."""
        with self._modify_lock:
            self.busy = "validating a modification…" if dry_run else "applying a modification…"
            t0 = time.perf_counter()
            try:
                r = self.session.modify(spec, dry_run=dry_run, give_way=give_way)
            finally:
                self.busy = None
            res = jsonable(r)
            if isinstance(res, dict):
                res.setdefault("wall_ms", (time.perf_counter() - t0) * 1e3)
        self.loop.refresh()
        return res


def _phase(snap: dict, con: dict, warnings: list, active: list, busy: str | None) -> tuple[str, dict]:
    """One word for the robot's situation and the banner a console shows (most urgent first)."""
    order = {"violation": 0, "solver": 1, "deadline": 2, "qp-slack": 3, "peer-stale": 4, "what-if": 5}
    top = min(warnings, key=lambda w: order.get(w.get("kind"), 9), default=None)
    mode = con.get("mode")
    if snap.get("stopped"):
        return "stopped", {"colour": "red", "title": f"SIMULATOR RUN-STOP: {snap.get('stopped')}"}
    if mode == "run-stopped":
        return "run-stopped", {"colour": "red", "title": f"RUN-STOP: {con.get('run_stop_reason') or ''}"}
    if top is not None and top.get("kind") in ("violation", "solver"):
        return "failing", {"colour": "red", "title": f"{top['kind'].upper()}: {top.get('text')}"}
    if top is not None and top.get("kind") in ("deadline", "qp-slack", "peer-stale"):
        return "warning", {"colour": "orange", "title": f"WARNING: {top.get('text')}"}
    if busy:
        return "modifying", {"colour": "blue", "title": busy}
    if mode == "paused":
        return "paused", {"colour": "grey", "title": f"Paused at t = {snap.get('t') or 0:.1f} s"}
    if active:
        n = len(active)
        return "working", {"colour": "green", "title": f"On track: {n} active obligation{'s' * (n != 1)}"}
    return "idle", {"colour": "green", "title": "Running: no active obligation, waiting for an event"}


# ---------------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="retask robot", description="one robot of a fleet, on Zenoh")
    p.add_argument("--scenario", required=True, help="a scenario with [[robot]] tables (or a built-in: lab_fleet)")
    p.add_argument("--robot", required=True, help="which [[robot]] this process is")
    p.add_argument("--fleet", help="fleet name (the Zenoh key prefix retask/<fleet>/); default: the scenario's name")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7450")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="e.g. tcp/10.0.0.2:7451")
    p.add_argument("--log", help="MCAP run log to write")
    p.add_argument("--dt", type=float, default=0.05, help="control period (s)")
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="what moves: pymunk or mujoco (pip install 'retask[mujoco]'); default: the scenario's")
    p.add_argument("--stale", type=float, default=STALE_S, help="seconds after which a silent peer is stale")
    p.add_argument("--paused", action="store_true", help="start paused")
    sec = p.add_mutually_exclusive_group()
    sec.add_argument("--certs", default=None, metavar="DIR",
                     help="the fleet's certificates (retask fleet certs DIR ...; default $RETASK_FLEET_CERTS, else "
                     "~/.config/retask/fleets/<fleet>): TLS with mutual authentication and access control")
    sec.add_argument("--insecure", action="store_true",
                     help="plain TCP, no authentication: anyone on the network can steer or fake this robot")
    p.add_argument("--deadman", type=float, default=DEADMAN_S, metavar="S",
                   help="run-stop after S seconds without any console heartbeat, once one has been heard (0: off)")
    tok = p.add_mutually_exclusive_group()
    tok.add_argument("--token", default=None,
                     help="operator token that event/modify/move/pause/resume must carry (default "
                     "$RETASK_FLEET_TOKEN, else $RETASK_TOKEN; prefer those or --token-file)")
    tok.add_argument("--token-file", default=None, metavar="PATH", help="read the token from this file (chmod 600)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def default_endpoints(sc: Scenario, robot: str, secure: bool = True) -> tuple[list[str], list[str]]:
    """Robot i listens on 127.0.0.1:(7450 + i) and connects to every other robot's port (tls/ or tcp/)."""
    names = [f.name for f in sc.fleet]
    i = names.index(robot)
    others = [zlink.default_endpoint(j, secure) for j in range(len(names)) if j != i]
    return [zlink.default_endpoint(i, secure)], others


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    token = fleet_token(args, os.environ, "retask robot")
    try:
        sc = load_scenario(resolve("scenario", args.scenario)).with_backend(args.backend)
        sc.fleet_robot(args.robot)
        fleet = args.fleet or sc.name
        security = None if args.insecure else fleetcerts.load(fleetcerts.certs_dir(args.certs, fleet, os.environ),
                                                              args.robot, fleet)
        listen, connect = args.listen, args.connect
        if listen is None and connect is None:
            listen, connect = default_endpoints(sc, args.robot, not args.insecure)
        if not (math.isfinite(args.stale) and args.stale > 0):
            raise RetaskError(f"--stale must be a positive number of seconds, got {args.stale}")
        if not (math.isfinite(args.deadman) and args.deadman >= 0):
            raise RetaskError(f"--deadman must be 0 (off) or a positive number of seconds, got {args.deadman}")
        node = RobotNode(sc, args.robot, fleet, listen=listen or (), connect=connect or (),
                         log_path=args.log, dt=args.dt, stale_s=args.stale, paused=args.paused,
                         token=token, security=security, deadman_s=args.deadman)
        node.start()
    except RetaskError as e:
        print(f"retask robot: {e}", file=sys.stderr)
        return 2
    except zenoh.ZError as e:
        print(f"retask robot: Zenoh: {e}", file=sys.stderr)
        return 1
    done = threading.Event()
    _signals(node, done)
    how = "TLS + access control" if node.security else "INSECURE: plain links, nothing authenticated"
    print(f"retask robot: {node.fleet}/{node.robot} running (listen {listen}, connect {connect}; {how})", flush=True)
    while not done.wait(0.5):
        pass
    node.close()
    print(f"retask robot: {node.robot} stopped", flush=True)
    sys.stdout.flush()
    os._exit(0)  # Zenoh's runtime threads must not keep a finished robot alive


def _signals(node: RobotNode, done: threading.Event) -> None:
    def later(fn):  # never run Zenoh calls inside a signal handler
        return lambda *_: threading.Thread(target=fn, daemon=True).start()

    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGUSR1, later(node.partition))
    signal.signal(signal.SIGUSR2, later(node.rejoin))
