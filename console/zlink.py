"""The fleet's wire on Zenoh: session configuration, key names and the JSON request/reply shape.

Why one module: the robot process (``console.robotlink``, ``console.robotdoor``) and the console side
(``console.fleetlink``) must agree on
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
from sim2d.task.jsonable import json_default

PREFIX = "retask"
STATE, STATUS, ALIVE, CMD, STOP = "state", "status", "alive", "cmd", "stop"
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


def default_endpoint(index: int, secure: bool = True) -> str:
    return f"{'tls' if secure else 'tcp'}/127.0.0.1:{DEFAULT_PORT + index}"


CONSOLE_PREFIX = "retask-console"
"""Consoles' own keys, ``retask-console/<fleet>/<console>``: their heartbeat (the robots' deadman). A prefix
of its own, so no robot name can ever match a console's key (and the reverse)."""


def console_key(fleet: str, console: str) -> str:
    return f"{CONSOLE_PREFIX}/{fleet}/{console}"


def _rule(rid: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages), "key_exprs": list(keys)}


def acl(fleet: str, me: str, robots: Sequence[str], consoles: Sequence[str]) -> dict:
    """Zenoh's access control (``access_control``, 1.x format) for the session of ``me`` in a fleet.

    Default deny, in both directions; subjects are the peers' certificate common names (``cert_common_names``;
    a peer without a certificate of the fleet's CA never gets a TLS link at all). What each session lets
    *in* from a peer, by that peer's name:

    - robot rN: ``put`` and ``liveliness_token`` only under its own ``retask/<fleet>/rN/**``;
      ``declare_queryable`` and ``reply`` only on its own ``cmd`` and ``stop``;
    - a console cK: ``query`` on ``retask/<fleet>/*/cmd`` and ``*/stop`` (one robot's or the fleet's), ``put``
      only on its own heartbeat key ``retask-console/<fleet>/cK``;
    - every member: subscriptions and liveliness interest under ``retask/<fleet>/**`` (so only members ever
      receive a state, a status or a reply: nobody else "listens").

    What it lets *out*: as a robot, its own keys (puts, token, queryables, replies — replies only to
    consoles); as a console, its queries to robots and its heartbeat. So a session refuses, on its own, what a
    peer with another member's certificate sends outside that member's keys, whatever the sender's config.
    """
    base = f"{PREFIX}/{fleet}"
    ops = [f"{base}/*/{CMD}", f"{base}/*/{STOP}"]
    sub_keys = [f"{base}/**", f"{CONSOLE_PREFIX}/{fleet}/**"]
    subs = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
    rules, subjects, policies = [], [], []

    def grant(rid: str, subject_ids: Sequence[str], flow: str, messages: Sequence[str], keys: Sequence[str]) -> None:
        rules.append(_rule(rid, flow, messages, keys))
        policies.append({"rules": [rid], "subjects": list(subject_ids)})

    for r in robots:
        subjects.append({"id": f"robot:{r}", "cert_common_names": [r]})
        own = [f"{base}/{r}/{CMD}", f"{base}/{r}/{STOP}"]
        grant(f"in:robot:{r}:pub", [f"robot:{r}"], "ingress", ["put", "liveliness_token"], [f"{base}/{r}/**"])
        grant(f"in:robot:{r}:serve", [f"robot:{r}"], "ingress", ["declare_queryable", "reply"], own)
    for c in consoles:
        subjects.append({"id": f"console:{c}", "cert_common_names": [c]})
        grant(f"in:console:{c}:ask", [f"console:{c}"], "ingress", ["query"], ops)
        grant(f"in:console:{c}:beat", [f"console:{c}"], "ingress", ["put"], [console_key(fleet, c)])
    members = [f"robot:{r}" for r in robots] + [f"console:{c}" for c in consoles]
    con_ids = [f"console:{c}" for c in consoles]
    grant("in:member:listen", members, "ingress", subs, sub_keys)
    grant("out:member:listen", members, "egress", subs, sub_keys)
    if me in robots:
        own = [f"{base}/{me}/{CMD}", f"{base}/{me}/{STOP}"]
        grant("out:me:pub", members, "egress", ["put", "liveliness_token"], [f"{base}/{me}/**"])
        grant("out:me:serve", con_ids, "egress", ["declare_queryable", "reply"], own)
    else:
        grant("out:me:ask", [f"robot:{r}" for r in robots], "egress", ["query"], ops)
        grant("out:me:beat", [f"robot:{r}" for r in robots], "egress", ["put"], [console_key(fleet, me)])
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


@dataclass(frozen=True)
class Security:
    """TLS with mutual authentication under the fleet's CA, and the access control of ``acl``."""

    fleet: str
    name: str
    ca: str
    cert: str
    key: str
    robots: tuple[str, ...]
    consoles: tuple[str, ...]

    def tls(self) -> dict:
        return {"root_ca_certificate": self.ca, "enable_mtls": True,
                "listen_certificate": self.cert, "listen_private_key": self.key,
                "connect_certificate": self.cert, "connect_private_key": self.key}


def config(listen: Sequence[str] = (), connect: Sequence[str] = (), security: Security | None = None) -> zenoh.Config:
    """A peer session with multicast scouting off, listening and connecting exactly where told.

    With ``security`` (the default everywhere but ``--insecure``): every endpoint must be ``tls/``, the
    links use the fleet's certificates both ways (mTLS), and ``acl`` decides what passes. Without: plain
    links, and nothing a peer says is authenticated.
    """
    for ep in (*listen, *connect):
        if not isinstance(ep, str) or not _ENDPOINT.match(ep):
            example = default_endpoint(0, security is not None)
            raise RetaskError(f"endpoint {ep!r}: expected e.g. {example}", kind="bad_request")
        if security is not None and not ep.startswith("tls/"):
            raise RetaskError(f"endpoint {ep!r}: a fleet with certificates talks only TLS (tls/HOST:PORT); plain "
                              "links need --insecure", kind="bad_request")
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if security is not None:
        c.insert_json5("transport/link/tls", json.dumps(security.tls()))
        c.insert_json5("access_control", json.dumps(acl(security.fleet, security.name, security.robots,
                                                        security.consoles)))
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
    """One robot's answer to a query. ``robot`` is read from the key the answer came on (with certificates,
    the access control lets only robot rN reply on ``retask/<fleet>/rN/...``), never from what the body
    claims; ``replier`` is the replying Zenoh session's id."""

    robot: str
    ok: bool
    body: dict
    replier: str | None = None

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
    claimed = body.get("robot")
    # Why the key, not the body: a peer answering on its own key may claim to be any robot; an error reply
    # carries no key, and is never counted as a confirmation
    robot = robot_of(getattr(sample, "key_expr", None) or "", fleet)
    ok = bool(body.get("ok")) and r.ok is not None and robot is not None and claimed in (None, robot)
    if robot is None:
        robot = claimed if isinstance(claimed, str) else "?"
    rid = getattr(r, "replier_id", None)
    return Reply(robot, ok, body, None if rid is None else str(getattr(rid, "zid", rid)))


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
