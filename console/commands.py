"""Every operator command, declared once for every front door (the API, the page, the Zenoh robot).

A command is a typed request — a ``msgspec.Struct`` with ``forbid_unknown_fields`` whose annotations carry
its limits (``msgspec.Meta``) — plus what each door needs to know about it, in one :class:`Command`:

- ``right``: ``NONE`` (reading), ``VIEWER`` (RUN-STOP: the safe-direction act every viewer may take, with or
  without the operator token) or ``OPERATOR`` (everything that changes the robot, releasing a stop included);
- ``safety``: RUN-STOP, pause and hold (a pause for an edit) never queue behind other work (the page runs
  them on the click, the API answers ``run_stop`` the moment its frame is read);
- ``via``: how it leaves the caller's thread — ``NOW`` (on it: takes no lock a control step holds),
  ``CONTROL`` (waits at most one control period: a lane that slow work never occupies), ``BRIEF`` (the
  session lock for a moment) or ``SLOW`` (may take seconds: Spot, a batch of steps, a replay console). A door
  names one :class:`Lanes` — an executor per ``Via`` (``INLINE``: the caller's thread; a thread pool; one
  worker) — and :func:`submit` runs a request on the lane its declaration's ``via`` picks;
- ``doors``: which front doors offer it, and ``handler``: ``op_<name>`` of the door's target (the
  ConsoleApp for the API and the page, the RobotNode for Zenoh) or ``DOOR`` (the door answers it itself,
  e.g. the API's ``subscribe``).

:func:`decode` turns a JSON object into the typed request or raises a ``RetaskError`` naming the field
(``bad_request``; ``too_large`` for an oversized spec; ``unknown_op``); :func:`execute` calls its handler,
:func:`submit` on the lane of its ``via``.
Adding an op: one ``Struct`` and one ``Command`` here, plus its handler (``tests/test_commands.py`` checks
that no door handles an op this module does not declare, and docs/api.md's table against ``COMMANDS``).
"""

from __future__ import annotations

import concurrent.futures
import enum
import functools
import json
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Protocol

import msgspec

from console.loop import MAX_STEP_N
from console.telemetry import DETAIL_WHAT, PAGE_LIMIT
from console.wire import COORD_LIMIT, MAX_NAME_CHARS, MAX_SPEC_CHARS, SPEED_PERCENT_MAX, SPEED_PERCENT_MIN
from core.errors import RetaskError

MAX_REASON_CHARS = 500
MAX_PATH_CHARS = 4096
"""A log path (open_replay, open_log): longer is no path a console would have written."""
MAX_INDEX = 2**53 - 1
"""Largest integer a JSON client can send exactly (an offset, a modification's number)."""
MAX_GIVE_WAY = 16
"""Invariants one modification may let give way (``modify.give_way``)."""
SEEK_LIMIT_S = 1e9
REPLAY_SPEED_MAX = 1e3
TELEMETRY_HZ_RANGE = (1.0, 60.0)


class Right(enum.Enum):
    NONE = "none"
    VIEWER = "viewer"
    OPERATOR = "operator"


class Via(enum.Enum):
    NOW = "now"
    CONTROL = "control"
    BRIEF = "brief"
    SLOW = "slow"


API, GUI, ZENOH = "api", "gui", "zenoh"
DOOR = "door"
"""``Command.handler`` of an op its front door answers itself (nothing of the console's state changes)."""

_Name = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_NAME_CHARS)]
_Coord = Annotated[float, msgspec.Meta(gt=-COORD_LIMIT, lt=COORD_LIMIT)]
_Path = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_PATH_CHARS)]
_Prop = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_SPEC_CHARS)]


