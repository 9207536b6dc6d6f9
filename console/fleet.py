"""``retask console --fleet`` (the fleet console: ``console.fleetlink`` on Zenoh, ``console.fleetpage`` in the
browser) and ``retask fleet`` (``launch``: one ``retask robot`` process per ``[[robot]]`` of a scenario;
``retask fleet certs`` makes the fleet's certificates, ``console.fleetcerts``).

Security (docs/fleet.md): with ``--certs DIR`` (the default) the console talks only TLS with mutual
authentication under the fleet's CA and applies its access control; ``--insecure`` says so on the page.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading

import zenoh

from console import fleetcerts, zlink
from console.fleetlink import STALE_S, FleetClient
from console.fleetpage import FleetConsole
from console.wire import TOKEN_ENV, fleet_token, is_loopback
from core.errors import RetaskError
from retask_static import resolve
from sim2d.robot.interface import BACKENDS
from sim2d.robot.scenario import load_scenario

log = logging.getLogger("retask.fleet")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="retask console --fleet", description="one console for a fleet on Zenoh")
    p.add_argument("--fleet", required=True, help="fleet name (robots publish under retask/<fleet>/)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="a robot's Zenoh endpoint (default tcp/127.0.0.1:7450; one is enough, gossip finds the rest)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8090)
    p.add_argument("--stale", type=float, default=STALE_S, help="seconds of silence after which a robot is stale")
    sec = p.add_mutually_exclusive_group()
    sec.add_argument("--certs", default=None, metavar="DIR",
                     help="the fleet's certificates (retask fleet certs; default $RETASK_FLEET_CERTS, else "
                     "~/.config/retask/fleets/<fleet>)")
    sec.add_argument("--insecure", action="store_true",
                     help="plain TCP, no authentication (the page says so in red)")
    p.add_argument("--name", default=None, help="this console's name in the certificates (default: the only one)")
    tok = p.add_mutually_exclusive_group()
    tok.add_argument("--token", default=None,
                     help="the robots' operator token; the page then asks each browser for it before it acts "
                     f"(default $RETASK_FLEET_TOKEN, else ${TOKEN_ENV}; prefer those or --token-file)")
    tok.add_argument("--token-file", default=None, metavar="PATH", help="read the token from this file (chmod 600)")
    p.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="also accept browser pages from this origin (default: only this console's page)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    connect = args.connect if args.connect is not None else [zlink.default_endpoint(0, not args.insecure)]
    token = fleet_token(args, os.environ, "retask console")
    if not is_loopback(args.host) and not token:
        print(f"WARNING: the fleet console on {args.host} (not loopback) without a token: anyone who opens the "
              "page acts on every robot", file=sys.stderr)
    try:
        security = None if args.insecure else _console_security(args)
        if security is None:
            log.warning("INSECURE (--insecure): plain Zenoh links, nothing any robot or peer says is authenticated")
        client = FleetClient(args.fleet, connect=connect, listen=args.listen, stale_s=args.stale, token=token,
                             security=security)
        con = FleetConsole(client, host=args.host, port=args.port, allow_origins=args.allow_origin).start()
    except (RetaskError, zenoh.ZError, OSError, ValueError) as e:
        print(f"retask console: {e}", file=sys.stderr)
        return 2
    how = "TLS + access control" if security else "INSECURE: plain links, nothing authenticated"
    print(f"retask console: fleet {args.fleet} at http://{args.host}:{args.port} (Zenoh: connect {connect}; {how})",
          flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    con.close()
    client.close()
    os._exit(0)


def _console_security(args: argparse.Namespace) -> zlink.Security:
    d = fleetcerts.certs_dir(args.certs, args.fleet, os.environ)
    name = args.name
    if name is None:
        consoles = fleetcerts.roster(d)[1]
        if len(consoles) != 1:
            raise RetaskError(f"{d}: consoles {', '.join(consoles)}: say which with --name", kind="bad_request")
        name = consoles[0]
    return fleetcerts.load(d, name, args.fleet, role="console")


def launch(argv: list[str] | None = None) -> int:
    """``retask fleet --scenario F``: one ``retask robot`` process per [[robot]], default endpoints, with
    the fleet's certificates (made in the default place if there are none). ``retask fleet certs ...``
    makes certificates (``console.fleetcerts``)."""
    if argv and argv[0] == "certs":
        return fleetcerts.main(argv[1:])
    p = argparse.ArgumentParser(prog="retask fleet", description="start every [[robot]] of a scenario "
                                "(retask fleet certs DIR --robots ... --consoles ...: make its certificates)")
    p.add_argument("--scenario", required=True)
    p.add_argument("--fleet")
    p.add_argument("--logs", help="directory for one MCAP log per robot")
    p.add_argument("--port", type=int, default=zlink.DEFAULT_PORT, metavar="BASE",
                   help="robot i listens on 127.0.0.1:BASE+i (default %(default)s)")
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="what moves in every robot (default: the scenario's)")
    sec = p.add_mutually_exclusive_group()
    sec.add_argument("--certs", default=None, metavar="DIR",
                     help="the fleet's certificates (default $RETASK_FLEET_CERTS, else ~/.config/retask/fleets/"
                     "<fleet>; made there, with one console c1, if missing)")
    sec.add_argument("--insecure", action="store_true", help="plain TCP, no authentication")
    args = p.parse_args(argv)
    if not 0 < args.port < 65536 - 256:
        print(f"retask fleet: --port must be between 1 and {65535 - 256}", file=sys.stderr)
        return 2
    args.scenario = resolve("scenario", args.scenario)
    try:
        sc = load_scenario(args.scenario)
    except RetaskError as e:
        print(f"retask fleet: {e}", file=sys.stderr)
        return 2
    if not sc.fleet:
        print(f"retask fleet: {args.scenario} has no [[robot]] tables", file=sys.stderr)
        return 2
    fleet = args.fleet or sc.name
    sec_args = ["--insecure"]
    if not args.insecure:
        d = fleetcerts.certs_dir(args.certs, fleet, os.environ)
        if not (d / fleetcerts.ROSTER).exists():
            fleetcerts.make_fleet(d, [f.name for f in sc.fleet], ["c1"], fleet=fleet)
            print(f"retask fleet: made the fleet's certificates in {d} (robots {', '.join(f.name for f in sc.fleet)}"
                  "; console c1)", flush=True)
        sec_args = ["--certs", str(d)]
    procs = []
    scheme = "tcp" if args.insecure else "tls"
    eps = [f"{scheme}/127.0.0.1:{args.port + i}" for i in range(len(sc.fleet))]
    for i, fr in enumerate(sc.fleet):
        cmd = [sys.executable, "-m", "console.cli", "robot", "--scenario", args.scenario, "--robot", fr.name,
               "--fleet", fleet, *sec_args, "--listen", eps[i],
               *(a for j, ep in enumerate(eps) if j != i for a in ("--connect", ep))]
        if args.backend:
            cmd += ["--backend", args.backend]
        if args.logs:
            os.makedirs(args.logs, exist_ok=True)
            cmd += ["--log", os.path.join(args.logs, f"{fr.name}.mcap")]
        procs.append(subprocess.Popen(cmd))
    print(f"retask fleet: {fleet}: {', '.join(f.name for f in sc.fleet)} started on {', '.join(eps)}"
          f"{' INSECURE (plain TCP, nothing authenticated)' if args.insecure else ' (TLS, mutual authentication)'}"
          f"; console: retask console --fleet {fleet} --connect {eps[0]} {' '.join(sec_args)}", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5) and all(pr.poll() is None for pr in procs):
            pass
    except KeyboardInterrupt:
        pass
    for pr in procs:
        if pr.poll() is None:
            pr.send_signal(signal.SIGTERM)
    for pr in procs:
        try:
            pr.wait(10)
        except subprocess.TimeoutExpired:
            pr.kill()
    return 0
