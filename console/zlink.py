"""The fleet's wire on Zenoh: session configuration, key names and the JSON request/reply shape.

Why one module: the robot process (``console.robot``) and the console side (``console.fleet``) must agree on
every key and message; both import them from here. Zenoh (``eclipse-zenoh``) is the bus; nothing here
relays or queues messages itself.

Keys, under ``retask/<fleet>/<robot>/``::

    state    published every control step: pose, sim time t, wall clock, mode (small; the scene and peers)
    status   published ~4 Hz and on every change: banner, phase, warnings, obligations, spec, events
    alive    a liveliness token, held while the robot's Zenoh session is open (discovery)
    cmd      queryable: {"op": "event" | "modify" | "move" | "pause" | "resume" | "info" | "status", ...}
    stop     queryable: {"reason": "..."} -> run-stop; its own thread, never behind a modification

Sessions are peers with multicast scouting off: every process lists its endpoints (``listen`` /
``connect``, e.g. ``tcp/127.0.0.1:7450``); Zenoh's gossip tells the peers about each other's listeners, so a
console connected to one robot finds the rest.

A reply is one JSON object: ``{"ok": true, "robot", "op", "result"}`` or, sent as a Zenoh error reply,
``{"ok": false, "robot", "op", "error": {"kind", "message", "field"?}}``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from core.errors import RetaskError
from sim2d.jsonable import json_default

PREFIX = "retask"
STATE, STATUS, ALIVE, CMD, STOP = "state", "status", "alive", "cmd", "stop"
CMD_OPS = ("event", "modify", "move", "pause", "resume", "info", "status")
DEFAULT_PORT = 7450
"""Robot i of a scenario listens on tcp/127.0.0.1:(DEFAULT_PORT + i) unless told otherwise."""
MAX_REQUEST_BYTES = 200_000
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]{0,63}$")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


def check_name(name: Any, what: str) -> str:
    """A fleet or robot name: it becomes one chunk of a Zenoh key, so no '/', '*', '$' or spaces."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise RetaskError(f"{what} must be an identifier (letters, digits, _ or -), got {name!r}", kind="bad_request")
    return name


def key(fleet: str, robot: str, leaf: str) -> str:
    return f"{PREFIX}/{fleet}/{robot}/{leaf}"


def robot_of(key_expr: Any, fleet: str) -> str | None:
    """The robot chunk of ``retask/<fleet>/<robot>/<leaf>``, or None for a key of another shape."""
    parts = str(key_expr).split("/")
    if len(parts) != 4 or parts[0] != PREFIX or parts[1] != fleet:
        return None
    return parts[2]


def default_endpoint(index: int) -> str:
    return f"tcp/127.0.0.1:{DEFAULT_PORT + index}"


def config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """A peer session with multicast scouting off, listening and connecting exactly where told."""
    for ep in (*listen, *connect):
        if not isinstance(ep, str) or not _ENDPOINT.match(ep):
            raise RetaskError(f"endpoint {ep!r}: expected e.g. tcp/127.0.0.1:7450", kind="bad_request")
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


def encode(obj: Any) -> bytes:
    """One message as JSON bytes (strict: non-finite floats must have become None, ``jsonable``)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, default=json_default).encode()


def decode_request(payload: Any) -> dict:
    """A request's JSON object; a missing payload is ``{}``. Errors name what is wrong."""
    if payload is None:
        return {}
    raw = payload.to_bytes() if hasattr(payload, "to_bytes") else bytes(payload)
    if len(raw) > MAX_REQUEST_BYTES:
        raise RetaskError(f"request is {len(raw)} bytes (at most {MAX_REQUEST_BYTES})", kind="too_large")
    if not raw.strip():
        return {}
    try:
        msg = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise RetaskError("request is not UTF-8 text", kind="bad_request") from None
    except json.JSONDecodeError as e:
        where = f"line {e.lineno} column {e.colno}"
        raise RetaskError(f"request is not JSON: {e.msg} at {where}", kind="bad_json") from None
    if not isinstance(msg, dict):
        raise RetaskError(f"request must be a JSON object, got {type(msg).__name__}", kind="bad_request")
    return msg


def bad_field(field: str, problem: str, kind: str = "bad_request") -> RetaskError:
    """An error naming the request field at fault (the reply carries ``field``)."""
    e = RetaskError(f"{field}: {problem}", kind=kind)
    e.field = field  # type: ignore[attr-defined]
    return e


def check_fields(msg: dict, allowed: Iterable[str]) -> None:
    allowed = set(allowed) | {"op"}
    for k in msg:
        if k not in allowed:
            raise bad_field(k, f"unknown field (expected {', '.join(sorted(allowed))})")


@dataclass(frozen=True)
class Reply:
    """One robot's answer to a query."""

    robot: str
    ok: bool
    body: dict

    @property
    def result(self) -> Any:
        return self.body.get("result")

    @property
    def error(self) -> dict:
        return self.body.get("error") or {}


def parse_reply(r: Any, fleet: str) -> Reply:
    sample = r.ok if r.ok is not None else r.err
    try:
        body = json.loads(sample.payload.to_bytes())
    except (ValueError, UnicodeDecodeError):
        body = {"ok": False, "error": {"kind": "bad_reply", "message": "reply is not JSON"}}
    if not isinstance(body, dict):
        body = {"ok": False, "error": {"kind": "bad_reply", "message": "reply is not a JSON object"}}
    robot = body.get("robot")
    if not isinstance(robot, str):
        robot = robot_of(getattr(sample, "key_expr", ""), fleet) or "?"
    return Reply(robot, bool(body.get("ok")) and r.ok is not None, body)


def query(session: zenoh.Session, key_expr: str, msg: dict | bytes | None, timeout: float, fleet: str) -> list[Reply]:
    """Send one query and collect every reply (one per matching robot) within ``timeout`` seconds."""
    payload = msg if isinstance(msg, bytes) or msg is None else encode(msg)
    replies = session.get(
        key_expr,
        payload=payload,
        timeout=timeout,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    return [parse_reply(r, fleet) for r in replies]