class _Req(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """A request's fields (``id``, ``op`` and ``token`` are the envelope, not fields)."""


# ---------------------------------------------------------------------------------------------- reading


class Ping(_Req):
    pass


class State(_Req):
    pass


class Detail(_Req):
    what: Literal[DETAIL_WHAT]  # type: ignore[valid-type]
    offset: Annotated[int, msgspec.Meta(ge=0, le=MAX_INDEX)] = 0
    limit: Annotated[int, msgspec.Meta(ge=1, le=PAGE_LIMIT)] = 100


class Subscribe(_Req):
    rate_hz: Annotated[float, msgspec.Meta(ge=TELEMETRY_HZ_RANGE[0], le=TELEMETRY_HZ_RANGE[1])] = 20.0


class Unsubscribe(_Req):
    pass


class Info(_Req):
    pass


class Status(_Req):
    pass


# ---------------------------------------------------------------------------------------------- acting


class RunStop(_Req):
    reason: Annotated[str, msgspec.Meta(max_length=MAX_REASON_CHARS)] | None = None


class Pause(_Req):
    pass


class Resume(_Req):
    pass


class Hold(_Req):
    """Pause for an edit (issue 21 §3): Apply (an applied modification) or ``release_hold`` resumes."""


class ReleaseHold(_Req):
    pass


class Event(_Req):
    name: _Name
    value: bool | None = None


class Modify(_Req):
    spec: str
    """At most ``MAX_SPEC_CHARS`` bytes of UTF-8 (checked below: ``too_large``, not ``bad_request``)."""
    dry_run: bool = False
    give_way: Annotated[tuple[_Prop, ...], msgspec.Meta(max_length=MAX_GIVE_WAY)] = ()
    """The invariants the operator lets give way to this change (proposition names or texts)."""

    def __post_init__(self) -> None:
        size = len(self.spec.encode("utf-8", "surrogatepass"))
        if size > MAX_SPEC_CHARS:  # Why: 64 Ki characters of "é" are 128 KiB; the parser's cap is in bytes
            raise field_error("too_large", "spec", f"spec: {size} bytes of UTF-8, at most {MAX_SPEC_CHARS} "
                              f"({MAX_SPEC_CHARS // 1024} KiB)")
        if not self.spec.strip():
            raise field_error("bad_request", "spec", "modify.spec must not be empty")


class Revert(_Req):
    index: Annotated[int, msgspec.Meta(ge=1, le=MAX_INDEX)]
    dry_run: bool = False


class Move(_Req):
    entity: _Name
    x: _Coord
    y: _Coord


class Speed(_Req):
    percent: Annotated[float, msgspec.Meta(ge=SPEED_PERCENT_MIN, le=SPEED_PERCENT_MAX)]


class Step(_Req):
    n: Annotated[int, msgspec.Meta(ge=1, le=MAX_STEP_N)] = 1


class Reset(_Req):
    pass


class Seek(_Req):
    t: Annotated[float, msgspec.Meta(ge=-SEEK_LIMIT_S, le=SEEK_LIMIT_S)]
    run: Annotated[int, msgspec.Meta(ge=1, le=MAX_INDEX)] | None = None
    """Which of the log's runs (1-based); another one than shown reads the log's index again (``SLOW``)."""


class ReplaySpeed(_Req):
    speed: Annotated[float, msgspec.Meta(gt=0, le=REPLAY_SPEED_MAX)]


class OpenReplay(_Req):
    path: _Path


class OpenLog(_Req):
    path: _Path


# ---------------------------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class Command:
    """One op as every door sees it (see the module docstring)."""

    name: str
    request: type[_Req]
    right: Right
    via: Via
    doors: frozenset[str]
    safety: bool = False
    handler: str = ""
    """``op_<name>`` of the door's target, or ``DOOR``."""

    @property
    def fields(self) -> tuple[str, ...]:
        return self.request.__struct_fields__

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(f.name for f in msgspec.structs.fields(self.request) if f.required)


def _cmd(name: str, request: type[_Req], right: Right, via: Via, doors: tuple[str, ...], *, safety: bool = False,
         door: bool = False) -> Command:
    return Command(name, request, right, via, frozenset(doors), safety, DOOR if door else f"op_{name}")


_ALL, _CONSOLE = (API, GUI, ZENOH), (API, GUI)
COMMANDS: dict[str, Command] = {c.name: c for c in (
    _cmd("ping", Ping, Right.NONE, Via.NOW, (API,), door=True),
    _cmd("state", State, Right.NONE, Via.NOW, (API,)),
    _cmd("detail", Detail, Right.NONE, Via.NOW, (API,), door=True),
    _cmd("subscribe", Subscribe, Right.NONE, Via.NOW, (API,), door=True),
    _cmd("unsubscribe", Unsubscribe, Right.NONE, Via.NOW, (API,), door=True),
    _cmd("info", Info, Right.NONE, Via.NOW, (ZENOH,)),
    _cmd("status", Status, Right.NONE, Via.NOW, (ZENOH,)),
    _cmd("run_stop", RunStop, Right.VIEWER, Via.NOW, _ALL, safety=True),
    _cmd("pause", Pause, Right.OPERATOR, Via.CONTROL, _ALL, safety=True),
    _cmd("resume", Resume, Right.OPERATOR, Via.NOW, _ALL),
    _cmd("hold", Hold, Right.OPERATOR, Via.CONTROL, _CONSOLE, safety=True),
    _cmd("release_hold", ReleaseHold, Right.OPERATOR, Via.NOW, _CONSOLE),
    _cmd("event", Event, Right.OPERATOR, Via.BRIEF, _ALL),
    _cmd("move", Move, Right.OPERATOR, Via.BRIEF, _ALL),
    _cmd("modify", Modify, Right.OPERATOR, Via.SLOW, _ALL),
    _cmd("revert", Revert, Right.OPERATOR, Via.SLOW, _CONSOLE),
    _cmd("speed", Speed, Right.OPERATOR, Via.BRIEF, _CONSOLE),
    _cmd("step", Step, Right.OPERATOR, Via.SLOW, _CONSOLE),
    _cmd("reset", Reset, Right.OPERATOR, Via.SLOW, _CONSOLE),
    _cmd("seek", Seek, Right.OPERATOR, Via.SLOW, _CONSOLE),
    _cmd("replay_speed", ReplaySpeed, Right.OPERATOR, Via.NOW, _CONSOLE),
    _cmd("open_replay", OpenReplay, Right.OPERATOR, Via.SLOW, _CONSOLE),
    _cmd("open_log", OpenLog, Right.OPERATOR, Via.SLOW, (GUI,)),
)}
"""Every op, by name."""


def ops(door: str) -> tuple[str, ...]:
    """The ops ``door`` offers, in declaration order."""
    return tuple(name for name, c in COMMANDS.items() if door in c.doors)


# ---------------------------------------------------------------------------------------------- decoding


def field_error(kind: str, field: str | None, message: str) -> RetaskError:
    """An error naming the request field at fault (replies carry it as ``field``)."""
    e = RetaskError(message, kind=kind)
    e.field = field  # type: ignore[attr-defined]
    return e


def _describe(v: Any) -> str:
    """A short description of a bad value (never the whole of a 400-digit number or a long string)."""
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, int):
        text = str(v)  # JSON integers have at most 4300 digits (Python's conversion limit)
        return text if len(text) <= 21 else f"an integer of {len(text.lstrip('-'))} digits"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return f"a string of {len(v)} characters"
    return f"a {type(v).__name__}"


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _bounds(meta: msgspec.Meta) -> str:
    lo = meta.ge if meta.ge is not None else meta.gt
    hi = meta.le if meta.le is not None else meta.lt
    if lo is not None and hi is not None:
        if meta.gt is not None and meta.lt is not None:
            return f" between {_num(lo)} and {_num(hi)} (exclusive)"
        if meta.gt is not None:
            return f" > {_num(lo)} and <= {_num(hi)}"
        return f" between {_num(lo)} and {_num(hi)}"
    if meta.max_length is not None:
        return f" of {meta.min_length or 0}-{meta.max_length} characters" if meta.min_length else \
            f" of at most {meta.max_length} characters"
    return ""


