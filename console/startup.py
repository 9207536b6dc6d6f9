"""``retask console``: the arguments, the Session it serves (a live robot's, or a log's lab for a replay),
the start-up refusals, the lines scripts wait for, and the shutdown (RUN-STOP first, then the log).

``console.app.ConsoleApp`` is what runs; this module only builds and ends one from the command line.
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from console.app import ConsoleApp
from console.guard import OriginPolicy, own_origins
from console.replay import ReplaySource, watch_parent_pipe
from console.runlog import add_log_arguments, open_run_log
from console.wire import TOKEN_ENV, is_loopback, resolve_token
from core.errors import RetaskError
from retask_static import builtin, resolve
from sim2d.robot.interface import BACKENDS
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

log = logging.getLogger("retask.console")

DEFAULT_SCENARIO = "lab"
"""The built-in lab (package data, see retask_static): the console needs no checkout."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="retask console",
        description="Operator console: change a robot's temporal-logic task while it runs.",
    )
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario TOML or built-in name (default: %(default)s)")
    p.add_argument("--spec", default=None, help="spec file or built-in name (e.g. collect) overriding the scenario's")
    p.add_argument("--host", default="127.0.0.1", help="bind address for the page and the API (default %(default)s)")
    p.add_argument("--port", type=int, default=8080, help="viser page port (default %(default)s)")
    p.add_argument("--api-port", type=int, default=None, help="websocket API port (default: page port + 1)")
    tok = p.add_mutually_exclusive_group()
    tok.add_argument(
        "--token",
        default=None,
        help=f"require this token for every API op and GUI action that acts, RUN-STOP excepted (visible to local "
        f"users in "
        f"/proc/PID/cmdline: prefer ${TOKEN_ENV} or --token-file)",
    )
    tok.add_argument("--token-file", default=None, metavar="PATH", help="read the token from this file (chmod 600)")
    tok.add_argument(
        "--no-token",
        action="store_true",
        help="open access: no token, anyone who can reach the ports may change the task (the page says so). "
        "Without a token and without this flag the console refuses to start",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="URL",
        help="also accept browser pages from this origin (e.g. http://192.168.1.5:8080) on both websockets; "
        "repeatable. Default: only the console's own page",
    )
    p.add_argument("--dt", type=float, default=0.05, help="control step in seconds (default %(default)s)")
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="what moves: pymunk (the 2-D lab) or mujoco (the 3-D Stretch with real dynamics; pip install "
                        "'retask[mujoco]'); default: the scenario's (pymunk)")
    p.add_argument("--no-urdf", action="store_true", help="draw the Stretch from primitives (faster start)")
    p.add_argument("--paused", action="store_true", help="start paused")
    p.add_argument("-v", "--verbose", action="store_true", help="log more")
    p.add_argument(
        "--replay",
        metavar="RUN.mcap",
        default=None,
        help="play a recorded run (retask sim --log or a console's log) instead of driving a robot; "
        "nothing is sent to a robot and no log is written",
    )
    add_log_arguments(p)
    return p


def make_session(scenario: str, spec: str | None = None, dt: float = 0.05, log: Any = None,
                 backend: str | None = None) -> Any:
    """Load a scenario file and build the Session (sim2d) on ``backend`` (None: the scenario's), logging to
    ``log`` (an McapLog) if given."""
    sc = load_scenario(scenario).with_backend(backend)
    if spec:
        sc = sc.with_spec(Path(spec).read_text(), path=str(spec))  # errors then name the spec file
    return Session(sc, dt=dt, log=log, predict="thread")


def replay_scenario_file(log_path: str, run: dict) -> str | None:
    """The scenario file a logged run is replayed on, found only where the log's owner put it: the file of
    the run's ``path`` *name* in the log's own folder (the runs folder), else a built-in scenario of the
    run's name. Why: a crafted ``/run`` record named any file (``"path": "/etc/…"``), which the console
    parsed as a scenario and echoed the keys of in its error."""
    path = run.get("path")
    if isinstance(path, str) and path:
        beside = Path(log_path).resolve().parent / Path(path).name
        if beside.suffix == ".toml" and beside.is_file():
            return str(beside)
    name = run.get("scenario")
    if isinstance(name, str) and (b := builtin("scenario", name)) is not None:
        return str(b)
    return None


