"""Scenario files (TOML): the lab's arena, walls, robot start, entities, vocabulary and spec.

Layout (see ``static/scenarios/lab.toml``)::

    name = "lab"
    spec_file = "../specs/collect.stl"     # or: spec = "..." (inline); the path is relative to this file
    extends = "other.toml"                 # optional: start from another scenario and override keys

    [arena]            width = 16.0, height = 9.0                      (metres; walls all round)
    [[walls]]          a = [x, y], b = [x, y], thickness = 0.1          (interior walls)
    [robot]            x, y, theta (rad), d (m), z (m), beta (cm)       (see sim2d.robot.stretch for units)
    [[robot]]          name, x, y, theta, d, z, beta, spec | spec_file  (a fleet: one table per robot, instead
                       of [robot]; a robot without a spec runs the scenario's; see ``Scenario.for_robot``)
    [entities.NAME]    kind = "object" | "depot" | "cone", x, y, z, radius, height
    [vocabulary]       events = ["pick"]
    [vocabulary.lets]  d_obj = "dist(obj1)", theta_obj = "bearing(obj1)", ...

Every error is a ``RetaskError`` naming the file, the key (``entities.obj1.x``) and the problem.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from core.errors import RetaskError, SpecError
from core.parse import parse, vocab_lets
from core.vocabulary import Vocabulary
from retask_static import hint

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from sim2d.robot.interface import BACKENDS, DEFAULT_BACKEND, RobotBackend
from sim2d.robot.mujoco_stretch import MujocoWorld
from sim2d.robot.pymunk_lab import KINDS, PEER, EntitySpec, RobotStart, Wall, World, _seg_point_dist
from sim2d.robot.stretch import DEFAULT_LIMITS, HEADING_NAME, JOINT_NAMES, POSITION_NAMES, STATE_NAMES, StretchLimits

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MAX_EXTENDS = 8
DEFAULT_RADIUS = {"object": 0.04, "depot": 0.25, "cone": 0.1}
ENTITY_ATTRS = ("x", "y", "z")


@dataclass(frozen=True)
class FleetRobot:
    """One ``[[robot]]`` of a fleet scenario: its name, start and the task it starts with."""

    name: str
    start: RobotStart
    spec_text: str | None = None
    spec_path: str | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    path: str
    arena: tuple[float, float]
    robot: RobotStart
    entities: tuple[EntitySpec, ...]
    walls: tuple[Wall, ...] = ()
    lets: tuple[tuple[str, str], ...] = ()
    events: tuple[str, ...] = ()
    spec_text: str | None = None
    spec_path: str | None = None
    description: str = ""
    limits: StretchLimits = DEFAULT_LIMITS
    fleet: tuple[FleetRobot, ...] = ()
    """The ``[[robot]]`` tables; empty for a single-robot scenario."""
    backend: str = DEFAULT_BACKEND
    """The robot backend it runs on (``sim2d.robot.interface.BACKENDS``); ``with_backend`` / ``--backend``
    override it."""
    vocabulary: Vocabulary = field(default=None, compare=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.vocabulary is None:
            vocab = Vocabulary(
                state=STATE_NAMES,
                position=POSITION_NAMES,
                heading=HEADING_NAME,
                entities=tuple((e.name, ENTITY_ATTRS) for e in self.entities),
                lets=self.lets,
                events=self.events,
            )
            object.__setattr__(self, "vocabulary", vocab)

    def entity(self, name: str) -> EntitySpec:
        for e in self.entities:
            if e.name == name:
                return e
        raise RetaskError(f"{self.path}: no entity {name!r}")

    def world(self, dt: float = 0.05, **kw) -> RobotBackend:
        """The robot backend this scenario names (``backend``), built at its start: the pymunk lab, or the
        3-D Stretch in MuJoCo (``sim2d.robot.mujoco_stretch``, which imports mujoco only then)."""
        if self.backend == "mujoco":
            return MujocoWorld(self.arena, self.robot, self.entities, self.walls, limits=self.limits, dt=dt, **kw)
        return World(self.arena, self.robot, self.entities, self.walls, limits=self.limits, dt=dt, **kw)

    def with_backend(self, name: str | None) -> Scenario:
        """A copy running on backend ``name`` (None: unchanged); an unknown name is a RetaskError."""
        if name is None:
            return self
        if name not in BACKENDS:
            raise RetaskError(f"unknown backend {name!r} (expected one of {', '.join(BACKENDS)})", kind="backend")
        return replace(self, backend=name, vocabulary=self.vocabulary)

    def with_robot(self, **kw) -> Scenario:
        """A copy with some robot start values replaced (``x``, ``y``, ``theta``, ``d``, ``z``, ``beta``)."""
        bad = set(kw) - set(STATE_NAMES)
        if bad:
            raise RetaskError(f"robot.{sorted(bad)[0]}: unknown key (expected {', '.join(STATE_NAMES)})")
        clean = {}
        for k, v in kw.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise RetaskError(f"robot.{k}: expected a finite number, got {v!r}")
            clean[k] = float(v)
        sc = replace(self, robot=replace(self.robot, **clean), vocabulary=self.vocabulary)
        World(sc.arena, sc.robot, sc.entities, sc.walls, limits=sc.limits)  # validates the new start
        return sc

    def with_spec(self, text: str, path: str | None = None) -> Scenario:
        return replace(self, spec_text=text, spec_path=path, vocabulary=self.vocabulary)

    def fleet_robot(self, name: str) -> FleetRobot:
        for fr in self.fleet:
            if fr.name == name:
                return fr
        known = ", ".join(fr.name for fr in self.fleet) or "none: the scenario has no [[robot]] tables"
        raise RetaskError(f"{self.path}: no robot {name!r} (its robots: {known})", kind="scenario")

    def for_robot(self, name: str) -> Scenario:
        """The scenario as robot ``name`` of the fleet sees it: its start and task, and every other robot as
        a ``peer`` entity (x, y, z) at that robot's start, so predicates may say ``dist(r2)``."""
        me = self.fleet_robot(name)
        peers = tuple(
            EntitySpec(fr.name, PEER, fr.start.x, fr.start.y, 0.0, self.limits.base_radius)
            for fr in self.fleet
            if fr.name != name
        )
        return Scenario(
            name=self.name,
            path=self.path,
            arena=self.arena,
            robot=me.start,
            entities=self.entities + peers,
            walls=self.walls,
            lets=self.lets,
            events=self.events,
            spec_text=me.spec_text if me.spec_text is not None else self.spec_text,
            spec_path=me.spec_path if me.spec_text is not None else self.spec_path,
            description=self.description,
            limits=self.limits,
            fleet=self.fleet,
            backend=self.backend,
        )