def expected(tp: Any) -> str:
    """What a field of type ``tp`` must be, in words from its declaration (the error messages say it)."""
    args = typing.get_args(tp)
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        base, *meta = args
        if typing.get_origin(base) in (tuple, list):
            most = [m.max_length for m in meta if isinstance(m, msgspec.Meta) and m.max_length is not None]
            return expected(base) + "".join(f" (at most {n} entries)" for n in most)
        return expected(base) + "".join(_bounds(m) for m in meta if isinstance(m, msgspec.Meta))
    if origin in (tuple, list):
        return f"a list of {expected(args[0])}" if args else "a list"
    if origin is Literal:
        return "one of: " + ", ".join(str(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        kinds = [a for a in args if a is not type(None)]
        return " or ".join(expected(a) for a in kinds) + (" or null" if len(kinds) < len(args) else "")
    return {float: "a finite number", int: "an integer", str: "a string", bool: "true or false"}.get(tp, str(tp))


def command(op: Any, door: str) -> Command:
    """The declared command ``op`` of ``door``, or an ``unknown_op`` error listing what the door offers."""
    c = COMMANDS.get(op) if isinstance(op, str) else None
    if c is None or door not in c.doors:
        if op is None:
            raise field_error("bad_request", "op", 'missing or non-string "op"')
        shown = op[:40] if isinstance(op, str) else _describe(op)
        raise field_error("unknown_op", "op", f"unknown op {shown!r}; known: {', '.join(sorted(ops(door)))}")
    return c


def decode(op: Any, fields: dict, door: str) -> _Req:
    """The typed request for ``op`` from a JSON object's fields (the envelope's ``id``/``op``/``token``
    already taken out), checked against its declaration: unknown and missing fields, then each field's type
    and limits, the first problem raised naming ``op.field``."""
    c = command(op, door)
    extra = sorted(k for k in fields if k not in c.fields)
    if extra:
        raise field_error("bad_request", str(extra[0])[:40],
                          f"unexpected field(s) for {c.name}: {', '.join(str(k)[:40] for k in extra[:5])}")
    for f in c.required:
        if f not in fields:
            raise field_error("bad_request", f, f'{c.name} needs "{f}"')
    hints = msgspec.structs.fields(c.request)
    values: dict[str, Any] = {}
    for info in hints:
        if info.name not in fields:
            continue
        v = fields[info.name]
        try:
            values[info.name] = msgspec.convert(v, info.type)
        except msgspec.ValidationError:
            raise field_error("bad_request", info.name,
                              f"{c.name}.{info.name} must be {expected(info.type)}, got {_describe(v)}") from None
    return c.request(**values)


def name_of(req: _Req) -> str:
    """The op a typed request is for."""
    return _BY_TYPE[type(req)].name


def execute(target: Any, req: _Req) -> Any:
    """Call the request's handler on ``target`` (``target.op_<name>(**fields)``): the one dispatch."""
    c = _BY_TYPE[type(req)]
    if c.handler == DOOR:
        raise RetaskError(f"{c.name} is answered by its front door, not by a handler", kind="internal")
    return getattr(target, c.handler)(**msgspec.structs.asdict(req))


_BY_TYPE = {c.request: c for c in COMMANDS.values()}


# ---------------------------------------------------------------------------------------------- lanes


class Lane(Protocol):
    """Where a call runs: ``submit(fn)`` returns the Future of ``fn()`` (a ``concurrent.futures.Executor``)."""

    def submit(self, fn: Callable[[], Any], /) -> concurrent.futures.Future: ...


class _Inline:
    """The caller's own thread: ``submit`` runs ``fn`` before it returns (a done Future)."""

    def submit(self, fn: Callable[[], Any], /) -> concurrent.futures.Future:
        f: concurrent.futures.Future = concurrent.futures.Future()
        try:
            f.set_result(fn())
        except BaseException as e:  # the Future carries it to the door, as a pool's would
            f.set_exception(e)
        return f


INLINE: Lane = _Inline()
"""The lane of a door's ``NOW`` ops (and any other it runs where the request arrived)."""


@dataclass(frozen=True)
class Lanes:
    """A door's lanes, one per ``Via``: how its ops leave the thread the request arrived on. A lane may
    serve several kinds (the Zenoh robot answers all but ``SLOW`` on its query thread); ``NOW`` is always
    ``INLINE``, so RUN-STOP waits on nothing."""

    control: Lane
    brief: Lane
    slow: Lane

    def of(self, via: Via) -> Lane:
        return {Via.NOW: INLINE, Via.CONTROL: self.control, Via.BRIEF: self.brief, Via.SLOW: self.slow}[via]


def submit(target: Any, req: _Req, lanes: Lanes, around: Callable[[Callable[[], Any]], Any] | None = None
           ) -> concurrent.futures.Future:
    """Run the request's handler on ``target`` on the lane its declaration's ``via`` names (``around(call)``,
    if given, runs the call, e.g. with who acts named); the Future of its result. The one way a door's op
    leaves the thread it arrived on."""
    call = functools.partial(execute, target, req)
    return lanes.of(_BY_TYPE[type(req)].via).submit(functools.partial(around, call) if around else call)