def replay_session(source: ReplaySource) -> Any:
    """A Session that only draws the logged run's lab: the scenario ``replay_scenario_file`` finds (beside
    the log, or built in; never a path the log names), with the log's initial spec. It is never stepped."""
    run = source.run or {}
    name = str(run.get("scenario"))[:80]
    found = replay_scenario_file(source.path, run)
    if found is None:
        raise RetaskError(
            f"{source.path}: the run's scenario {name!r} is neither built in nor a file beside the log "
            "(copy its scenario file next to the log to replay it)", kind="bad_log")
    try:
        sc = load_scenario(found)
    except (RetaskError, OSError) as e:
        msg = e.message if isinstance(e, RetaskError) else str(e)
        raise RetaskError(f"{source.path}: cannot load the run's scenario {name!r}: {msg}", kind="bad_log") from None
    if run.get("spec"):
        sc = sc.with_spec(str(run["spec"]), path=f"{source.path} /run")
    return Session(sc, dt=source.dt)


class _Refused(Exception):
    """A start-up failure: what to print after ``retask console:`` and the exit status."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.message = message
        self.status = status


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        token = _check_arguments(args)
        replay, session, run_log = _open_session(args)
        app = _start(args, session, token, replay, run_log)
    except _Refused as e:
        print(f"retask console: {e.message}", file=sys.stderr)
        return e.status
    # everything loaded so far (Spot, the URDF meshes, viser) lives for the whole run: move it out of the
    # collector's reach, so the generation-2 collections the control loop pays for stay short
    gc.collect()
    gc.freeze()
    _announce(app, replay, token, run_log)
    signal.signal(signal.SIGTERM, _interrupt)  # a service manager's stop closes the log like Ctrl-C
    why = "the process ended"
    if replay is not None:  # a live console's replay process ends with that console (console.replay)
        watch_parent_pipe(lambda: os.kill(os.getpid(), signal.SIGINT))
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        why = _signal_name[0]
        print(f"\nretask console: stopping ({why}): run-stop first", flush=True)
    finally:
        _shutdown(app, run_log, why)
    return 0  # not reached: _shutdown ends the process


SHUTDOWN_S = 2.0
"""Ctrl-C or SIGTERM ends the process within this many seconds, whatever is still running."""
_signal_name = ["Ctrl-C"]


def _shutdown(app: ConsoleApp, run_log: Any, why: str) -> None:
    """Run-stop the robot first (never waits), record it in the log, stop the console with a deadline, close
    the log, and end the process (``os._exit``): a predictor, a replay, the Spot helper, a Validate in the
    API's pool or a thread viser left behind keeps it alive no longer (it once took 13 minutes)."""
    for sig in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl-C must not break the shutdown half-way
        signal.signal(sig, signal.SIG_IGN)
    deadline = time.monotonic() + SHUTDOWN_S
    reason = f"console shutting down ({why})"
    try:
        app.loop.run_stop(reason)
        if run_log is not None:
            run_log.write("/warning", float(app.session.t),
                          {"kind": "runstop", "prop": None, "text": reason, "suggestion": None})
    except Exception:
        log.exception("shutdown: run-stop")
    stopper = threading.Thread(target=app.stop, name="retask-shutdown", daemon=True)
    stopper.start()
    stopper.join(max(0.1, deadline - time.monotonic() - 0.5))  # the log's close gets the rest
    if stopper.is_alive():
        print("retask console: the console did not stop in time; ending anyway (the robot is run-stopped)",
              flush=True)
    if run_log is not None:
        run_log.close()
        st = run_log.status()
        print(f"retask console: log {', '.join(st['paths'])}: {st['records']} records"
              + (f"; {st['error']}" if st["error"] else ""), flush=True)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _check_arguments(args: argparse.Namespace) -> str | None:
    """Ports, step, token and origins checked before anything starts; the token (warnings printed)."""
    if not (0 < args.port < 65536) or (args.api_port is not None and not 0 < args.api_port < 65536):
        raise _Refused("ports must be between 1 and 65535")
    if not (math.isfinite(args.dt) and 0.001 <= args.dt <= 1.0):
        raise _Refused("--dt must be between 0.001 and 1 second")
    try:
        token, notes = resolve_token(args, os.environ)
        OriginPolicy(args.allow_origin)
    except ValueError as e:
        raise _Refused(str(e)) from None
    for note in notes:
        print(note, file=sys.stderr)
    if token is None and not args.no_token:
        raise _Refused(
            f"no operator token: set ${TOKEN_ENV}, pass --token-file PATH, or pass --no-token for open access "
            "(anyone who can reach the page or the API may then change the robot's task)"
        )
    if not is_loopback(args.host) and not token:
        print(
            f"WARNING: binding to {args.host} (not loopback) without a token: anyone who can reach this "
            f"machine can change the robot's task. Set ${TOKEN_ENV} or pass --token-file PATH (and share the "
            "token only with operators).",
            file=sys.stderr,
        )
    return token