# ---------------------------------------------------------------- loading


class Reader:
    """Typed look-ups in a TOML table whose every error names the file and the key (``file: key: problem``,
    RetaskError of ``kind``): the scenario reader's, and the runner's for scripts."""

    def __init__(self, file: str, kind: str = "scenario"):
        self.file = file
        self.kind = kind

    def err(self, key: str, problem: str) -> RetaskError:
        return RetaskError(f"{self.file}: {key}: {problem}", kind=self.kind)

    def table(self, data: dict, key: str, *, required: bool = True) -> dict:
        val = self._lookup(data, key, required)
        if val is None:
            return {}
        if not isinstance(val, dict):
            raise self.err(key, f"expected a table, got {type(val).__name__}")
        return val

    def _lookup(self, data: dict, key: str, required: bool, prefix: str = ""):
        node = data
        walked: list[str] = []
        for part in key.split("."):
            if not isinstance(node, dict):  # e.g. ``arena = 6`` where [arena] is a table
                raise self.err(_join(prefix, ".".join(walked)), f"expected a table, got {type(node).__name__}")
            if part not in node:
                if required:
                    raise self.err(_join(prefix, key), "missing key")
                return None
            node = node[part]
            walked.append(part)
        return node

    def number(
        self, data: dict, key: str, default: float | None = None, *, positive: bool = False, prefix: str = ""
    ) -> float:
        val = self._lookup(data, key, default is None, prefix)
        key = _join(prefix, key)
        if val is None:
            return float(default)  # type: ignore[arg-type]
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise self.err(key, f"expected a number, got {type(val).__name__} {val!r}")
        f = float(val)
        if not math.isfinite(f):
            raise self.err(key, f"expected a finite number, got {val!r}")
        if positive and f <= 0:
            raise self.err(key, f"expected a positive number, got {val!r}")
        return f

    def string(self, data: dict, key: str, default: str | None = None, *, prefix: str = "") -> str:
        val = self._lookup(data, key, default is None, prefix)
        key = _join(prefix, key)
        if val is None:
            return default  # type: ignore[return-value]
        if not isinstance(val, str):
            raise self.err(key, f"expected a string, got {type(val).__name__} {val!r}")
        return val

    def point(self, data: dict, key: str, *, prefix: str = "") -> tuple[float, float]:
        val = self._lookup(data, key, True, prefix)
        key = _join(prefix, key)
        if (
            not isinstance(val, list)
            or len(val) != 2
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in val)
        ):
            raise self.err(key, f"expected [x, y] (two numbers), got {val!r}")
        if not all(math.isfinite(float(v)) for v in val):
            raise self.err(key, f"expected finite numbers, got {val!r}")
        return float(val[0]), float(val[1])

    def unknown(self, data: dict, prefix: str, allowed: set[str]) -> None:
        for k in data:
            if k not in allowed:
                where = f"{prefix}.{k}" if prefix else k
                raise self.err(where, f"unknown key (expected one of {', '.join(sorted(allowed))})")


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def read_toml(path: str | Path, kind: str) -> dict:
    """A TOML file as a dict; every way it can fail is a RetaskError(kind) naming the file (scenarios and
    runner scripts share this)."""
    file = str(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise RetaskError(f"{file}: no such {kind} file{hint(kind)}", kind=kind) from None
    except OSError as e:
        raise RetaskError(f"{file}: cannot read: {e.strerror or e}", kind=kind) from None
    except tomllib.TOMLDecodeError as e:
        raise RetaskError(f"{file}: not valid TOML: {e}", kind=kind) from None
    except UnicodeDecodeError:
        raise RetaskError(f"{file}: not valid UTF-8 text", kind=kind) from None


def _read_toml(path: Path, depth: int = 0) -> dict:
    file = str(path)
    data = read_toml(path, "scenario")
    ext = data.pop("extends", None)
    if ext is not None:
        if not isinstance(ext, str):
            raise RetaskError(f"{file}: extends: expected a file name, got {ext!r}", kind="scenario")
        if depth >= _MAX_EXTENDS:
            raise RetaskError(f"{file}: extends: chain longer than {_MAX_EXTENDS} (a cycle?)", kind="scenario")
        parent = _read_toml(path.parent / ext, depth + 1)
        # a spec given here replaces the parent's, whichever form either uses
        if "spec" in data or "spec_file" in data:
            parent.pop("spec", None)
            parent.pop("spec_file", None)
            parent.pop("_spec_base", None)
        data = _merge(parent, data)
    if "spec_file" in data and "_spec_base" not in data:
        data["_spec_base"] = str(path.parent)
    return data


TOP_KEYS = {"name", "description", "spec", "spec_file", "arena", "walls", "robot", "entities", "vocabulary", "backend"}


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file. Raises RetaskError naming the file, key and problem."""
    path = Path(path)
    file = str(path)
    data = _read_toml(path)
    spec_base = data.pop("_spec_base", str(path.parent))
    r = Reader(file)
    r.unknown(data, "", TOP_KEYS)
    arena = (r.number(data, "arena.width", positive=True), r.number(data, "arena.height", positive=True))
    r.unknown(r.table(data, "arena"), "arena", {"width", "height"})
    walls = _walls(r, data, arena)
    robot, fleet_tables = _robot(r, data, arena, walls)
    ents = _entities(r, data, arena, walls, robot)
    events, lets = _vocabulary(r, data, ents)
    spec_text, spec_path = _spec(r, data, spec_base)
    sc = Scenario(
        name=r.string(data, "name", path.stem),
        path=file,
        arena=arena,
        robot=robot,
        entities=ents,
        walls=walls,
        lets=lets,
        events=events,
        spec_text=spec_text,
        spec_path=spec_path,
        description=r.string(data, "description", ""),
        fleet=_fleet(r, fleet_tables, arena, walls, spec_base),
        backend=_backend(r, data),
    )
    _check_lets(sc, r)
    _check_fleet(sc, r)
    return sc


def _backend(r: Reader, data: dict) -> str:
    """``backend = "pymunk" | "mujoco"``: what the scenario runs on unless a command line names another."""
    name = r.string(data, "backend", DEFAULT_BACKEND)
    if name not in BACKENDS:
        raise r.err("backend", f"unknown backend {name!r} (expected one of {', '.join(BACKENDS)})")
    return name


def _walls(r: Reader, data: dict, arena: tuple[float, float]) -> tuple[Wall, ...]:
    width, height = arena
    walls = []
    raw_walls = data.get("walls", [])
    if not isinstance(raw_walls, list):
        raise r.err("walls", "expected an array of tables ([[walls]])")
    for i, w in enumerate(raw_walls):
        key = f"walls[{i}]"
        if not isinstance(w, dict):
            raise r.err(key, "expected a table with a, b, thickness")
        r.unknown(w, key, {"a", "b", "thickness"})
        a, b = r.point(w, "a", prefix=key), r.point(w, "b", prefix=key)
        th = r.number(w, "thickness", 0.1, positive=True, prefix=key)
        for nm, p in (("a", a), ("b", b)):
            if not (0 <= p[0] <= width and 0 <= p[1] <= height):
                raise r.err(f"{key}.{nm}", f"{list(p)} is outside the arena {width:g} x {height:g}")
        walls.append(Wall(a, b, th))
    return tuple(walls)


def _robot(r: Reader, data: dict, arena: tuple[float, float], walls) -> tuple[RobotStart, list[dict]]:
    """The single-robot view's start and the fleet's tables (``[[robot]]``; none for a ``[robot]``)."""
    raw_fleet = data.get("robot")
    if isinstance(raw_fleet, list):  # [[robot]]: a fleet; the first robot is the single-robot view's start
        if not raw_fleet or not all(isinstance(t, dict) for t in raw_fleet):
            raise r.err("robot", "expected [robot] or one or more [[robot]] tables")
        return _robot_start(r, raw_fleet[0], "robot[0]", arena, walls, fleet=True), raw_fleet
    return _robot_start(r, r.table(data, "robot"), "robot", arena, walls), []


def _entities(r: Reader, data: dict, arena: tuple[float, float], walls, robot: RobotStart) -> tuple[EntitySpec, ...]:
    width, height = arena
    ents = []
    for ename, e in r.table(data, "entities").items():
        key = f"entities.{ename}"
        if not _NAME.match(ename) or ename in STATE_NAMES or ename == "robot":
            raise r.err(key, "entity names must be identifiers and not a state name or 'robot'")
        if not isinstance(e, dict):
            raise r.err(key, "expected a table")
        r.unknown(e, key, {"kind", "x", "y", "z", "radius", "height"})
        kind = r.string(e, "kind", prefix=key)
        if kind not in KINDS:
            raise r.err(f"{key}.kind", f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})")
        ex, ey = r.number(e, "x", prefix=key), r.number(e, "y", prefix=key)
        ez = r.number(e, "z", 0.0, prefix=key)
        rad = r.number(e, "radius", DEFAULT_RADIUS[kind], positive=True, prefix=key)
        hgt = r.number(e, "height", 0.0, prefix=key)
        if not (rad <= ex <= width - rad and rad <= ey <= height - rad):
            raise r.err(key, f"({ex:g}, {ey:g}) is outside the arena {width:g} x {height:g}")
        for i, w in enumerate(walls):
            if _seg_point_dist(w.a, w.b, (ex, ey)) < rad + w.thickness / 2:
                raise r.err(key, f"({ex:g}, {ey:g}) is inside walls[{i}]")
        if kind == "cone" and math.hypot(ex - robot.x, ey - robot.y) < rad + DEFAULT_LIMITS.base_radius:
            raise r.err(key, "cone overlaps the robot start")
        ents.append(EntitySpec(ename, kind, ex, ey, ez, rad, hgt))
    return tuple(ents)


def _vocabulary(r: Reader, data: dict, ents) -> tuple[tuple[str, ...], tuple[tuple[str, str], ...]]:
    """The declared events and the lets (as text: ``_check_lets`` parses them once the Scenario exists)."""
    voc = r.table(data, "vocabulary", required=False)
    r.unknown(voc, "vocabulary", {"events", "lets"})
    events = voc.get("events", [])
    if not isinstance(events, list) or not all(isinstance(x, str) and _NAME.match(x) for x in events):
        raise r.err("vocabulary.events", f"expected a list of event names, got {events!r}")
    lets = []
    raw_lets = voc.get("lets", {})
    if not isinstance(raw_lets, dict):
        raise r.err("vocabulary.lets", 'expected a table of name = "expression"')
    known = set(STATE_NAMES) | {e.name for e in ents} | set(events)
    for ln, lt in raw_lets.items():
        key = f"vocabulary.lets.{ln}"
        if not _NAME.match(ln) or ln in known:
            raise r.err(key, "a let name must be an identifier that is not a state, entity or event name")
        if not isinstance(lt, str) or not lt.strip():
            raise r.err(key, f"expected an expression as text, got {lt!r}")
        lets.append((ln, lt))
    return tuple(events), tuple(lets)


def _spec(r: Reader, data: dict, spec_base: str) -> tuple[str | None, str | None]:
    """(spec text, the file it came from) of ``spec`` or ``spec_file``; (None, None) without either."""
    if "spec" in data and "spec_file" in data:
        raise r.err("spec", "give either spec or spec_file, not both")
    if "spec" in data:
        return r.string(data, "spec"), None
    if "spec_file" not in data:
        return None, None
    sp = Path(spec_base) / r.string(data, "spec_file")
    try:
        return sp.read_text(encoding="utf-8"), str(sp)
    except (OSError, UnicodeDecodeError) as ex_:
        raise r.err("spec_file", f"cannot read {sp}: {getattr(ex_, 'strerror', None) or ex_}") from None


_START_KEYS = set(STATE_NAMES)


def _robot_start(r: Reader, tab: dict, key: str, arena, walls, *, fleet: bool = False) -> RobotStart:
    """A robot start table (``[robot]`` or one ``[[robot]]``), every value checked against the lab."""
    r.unknown(tab, key, _START_KEYS | ({"name", "spec", "spec_file"} if fleet else set()))
    L = DEFAULT_LIMITS
    robot = RobotStart(
        x=r.number(tab, "x", prefix=key),
        y=r.number(tab, "y", prefix=key),
        theta=r.number(tab, "theta", 0.0, prefix=key),
        d=r.number(tab, "d", 0.1, prefix=key),
        z=r.number(tab, "z", 0.5, prefix=key),
        beta=r.number(tab, "beta", 6.0, prefix=key),
    )
    for k, (lo, hi) in zip(JOINT_NAMES, L.ranges(), strict=True):
        v = getattr(robot, k)
        if not lo <= v <= hi:
            raise r.err(f"{key}.{k}", f"{v:g} is outside its range [{lo:g}, {hi:g}]")
    rr, (width, height) = L.base_radius, arena
    if not (rr <= robot.x <= width - rr and rr <= robot.y <= height - rr):
        raise r.err(key, f"start ({robot.x:g}, {robot.y:g}) is outside the arena {width:g} x {height:g}")
    for i, w in enumerate(walls):
        if _seg_point_dist(w.a, w.b, (robot.x, robot.y)) < rr + w.thickness / 2:
            raise r.err(key, f"start ({robot.x:g}, {robot.y:g}) overlaps walls[{i}]")
    return robot


def _fleet(r: Reader, tables: list[dict], arena, walls, spec_base: str) -> tuple[FleetRobot, ...]:
    out: list[FleetRobot] = []
    for i, tab in enumerate(tables):
        key = f"robot[{i}]"
        start = _robot_start(r, tab, key, arena, walls, fleet=True)
        name = r.string(tab, "name", prefix=key)
        if not _NAME.match(name) or name in STATE_NAMES or name == "robot":
            raise r.err(f"{key}.name", f"{name!r}: a robot name must be an identifier, not a state name or 'robot'")
        if any(fr.name == name for fr in out):
            raise r.err(f"{key}.name", f"robot {name!r} is declared twice")
        for fr in out:
            if math.hypot(fr.start.x - start.x, fr.start.y - start.y) < 2 * DEFAULT_LIMITS.base_radius:
                raise r.err(key, f"start ({start.x:g}, {start.y:g}) overlaps robot {fr.name!r}")
        text = path = None
        if "spec" in tab and "spec_file" in tab:
            raise r.err(f"{key}.spec", "give either spec or spec_file, not both")
        if "spec" in tab:
            text = r.string(tab, "spec", prefix=key)
        elif "spec_file" in tab:
            sp = Path(spec_base) / r.string(tab, "spec_file", prefix=key)
            try:
                text = sp.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as ex_:
                raise r.err(f"{key}.spec_file", f"cannot read {sp}: {getattr(ex_, 'strerror', None) or ex_}") from None
            path = str(sp)
        out.append(FleetRobot(name, start, text, path))
    return tuple(out)


def _check_fleet(sc: Scenario, r: Reader) -> None:
    """Robot names must not clash with the lab's names; each robot's task must parse in its own vocabulary."""
    taken = {e.name for e in sc.entities} | set(sc.events) | {n for n, _ in sc.lets}
    for i, fr in enumerate(sc.fleet):
        if fr.name in taken:
            raise r.err(f"robot[{i}].name", f"{fr.name!r} is already an entity, event or let name")
        mine = sc.for_robot(fr.name)
        if mine.spec_text is None:
            raise r.err(f"robot[{i}]", "no task: give spec or spec_file here or at the top of the scenario")
        try:
            parse(mine.spec_text, mine.vocabulary, source=mine.spec_path or f"{sc.path}:robot[{i}].spec")
        except SpecError as e:
            raise r.err(f"robot[{i}].spec", f"bad task: {e.format()}") from None


def _check_lets(sc: Scenario, r: Reader) -> None:
    """Parse and check the vocabulary's lets (names, cycles) with the core parser."""
    try:
        vocab_lets(sc.vocabulary)
    except SpecError as e:
        m = re.search(r"<vocabulary let (\w+)>", e.source or "")
        key = f"vocabulary.lets.{m.group(1)}" if m else "vocabulary.lets"
        raise r.err(key, f"bad expression: {e.format()}") from None
