"""``retask robot``: one robot of a fleet as a process — its Session and control loop, its MCAP log, Zenoh I/O.

The robot runs exactly what the single-robot console runs: a ``sim2d.task.session.Session`` stepped by a
``console.loop.ControlLoop`` at real time. Zenoh only carries requests in and state out (keys in
``console.zlink``), so a modification sent over Zenoh goes through ``Session.modify`` — validated, switched
in at a step boundary and written to the log — and the reply leaves only after that call has returned.

Threads: the control loop; one thread per queryable (``cmd`` and ``stop``) draining Zenoh's channel, so a
run-stop never queues behind anything; a modification worker (Spot can take seconds; events, moves and
pause keep being served meanwhile); a heartbeat (state while the loop is not stepping, the deadman's clock);
Zenoh's own threads for the peer subscriber.

Parts, each the one owner of its state: ``RobotNode`` (here: the Session, the loop, the log, the ops — the
command layer's handlers — and the command line) composes ``console.robotlink.RobotLink`` (the Zenoh session:
declarations, state and status out, peers and console beats in), ``console.robotdoor.RobotDoor`` (the front
door: queries decoded by ``console.commands``, rights, the modification worker, replies),
``console.robotwatch`` (``PeerTracker``/``FleetSession``: the peers; ``Deadman``: the consoles' silence) and
``console.robotstatus`` (the status message a console lists).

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
import logging
import math
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Sequence

import zenoh

from console import fleetcerts, zlink
from console.loop import ControlLoop
from console.robotdoor import RobotDoor
from console.robotlink import RobotLink
from console.robotstatus import robot_status
from console.robotwatch import DEADMAN_S, STALE_S, Deadman, FleetSession, PeerTracker
from console.wire import fleet_token
from core.errors import RetaskError
from retask_static import resolve
from sim2d.robot.interface import BACKENDS, PEER
from sim2d.robot.scenario import Scenario, load_scenario
from sim2d.task.jsonable import jsonable
from sim2d.task.mcap_log import McapLog

log = logging.getLogger("retask.robot")

HEARTBEAT_S = 0.2
"""Longest gap between two state messages while the loop is not stepping (paused, run-stopped)."""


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
        self.deadman = Deadman(deadman_s, self.loop.run_stop)
        self._modify_lock = threading.Lock()
        self.busy: str | None = None
        self._closed = False
        self.door = RobotDoor(self)
        self.link = RobotLink(self, self.door)
        self.loop.add_listener(self.link.publish)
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
        threading.Thread(target=self._heartbeat, name="retask-robot-heartbeat", daemon=True).start()
        self.loop.start()
        return self

    def _heartbeat(self) -> None:
        """Paused or run-stopped, the loop takes no snapshot: publish anyway, so consoles see a stopped
        robot as stopped and its peers do not take it for a stale one. Also the deadman's clock."""
        while not self._closed:
            time.sleep(HEARTBEAT_S / 2)
            if not self._closed:
                self.deadman.check(self.robot)
            if self.link.connected and time.monotonic() - self.link.published_at > HEARTBEAT_S:
                try:
                    self.loop.refresh()
                except Exception:
                    log.exception("heartbeat refresh failed")

    def close(self) -> None:
        self._closed = True
        self.loop.close()
        self.door.close()
        self.partition()
        if self.mcap is not None:
            with self.session.lock:
                self.mcap.close()

    def rejoin(self) -> None:
        """Open the Zenoh session and declare everything (start, or the end of a partition)."""
        self.link.open()

    def partition(self) -> None:
        """Close the Zenoh session; the loop keeps executing the task (a partition, or part of close)."""
        if self.link.close() and not self._closed:
            log.warning("robot %s: Zenoh session closed (partition); still executing", self.robot)

    @property
    def connected(self) -> bool:
        return self.link.connected

    # ------------------------------------------------------------------ what the consoles read

    def status(self, snap: dict | None = None) -> dict:
        """What a console lists for this robot: banner, phase, warnings, obligations, spec, events."""
        return robot_status(snap if snap is not None else self.loop.snapshot(), robot=self.robot, fleet=self.fleet,
                            inc=self.incarnation, stale=dict(self.session.peers.stale), busy=self.busy,
                            log=self.mcap.path if self.mcap else None)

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

    def _peer_changed(self, name: str, text: str | None) -> None:
        """Called under the session lock when a peer turns stale (text) or is heard again (None)."""
        if text is not None:
            log.warning("robot %s: %s", self.robot, text)
        if self.mcap is not None:
            payload = {"kind": "peer-stale" if text else "peer-fresh", "prop": name, "suggestion": None}
            payload["text"] = text or f"peer {name} heard again"
            self.mcap.write("/warning", self.session.t, payload)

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