def _open_session(args: argparse.Namespace) -> tuple[ReplaySource | None, Any, Any]:
    """(the replayed log or None, the Session, the run log or None); a bad file is refused, no log left."""
    replay = None
    if args.replay is not None:
        args.no_log = True  # a replay writes no log of its own
        try:
            replay = ReplaySource(args.replay)
            session = replay_session(replay)
        except RetaskError as e:
            raise _Refused(f"--replay {e.message}") from None
    try:
        run_log = open_run_log(args)
    except RetaskError as e:
        raise _Refused(e.message) from None
    try:
        spec = args.spec and resolve("spec", args.spec)
        if replay is None:
            session = make_session(resolve("scenario", args.scenario), spec, args.dt, log=run_log,
                                   backend=args.backend)
    except (RetaskError, OSError) as e:
        if run_log is not None:
            run_log.discard()  # nothing ran: no log file
        raise _Refused(str(e) if isinstance(e, RetaskError) else f"cannot read {e.filename}: {e.strerror}") from None
    return replay, session, run_log


def _start(args: argparse.Namespace, session: Any, token: str | None, replay: ReplaySource | None,
           run_log: Any) -> ConsoleApp:
    app = ConsoleApp(
        session,
        host=args.host,
        port=args.port,
        api_port=args.api_port,
        token=token,
        urdf=not args.no_urdf,
        allow_origins=args.allow_origin,
        paused=args.paused or replay is not None,
        verbose=args.verbose,
        replay=replay,
    )
    app.open_access = token is None
    try:
        return app.start()
    except OSError as e:
        app.stop()
        if run_log is not None:
            run_log.discard()  # the console never ran
        raise _Refused(f"cannot bind {args.host}: {e.strerror or e}", status=1) from None


def _announce(app: ConsoleApp, replay: ReplaySource | None, token: str | None, run_log: Any) -> None:
    """Where the page and the API are, and what this console does (stdout: scripts wait for the first line)."""
    print(f"retask console: open {app.url}", flush=True)
    if replay is not None:
        print(f"retask console: replaying {replay.path} (t = {replay.t_start:.3f} to {replay.t_end:.3f} s, "
              f"{replay.runs} run{'s' if replay.runs != 1 else ''} in the log, run {replay.shown} played); "
              "nothing is sent to a robot", flush=True)
    print(f"retask console: websocket API at {app.api_url} (see docs/api.md)", flush=True)
    if token:
        print("retask console: mutating ops need the operator token (not shown)", flush=True)
    else:
        print("retask console: OPEN ACCESS (--no-token): anyone who can reach these ports may change the task",
              flush=True)
    others = [o for o in app.origin_policy.browser_origins if o not in own_origins(app.host, app.port)]
    if others:
        print(f"retask console: also accepting pages from {', '.join(others)}", flush=True)
    if run_log is not None:
        print(f"retask console: run log {run_log.current} (--no-log to keep none)", flush=True)
    print("retask console: Ctrl-C to quit", flush=True)


def _interrupt(signum: int, frame: Any) -> None:
    _signal_name[0] = signal.Signals(signum).name
    raise KeyboardInterrupt
