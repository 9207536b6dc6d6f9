"""``retask sim``: run a scenario headless, faster than real time, optionally from a script.

    retask sim SCENARIO [--spec FILE] [--script FILE] [--until T] [--dt DT] [--log FILE.mcap] [--json]

A script is TOML::

    spec = "..."                 # optional: replaces the scenario's spec
    until = 100.0                # optional: seconds to run (--until wins)
    robot = {x = 14.0, y = 7.0}  # optional: another robot start (x, y, theta, d, z, beta)

    [[action]]
    t = 1.0
    event = "pick"               # a pulse; or event = {name = "pick", value = true} to latch
    [[action]]
    t = 5.0
    modify = "& G[0,100](dist(cone1) > 0.3)"    # full Ψ_new, or the & / | shorthands
    [[action]]
    t = 8.0
    move = {entity = "dep2", x = 1.0, y = 0.5}

Each action runs before the first control step at or after its time. ``satisfied`` in the summary comes
from ``sim2d.task.monitor`` judging the run from its log records alone (independently of the executor): the
spec's versions, each modification from its time on (see sim2d/task/monitor.py), every armed obligation met in
its window, no G violated. ``executor.satisfied_so_far`` is the executor's own word (nothing violated);
``monitor_satisfied_so_far`` the monitor's on the same question.

Exit status: 0 satisfied, 1 not satisfied, 2 bad input (scenario, script, spec), 3 run-stop.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from core.automata import wait_warm
from core.clock import reached
from core.errors import RetaskError, SpecError
from retask_static import resolve
from sim2d.robot.interface import BACKENDS
from sim2d.robot.scenario import Reader, load_scenario, read_toml
from sim2d.robot.stretch import STATE_NAMES
from sim2d.task.jsonable import jsonable
from sim2d.task.mcap_log import McapLog
from sim2d.task.monitor import MONITOR_TOPICS, check_records
from sim2d.task.session import Session, warning_record

DEFAULT_UNTIL = 100.0
MAX_UNTIL = 24 * 3600.0


@dataclass(frozen=True)
class Action:
    t: float
    kind: str  # event | modify | move
    name: str = ""
    value: bool | None = None
    text: str = ""
    x: float = 0.0
    y: float = 0.0
    index: int = 0

    def describe(self) -> str:
        if self.kind == "event":
            return f"event {self.name}" + ("" if self.value is None else f" = {str(self.value).lower()}")
        if self.kind == "modify":
            return f"modify {self.text!r}"
        return f"move {self.name} to ({self.x:g}, {self.y:g})"


@dataclass(frozen=True)
class Script:
    path: str
    spec: str | None
    until: float | None
    robot: dict
    actions: tuple[Action, ...]


SCRIPT_KEYS = {"spec", "until", "robot", "action", "description", "name"}
ACTION_KINDS = ("event", "modify", "move")


def load_script(path: str | Path) -> Script:
    """Read and validate a script; errors name the file, the key and the problem (the scenario reader's)."""
    file = str(path)
    data = read_toml(path, "script")
    r = Reader(file, kind="script")
    r.unknown(data, "", SCRIPT_KEYS)
    spec = data.get("spec")
    if spec is not None and not isinstance(spec, str):
        raise r.err("spec", f"expected spec text, got {type(spec).__name__}")
    until = None
    if "until" in data:
        until = r.number(data, "until")
        if not 0 < until <= MAX_UNTIL:
            raise r.err("until", f"expected 0 < until <= {MAX_UNTIL:g} s, got {until:g}")
    if not isinstance(data.get("robot", {}), dict):
        raise r.err("robot", "expected a table like {x = 1.0, y = 2.0}")
    robot = r.table(data, "robot", required=False)
    r.unknown(robot, "robot", set(STATE_NAMES))
    for k in robot:
        r.number(robot, k, prefix="robot")
    raw = data.get("action", [])
    if not isinstance(raw, list):
        raise r.err("action", "expected [[action]] tables")
    actions = [_action(r, a, i) for i, a in enumerate(raw)]
    actions.sort(key=lambda a: (a.t, a.index))
    return Script(file, spec, until, dict(robot), tuple(actions))


def _action(r: Reader, a: object, i: int) -> Action:
    """One ``[[action]]`` table: a time and exactly one of event, modify, move."""
    key = f"action[{i}]"
    if not isinstance(a, dict):
        raise r.err(key, "expected a table")
    t = r.number(a, "t", prefix=key)
    if t < 0:
        raise r.err(f"{key}.t", f"must be >= 0, got {t:g}")
    r.unknown(a, key, {"t", *ACTION_KINDS})
    kinds = [k for k in ACTION_KINDS if k in a]
    if len(kinds) != 1:
        raise r.err(key, "expected exactly one of event, modify, move")
    kind, v = kinds[0], a[kinds[0]]
    if kind == "event":
        if isinstance(v, str):
            return Action(t, "event", name=v, index=i)
        if isinstance(v, dict) and isinstance(v.get("name"), str) and set(v) <= {"name", "value"}:
            val = v.get("value")
            if val is not None and not isinstance(val, bool):
                raise r.err(f"{key}.event.value", "expected true or false")
            return Action(t, "event", name=v["name"], value=val, index=i)
        raise r.err(f"{key}.event", 'expected "name" or {name = "...", value = true|false}')
    if kind == "modify":
        if not isinstance(v, str) or not v.strip():
            raise r.err(f"{key}.modify", "expected spec text")
        return Action(t, "modify", text=v, index=i)
    if not isinstance(v, dict) or set(v) != {"entity", "x", "y"} or not isinstance(v["entity"], str):
        raise r.err(f"{key}.move", 'expected {entity = "...", x = ..., y = ...}')
    where = f"{key}.move"
    return Action(t, "move", name=v["entity"], x=r.number(v, "x", prefix=where), y=r.number(v, "y", prefix=where),
                  index=i)


class _Records:
    """The log messages the monitor reads, kept in memory in file order (and passed on to an MCAP log), so
    the verdict is computed from exactly what a log file holds, with or without ``--log``."""

    def __init__(self, log=None):
        self.log = log
        self.messages: list[tuple[str, dict]] = []
        self.writes_scene = log is not None  # the Foxglove scene only goes to a file

    def __getattr__(self, name: str):  # the rest of McapLog's interface (scene channels, ...), with a file
        log = self.__dict__.get("log")
        if log is None:
            raise AttributeError(name)
        return getattr(log, name)

    def write(self, topic: str, t: float, payload: dict) -> None:
        if self.log is not None:
            self.log.write(topic, t, payload)
        if topic in MONITOR_TOPICS:
            msg = dict(payload)
            if topic == "/state":  # what the monitor reads of a sample
                msg = {"state": msg["state"], "entities": msg["entities"], "events": msg["events"]}
            msg["t"] = float(t)
            self.messages.append((topic, msg))

    def sync(self) -> bool:
        return self.log.sync() if self.log is not None else True

    def write_durable(self, topic: str, t: float, payload: dict) -> bool:
        self.write(topic, t, payload)
        return self.sync()

    def status(self) -> dict | None:
        return self.log.status() if self.log is not None else None

    def close(self) -> None:
        if self.log is not None:
            self.log.close()


RUNNER_PREDICT_PERIOD_S = 2.0
"""Forecast period of scripted runs (the console's is 1 s): a 95 s demo costs ~3 s more instead of ~6 s."""


def run(
    scenario_path: str | Path,
    *,
    spec_path: str | None = None,
    script: Script | str | Path | None = None,
    until: float | None = None,
    dt: float = 0.05,
    log_path: str | None = None,
    progress=None,
    predict: str = "sync",
    backend: str | None = None,
) -> dict:
    """Run; return the summary dict (the ``--json`` output). Raises RetaskError / SpecError on bad input.
    ``predict="sync"``: the predictor's forecast is refreshed in-line every RUNNER_PREDICT_PERIOD_S simulated
    seconds and right after every action, so a scripted run sees the warnings (and the lost obligations) a
    console would, deterministically."""
    if script is not None and not isinstance(script, Script):
        script = load_script(script)
    sc = _scenario(scenario_path, spec_path, script)
    horizon = _horizon(until, script)
    try:
        mcap = McapLog(log_path) if log_path else None
    except RetaskError as e:
        raise RetaskError(f"--log {e.message}") from None
    log = _Records(mcap)
    try:
        s = Session(sc, dt=dt, log=log, predict=predict, predict_period_s=RUNNER_PREDICT_PERIOD_S, backend=backend)
        seen = _Seen(script, progress)
        seen.run(s, horizon)
    finally:
        log.close()
    mon = check_records(log.messages)  # the independent check, from the log records alone
    return _summary(sc, s, seen, mon, log_path, mcap)


def _scenario(scenario_path: str | Path, spec_path: str | None, script: Script | None):
    """The scenario with the script's spec and robot start, and ``--spec`` over both."""
    sc = load_scenario(scenario_path)
    spec_text = spec_source = None
    if script is not None and script.spec is not None:
        spec_text, spec_source = script.spec, f"{script.path}:spec"
    if spec_path is not None:
        try:
            spec_text = Path(spec_path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise RetaskError(f"{spec_path}: cannot read spec: {getattr(e, 'strerror', None) or e}") from None
        spec_source = spec_path
    if spec_text is not None:
        sc = sc.with_spec(spec_text, spec_source)
    if script is not None and script.robot:
        sc = sc.with_robot(**script.robot)
    return sc


def _horizon(until: float | None, script: Script | None) -> float:
    """Seconds to run: ``--until``, else the script's ``until``, else DEFAULT_UNTIL."""
    horizon = until if until is not None else (script.until if script is not None and script.until else None)
    horizon = DEFAULT_UNTIL if horizon is None else horizon
    if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and 0 < horizon <= MAX_UNTIL):
        raise RetaskError(f"--until must be in (0, {MAX_UNTIL:g}] seconds, got {horizon!r}")
    return float(horizon)


class _Seen:
    """What a run saw, step by step: the script's actions done at their times (a failed one is recorded and
    the run goes on), which run was followed when, each warning once, and a run-stop."""

    def __init__(self, script: Script | None, progress):
        self.script = script
        self.progress = progress
        self.actions = list(script.actions) if script is not None else []
        self.runstop: str | None = None
        self.action_errors: list[dict] = []
        self.warnings: list[dict] = []
        self.followed: list[dict] = []
        self._warned: set = set()
        self._world_warned = 0
        self.physics: list[tuple[float, dict]] = []
        """(t, the backend's ``physics()``) after every step, for a backend that measures any (MuJoCo)."""

    def run(self, s: Session, horizon: float) -> None:
        ai = 0
        for _ in range(int(math.floor(horizon / s.dt + 1e-9)) + 1):
            while ai < len(self.actions) and reached(s.t, self.actions[ai].t):  # core.clock's rule
                self._act(s, self.actions[ai])
                ai += 1
            try:
                r = s.step()
            except RetaskError as e:
                if e.kind == "runstop":
                    self.runstop = e.message
                    return
                raise
            self._note(s, r)

    def _act(self, s: Session, a: Action) -> None:
        try:
            if a.kind == "event":
                s.event(a.name, a.value)
            elif a.kind == "modify":
                wait_warm(30.0)  # Spot's helper starts with the session; sim time waits, not the edit
                s.modify(a.text)
            else:
                s.move(a.name, a.x, a.y)
        except RetaskError as e:  # SpecError included: its text has the line and the caret
            where = f"{self.script.path if self.script else '<script>'}: action[{a.index}] ({a.describe()})"
            msg = e.format() if isinstance(e, SpecError) else e.message
            self.action_errors.append({"t": s.t, "action": a.index, "error": msg, "kind": e.kind})
            if self.progress:
                self.progress(f"{where}: {msg}")

    def _note(self, s: Session, r) -> None:
        ph = s.world.physics()
        if ph:
            self.physics.append((s.t, ph))
        if not self.followed or self.followed[-1]["followed"] != r.followed:
            self.followed.append({"t": r.t, "followed": r.followed})
        for wn in r.warnings:
            key = (wn.kind, wn.prop, wn.t)
            if key not in self._warned:
                self._warned.add(key)
                self.warnings.append(warning_record(wn, r.t))
        new = s.world_warnings[self._world_warned:]
        self._world_warned += len(new)
        self.warnings.extend(dict(wr) for wr in new)


def _summary(sc, s: Session, seen: _Seen, mon, log_path: str | None, mcap: McapLog | None) -> dict:
    """The ``--json`` object: the monitor's verdict from the log records, what the run saw, where it ended."""
    tel = s.telemetry()
    stats = s.step_stats()
    last = s.last
    summary = {
        "scenario": sc.name,
        "satisfied": bool(mon.satisfied and seen.runstop is None),
        "monitor_satisfied_so_far": bool(mon.satisfied_so_far),
        "runstop": seen.runstop,
        "outcome": tel["outcome"],
        "obligations": [_physical(o.to_dict(), seen.physics if not mon.satisfied else []) for o in mon.obligations],
        "backend": s.world.name,
        "physics": s.world.physics(),
        "branches": [{"branch": b, "satisfied": ok} for b, ok in mon.branches],
        "warnings": seen.warnings,
        "feedback": list(s.feedback),
        "modifications": [
            {"t": m["t"], "text": m["text"], "kinds": m["kinds"], "ms": m["ms"], "ok": m["ok"]} for m in s.modifications
        ],
        "events": list(s.event_log),
        "moves": list(s.moves),
        "action_errors": seen.action_errors,
        "followed": seen.followed,
        "world_events": tel["world_events"],
        "step_ms": {
            "median": stats["step"]["median"],
            "p99": stats["step"]["p99"],
            "mean": stats["step"]["mean"],
            "max": stats["step"]["max"],
            "executor_median": stats["executor"]["median"],
            "executor_p99": stats["executor"]["p99"],
            "n": stats["step"]["n"],
        },
        "executor": {
            "satisfied_so_far": bool(last.satisfied_so_far) if last else True,
            "props": [p.to_dict() for p in last.props] if last else [],
        },
        "final": {k: tel[k] for k in ("t", "state", "tip", "entities", "held", "placed_on", "contacts", "spec")},
        "log": log_path,
        "log_error": mcap.error if mcap is not None else None,
    }
    return jsonable(summary)


PHYSICS_WINDOW_S = 5.0
"""Seconds before a violation whose measured slip and lag the summary names as its physical reason."""


def _physical(ob: dict, physics: list[tuple[float, dict]]) -> dict:
    """An obligation's record, with ``physical``: for a violated one on a backend that measures its physics,
    what the robot's body did in the PHYSICS_WINDOW_S before (slip, lag behind the command, contacts), so a
    failure on MuJoCo is never silent about its physical side."""
    tv = ob.get("violated_at")
    if ob.get("status") != "violated" or tv is None or not physics:
        return ob
    win = [p for t, p in physics if tv - PHYSICS_WINDOW_S < t <= tv + 1e-9] or [physics[-1][1]]
    slip = sum(p.get("slip_step_m", 0.0) for p in win)
    lag = max(p.get("base_lag_m", 0.0) for p in win)
    blocked = sorted({k for p in win for k in p.get("blocked_by", ())})
    parts = [f"base slipped {slip * 100:.1f} cm sideways", f"lagged its command by up to {lag * 100:.1f} cm"]
    if blocked:
        parts.append("touched " + ", ".join(blocked))
    text = f"in the {PHYSICS_WINDOW_S:g} s before t = {tv:.2f}: " + ", ".join(parts)
    return ob | {"physical": text, "physical_slip_m": slip, "physical_lag_m": lag}


def _print_summary(sm: dict, out) -> None:
    p = lambda *a: print(*a, file=out)  # noqa: E731
    f = sm["final"]
    p(
        f"scenario {sm['scenario']}: ran to t = {f['t']:.2f} s"
        + (f" (RUN-STOP: {sm['runstop']})" if sm["runstop"] else "")
    )
    p(f"satisfied: {'yes' if sm['satisfied'] else 'NO'}; world: {sm['outcome']['text']}")
    for o in sm["obligations"]:
        met = f"met at {o['met_at']:.2f}" if o["met_at"] is not None else o["status"]
        if o["status"] == "violated" and o["violated_at"] is not None:
            met = f"VIOLATED at {o['violated_at']:.2f}"
        dl = "inf" if o["deadline"] is None else f"{o['deadline']:.2f}"
        br = f" [branch {o['branch']}]" if o["branch"] else ""
        p(f"  {o['kind']} armed {o['armed_at']:.2f} deadline {dl}: {met}  {o['prop']}{br}")
        if o.get("physical"):
            p(f"    {sm['backend']}: {o['physical']}")
    for w in sm["warnings"]:
        p(f"warning t={w['t']:.2f} {w['kind']}: {w['text']}")
        if w["suggestion"]:
            p("    suggest: " + w["suggestion"].strip().replace("\n", "\n             "))
    for m in sm["modifications"]:
        total = m["ms"].get("total")
        text = m["text"].strip().replace("\n", "\n    ")
        p(f"modification t={m['t']:.2f} {'+'.join(m['kinds']) or '-'} ({total:.1f} ms): {text}")
    for fb in sm["feedback"]:
        p(f"feedback t={fb['t']:.2f} {fb['kind']}: {fb['text']}")
    for e in sm["action_errors"]:
        p(f"action error t={e['t']:.2f} action[{e['action']}]: {e['error']}")
    for e in sm["world_events"]:
        p(f"world t={e['t']:.2f}: {e['text']}")
    st = sm["step_ms"]
    if st["median"] is not None:
        p(f"step ms: median {st['median']:.3f}, p99 {st['p99']:.3f} (executor median {st['executor_median']:.3f})")
    p(f"final: held {f['held']}, placed_on {f['placed_on']}, contacts {f['contacts']}")
    if sm["log"]:
        p(f"log: {sm['log']}" + (f" ({sm['log_error']})" if sm.get("log_error") else ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="retask sim", description="Run a scenario headless, faster than real time.")
    ap.add_argument("scenario", help="scenario TOML, or a built-in name (lab, lab_far, lab_fleet)")
    ap.add_argument("--spec", help="spec file replacing the scenario's (and the script's), or a built-in name")
    ap.add_argument("--script", help="script TOML with [[action]] tables, or a built-in name (demo0 .. demo4)")
    ap.add_argument("--until", type=float, help=f"seconds to run (default: the script's, else {DEFAULT_UNTIL:g})")
    ap.add_argument("--dt", type=float, default=0.05, help="control period in seconds (default 0.05)")
    ap.add_argument("--log", help="write an MCAP log (opens in Foxglove)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--backend", choices=BACKENDS, default=None,
                    help="what moves: pymunk (the 2-D lab, default) or mujoco (the 3-D Stretch with real dynamics; "
                         "pip install 'retask[mujoco]'); default: the scenario's")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:
        return 0 if e.code == 0 else 2
    msgs: list[str] = []
    try:
        sm = run(
            resolve("scenario", args.scenario),
            spec_path=args.spec and resolve("spec", args.spec),
            script=args.script and resolve("script", args.script),
            until=args.until,
            dt=args.dt,
            log_path=args.log,
            progress=msgs.append,
            backend=args.backend,
        )
    except SpecError as e:
        if args.json:
            print(json.dumps({"ok": False, "error": e.to_dict() | {"text": e.format()}}))
        else:
            print(e.format(), file=sys.stderr)
        return 2
    except RetaskError as e:
        if args.json:
            print(json.dumps({"ok": False, "error": e.to_dict()}))
        else:
            print(f"retask sim: {e.message}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(sm | {"ok": True}, allow_nan=False, default=str))
    else:
        for m in msgs:
            print(m, file=sys.stderr)
        _print_summary(sm, sys.stdout)
    if sm["runstop"]:
        return 3
    return 0 if sm["satisfied"] else 1


if __name__ == "__main__":
    sys.exit(main())
