"""The JSON websocket API (docs/api.md): scripts and tests drive the console through it.

Runs a ``websockets`` server on its own thread and asyncio loop (viser has no hook for extra routes).
Every request is validated before it reaches the Session; every failure is an error reply and the
connection and the task carry on. Blocking operations (a modification's Spot work, ``step`` n) run on a
small worker pool so that telemetry keeps streaming meanwhile. A connection's requests are carried out one
at a time, in order — except ``run_stop``, which is answered the moment its frame is read, ahead of that
connection's queued requests, on this thread (it takes no lock and no pool; see ``ConsoleApp.op_run_stop``).
It is not rate-limited.

Limits: a frame above ``MAX_MESSAGE_BYTES`` gets a ``too_large`` error reply; one above
``MAX_FRAME_BYTES`` is refused by the websocket layer itself (close code 1009, that client only).
A client sending faster than ``RATE_PER_S`` (burst ``RATE_BURST``) gets ``rate_limited`` replies for the
excess. Every field is checked against ``FIELD_RULES`` (type, finite, range; a spec at most
``MAX_SPEC_BYTES``) before anything runs, with an error naming the field. The token (``--token``) is
compared in constant time and never logged or echoed. Refused requests are logged through one token
bucket for the whole server (``REFUSED_LOG_PER_S``, burst ``REFUSED_LOG_BURST``): a flood from any number
of connections costs the log a few lines a second plus a count of what was left out.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed, InvalidOrigin

from console.fanout import TelemetryFanout
from console.guard import HEADER_S, MAX_CONNECTIONS_PER_ADDRESS, MAX_PENDING_PER_ADDRESS, capped_connection
from console.guard import peer as peer_name
from console.loop import MAX_STEP_N
from console.ratelimit import TokenBucket
from console.telemetry import DETAIL_WHAT, PAGE_LIMIT, page, summarize
from console.wire import COORD_LIMIT, SPEED_PERCENT_MAX, SPEED_PERCENT_MIN, error_dict
from core.errors import RetaskError
from core.parse import MAX_BYTES as MAX_SPEC_BYTES
from sim2d.jsonable import jsonable

log = logging.getLogger("retask.console.api")

MAX_MESSAGE_BYTES = 1 << 20
"""1 MiB: larger requests get an error reply (``too_large``)."""
MAX_FRAME_BYTES = 4 << 20
"""4 MiB: larger frames close that client's connection (1009) before they are buffered."""
MAX_PENDING = 16
"""Requests one connection may have waiting behind the one being carried out (then reading pauses)."""
RATE_PER_S = 1000.0
"""Requests per second per connection. A client that waits for each reply is throttled by the console
itself (a tight ``step``/``state`` loop runs at several hundred a second); this stops pipelined floods."""
RATE_BURST = 2000.0
RATE_MESSAGE = f"too many requests: at most {RATE_PER_S:g} per second (burst {RATE_BURST:g})"
MAX_ID_CHARS = 128
MAX_REASON_CHARS = 500
MAX_PATH_CHARS = 4096
"""A log path (open_replay): longer is no path a console would have written."""
REFUSED_LOG_PER_S = 10.0
"""Log lines per second about refused requests, for the whole server (any number of connections)."""
REFUSED_LOG_BURST = 50.0
REFUSED_LOG_SUMMARY_S = 1.0
"""How soon after the first left-out line the count of left-out lines is logged."""
TELEMETRY_HZ_DEFAULT = 20.0
TELEMETRY_HZ_RANGE = (1.0, 60.0)
MAX_PUSH_HZ = 100.0
"""Telemetry is pushed on every new snapshot, but never faster than this."""

READ_OPS = frozenset({"state", "detail", "subscribe", "unsubscribe", "ping"})
MUTATING_OPS = frozenset({"event", "modify", "move", "pause", "resume", "step", "reset", "run_stop", "speed",
                          "seek", "replay_speed", "revert", "open_replay"})
ALL_OPS = READ_OPS | MUTATING_OPS
SAFE_OPS = frozenset({"run_stop"})
"""Mutating ops every client of an allowed origin may send without the token: stopping is the safe
direction (the release, ``resume``, needs the token). The log and the timeline name who sent it."""
# allowed keys per op (besides id, op, token)
OP_FIELDS: dict[str, frozenset[str]] = {
    "state": frozenset(),
    "detail": frozenset({"what", "offset", "limit"}),
    "ping": frozenset(),
    "subscribe": frozenset({"rate_hz"}),
    "unsubscribe": frozenset(),
    "event": frozenset({"name", "value"}),
    "modify": frozenset({"spec", "dry_run", "give_way"}),
    "move": frozenset({"entity", "x", "y"}),
    "pause": frozenset(),
    "resume": frozenset(),
    "step": frozenset({"n"}),
    "reset": frozenset(),
    "run_stop": frozenset({"reason"}),
    "speed": frozenset({"percent"}),
    "seek": frozenset({"t", "run"}),
    "replay_speed": frozenset({"speed"}),
    "revert": frozenset({"index", "dry_run"}),
    "open_replay": frozenset({"path"}),
}
REQUIRED_FIELDS: dict[str, tuple[str, ...]] = {
    "detail": ("what",),
    "event": ("name",),
    "modify": ("spec",),
    "move": ("entity", "x", "y"),
    "speed": ("percent",),
    "seek": ("t",),
    "replay_speed": ("speed",),
    "revert": ("index",),
    "open_replay": ("path",),
}


def _describe(v: Any) -> str:
    """A short description of a bad value (never the whole of a 400-digit number or a long string)."""
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, int):
        text = str(v)  # JSON integers have at most 4300 digits (Python's conversion limit)
        return text if len(text) <= 21 else f"an integer of {len(text.lstrip('-'))} digits"
    if isinstance(v, float):
        return repr(v)
    return f"a {'string' if isinstance(v, str) else type(v).__name__}"


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(lo: float, hi: float, *, closed: bool = True) -> Any:
    """A finite number in [lo, hi] (or (lo, hi)). Compared before any float() of it: a huge JSON integer
    is simply out of range, not an OverflowError."""
    def check(v: Any) -> str | None:
        if not _is_num(v):
            return f"must be a number, got {_describe(v)}"
        if isinstance(v, float) and not math.isfinite(v):
            return f"must be finite, got {_describe(v)}"
        ok = lo <= v <= hi if closed else lo < v < hi
        return None if ok else f"must be between {lo:g} and {hi:g}, got {_describe(v)}"
    return check


def _integer(lo: int, hi: int) -> Any:
    def check(v: Any) -> str | None:
        if not isinstance(v, int) or isinstance(v, bool):
            return f"must be an integer, got {_describe(v)}"
        return None if lo <= v <= hi else f"must be between {lo} and {hi}, got {_describe(v)}"
    return check


def _text(max_chars: int, *, nullable: bool = False) -> Any:
    def check(v: Any) -> str | None:
        if v is None and nullable:
            return None
        if not isinstance(v, str):
            return f"must be a string{' or null' if nullable else ''}, got {_describe(v)}"
        return None if len(v) <= max_chars else f"is too long ({len(v)} characters, at most {max_chars})"
    return check


def _spec(v: Any) -> str | None:
    if not isinstance(v, str):
        return f"must be a string, got {_describe(v)}"
    if len(v) > MAX_SPEC_BYTES or len(v.encode("utf-8", "surrogatepass")) > MAX_SPEC_BYTES:
        raise ApiError(
            "too_large",
            f"spec: {len(v.encode('utf-8', 'surrogatepass'))} bytes of UTF-8, at most {MAX_SPEC_BYTES} "
            f"({MAX_SPEC_BYTES // 1024} KiB)",
            field="spec",
        )
    return None


def _flag(*, nullable: bool) -> Any:
    def check(v: Any) -> str | None:
        if isinstance(v, bool) or (v is None and nullable):
            return None
        return f"must be true{', false or null' if nullable else ' or false'}, got {_describe(v)}"
    return check


MAX_GIVE_WAY = 16


def _names(v: Any) -> str | None:
    """give_way: a list of proposition names or texts (the invariants the operator lets give way)."""
    if not isinstance(v, list) or len(v) > MAX_GIVE_WAY:
        return f"must be a list of at most {MAX_GIVE_WAY} proposition names or texts, got {_describe(v)}"
    for item in v:
        if not isinstance(item, str) or not item or len(item) > MAX_SPEC_BYTES:
            return f"entries must be non-empty proposition names or texts, got {_describe(item)}"
    return None


def _choice(options: tuple[str, ...]) -> Any:
    def check(v: Any) -> str | None:
        return None if isinstance(v, str) and v in options else f"must be one of: {', '.join(options)}"
    return check


FIELD_RULES: dict[str, dict[str, Any]] = {
    "subscribe": {"rate_hz": _number(*TELEMETRY_HZ_RANGE)},
    "detail": {"what": _choice(DETAIL_WHAT), "offset": _integer(0, 2**53 - 1), "limit": _integer(1, PAGE_LIMIT)},
    "event": {"name": _text(MAX_ID_CHARS), "value": _flag(nullable=True)},
    "modify": {"spec": _spec, "dry_run": _flag(nullable=False), "give_way": _names},
    "move": {"entity": _text(MAX_ID_CHARS), "x": _number(-COORD_LIMIT, COORD_LIMIT, closed=False),
             "y": _number(-COORD_LIMIT, COORD_LIMIT, closed=False)},
    "step": {"n": _integer(1, MAX_STEP_N)},
    "run_stop": {"reason": _text(MAX_REASON_CHARS, nullable=True)},
    "speed": {"percent": _number(SPEED_PERCENT_MIN, SPEED_PERCENT_MAX)},
    "revert": {"index": _integer(1, 2**53 - 1), "dry_run": _flag(nullable=False)},
    "open_replay": {"path": _text(MAX_PATH_CHARS)},
}
"""Per op, per field: a check returning None or what is wrong (the op's handlers check again)."""


def validate_fields(op: str, msg: dict) -> None:
    """Raise ``bad_request`` (``too_large`` for a spec) naming the first bad field of a request."""
    for field, check in FIELD_RULES.get(op, {}).items():
        if field in msg:
            problem = check(msg[field])
            if problem is not None:
                raise ApiError("bad_request", f"{op}.{field} {problem}", field=field)


class ApiError(Exception):
    def __init__(self, kind: str, message: str, **extra: Any):
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.extra = extra

    def to_dict(self) -> dict:
        return {"kind": self.kind, "message": self.message, **self.extra}


def dumps(obj: Any) -> str:
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


class _RefusedLog:
    """One token bucket for every "refused" log line of the server; what it leaves out is counted and
    reported in one summary line (at the next line let through, or REFUSED_LOG_SUMMARY_S later).
    Used from the API's event loop thread only."""

    def __init__(self, rate: float = REFUSED_LOG_PER_S, burst: float = REFUSED_LOG_BURST,
                 clock: Callable[[], float] = time.monotonic):
        self.bucket = TokenBucket(rate, burst, clock)
        self.clock = clock
        self.suppressed = 0
        self.logged = 0
        self._since = 0.0
        self._timer: asyncio.TimerHandle | None = None

    def note(self, level: int, fmt: str, *args: Any, exc_info: bool = False) -> None:
        if self.bucket.take():
            self.flush()
            log.log(level, fmt, *args, exc_info=exc_info)
            self.logged += 1
            return
        if self.suppressed == 0:
            self._since = self.clock()
            try:
                self._timer = asyncio.get_running_loop().call_later(REFUSED_LOG_SUMMARY_S, self.flush)
            except RuntimeError:  # no loop (a direct call): the next line let through reports the count
                self._timer = None
        self.suppressed += 1

    def flush(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self.suppressed:
            log.warning(
                "api: %d more refused request(s) in the last %.1f s not logged (at most %g lines/s, burst %g)",
                self.suppressed, self.clock() - self._since, self.bucket.rate, self.bucket.burst,
            )
            self.suppressed = 0


class ApiServer:
    """The websocket endpoint around a ConsoleApp (``op_*`` methods, ``check_token``, ``loop``)."""

    def __init__(
        self, console: Any, host: str = "127.0.0.1", port: int = 8081, *, workers: int = 4, origins: Any = None,
        clock: Callable[[], float] = time.monotonic,
        max_per_address: int = MAX_CONNECTIONS_PER_ADDRESS, header_s: float = HEADER_S,
        max_pending_per_address: int = MAX_PENDING_PER_ADDRESS,
    ):
        self.console = console
        self.clock = clock  # the rate limits' clock (tests pass a fake one: no race against the machine)
        self.origins = origins  # None: any Origin (tests of the bare server); the console passes its policy
        # console.guard: each address's open connections are capped and its headers timed (issue 19 §4)
        self._connection = capped_connection(max_per_address, header_s, max_pending_per_address)
        self.header_s = float(header_s)
        self.host = host
        self.port = port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stopped: asyncio.Event | None = None
        self._startup_error: BaseException | None = None
        self._pool = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="retask-api")
        # pause only: a pool that slow modifications or a step batch never occupy
        self._control_pool = concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="retask-api-control")
        self.connections = 0  # currently open
        self.total_connections = 0
        self._tel_cache: tuple[int, str] | None = None
        self.fanout = TelemetryFanout(self._telemetry_text, lambda: self.console.loop.version, MAX_PUSH_HZ)
        self.refused_log = _RefusedLog(clock=clock)
        self._json_cache: tuple[int, dict] | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self, timeout: float = 10.0) -> None:
        self._thread = threading.Thread(target=self._thread_main, name="retask-api", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("API server did not start in time")
        if self._startup_error is not None:
            raise self._startup_error

    def stop(self, timeout: float = 5.0) -> None:
        if self._loop is not None and self._stopped is not None:
            try:
                self._loop.call_soon_threadsafe(self._stopped.set)
            except RuntimeError:
                pass
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._control_pool.shutdown(wait=False, cancel_futures=True)

    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as e:  # bind failure: report to start()
            self._startup_error = e
            self._ready.set()
        finally:
            loop.close()

    async def _serve(self) -> None:
        self._stopped = asyncio.Event()
        fanout = asyncio.ensure_future(self.fanout.run())
        self.console.loop.add_listener(self._on_snapshot)
        async with serve(
            self._handler,
            self.host,
            self.port,
            max_size=MAX_FRAME_BYTES,
            max_queue=32,
            origins=self.origins,  # a foreign web page's upgrade is refused (403) before any op
            create_connection=self._connection,
            open_timeout=self.header_s,
            compression=None,
            ping_interval=20,
            ping_timeout=20,
            logger=_NoFrameLogger(logging.getLogger("retask.console.api.ws"), {}),
        ) as server:
            self.server = server
            self._ready.set()
            try:
                await self._stopped.wait()
            finally:
                self.console.loop.remove_listener(self._on_snapshot)
                fanout.cancel()
                server.close()
                await server.wait_closed()

    # ------------------------------------------------------------------ one connection

    async def _handler(self, ws: Any) -> None:
        self.connections += 1
        self.total_connections += 1
        peer = peer_name(ws)
        log.debug("api client connected: %s", peer)
        state: dict = {}
        bucket = TokenBucket(RATE_PER_S, RATE_BURST, self.clock)
        queue: asyncio.Queue = asyncio.Queue(MAX_PENDING)
        worker = asyncio.ensure_future(self._serve_queue(ws, queue, state, bucket))
        try:
            async for raw in ws:
                if _is_run_stop(raw):  # the safety path: answered now, ahead of this client's queued requests
                    await _send(ws, await self._handle_raw(ws, raw, state, None))
                elif len(raw) > MAX_MESSAGE_BYTES:  # refused without keeping the frame while it waits its turn
                    await queue.put(_Ready(await self._handle_raw(ws, raw, state, bucket)))
                else:
                    await queue.put(raw)
        except ConnectionClosed:
            pass
        finally:
            try:
                await queue.put(None)  # what the client sent before it left is still carried out, in order
                await worker
            except asyncio.CancelledError:
                worker.cancel()
                raise
            self.fanout.remove(ws)
            self.connections -= 1
            log.debug("api client left: %s", peer)

    async def _serve_queue(self, ws: Any, queue: asyncio.Queue, state: dict, bucket: TokenBucket) -> None:
        """One connection's requests, one at a time and in order (replies in request order)."""
        while True:
            raw = await queue.get()
            if raw is None:
                return
            if isinstance(raw, _Ready):
                await _send(ws, raw.reply)
            else:
                await _send(ws, await self._handle_raw(ws, raw, state, bucket))

    async def _handle_raw(self, ws: Any, raw: Any, state: dict, bucket: TokenBucket | None = None) -> str | None:
        req_id: Any = None
        try:
            if isinstance(raw, (bytes, bytearray, memoryview)):
                if len(raw) > MAX_MESSAGE_BYTES:
                    raise ApiError("too_large", f"message of {len(raw)} bytes exceeds {MAX_MESSAGE_BYTES} bytes")
                try:
                    raw = bytes(raw).decode("utf-8")
                except UnicodeDecodeError:
                    raise ApiError("bad_json", "binary frame is not UTF-8 JSON") from None
            if len(raw) > MAX_MESSAGE_BYTES:  # characters >= bytes/4; check the encoded size only when close
                size = len(raw.encode("utf-8", "surrogatepass"))
                if size > MAX_MESSAGE_BYTES:
                    raise ApiError("too_large", f"message of {size} bytes exceeds {MAX_MESSAGE_BYTES} bytes")
            try:
                msg = json.loads(raw, parse_constant=_reject_constant)
            except ValueError as e:
                line = getattr(e, "lineno", None)
                col = getattr(e, "colno", None)
                extra = {"line": line, "column": col} if line is not None else {}
                raise ApiError("bad_json", f"malformed JSON: {getattr(e, 'msg', str(e))}", **extra) from None
            except RecursionError:
                raise ApiError("bad_json", "JSON nested too deeply") from None
            if not isinstance(msg, dict):
                raise ApiError("bad_request", 'a request must be a JSON object {"id", "op", ...}')
            req_id = msg.get("id")
            if "id" not in msg:
                raise ApiError("bad_request", 'missing "id" (a string or an integer you choose)')
            if not _valid_id(req_id):
                bad = req_id
                req_id = None
                raise ApiError(
                    "bad_request",
                    f'"id" must be a string (<= {MAX_ID_CHARS} chars) or an integer, got {type(bad).__name__}',
                )
            if bucket is not None and not bucket.take():
                raise ApiError("rate_limited", RATE_MESSAGE)
            op = msg.get("op")
            if not isinstance(op, str):
                raise ApiError("bad_request", 'missing or non-string "op"')
            if op not in ALL_OPS:
                raise ApiError("unknown_op", f"unknown op {op[:40]!r}; known: {', '.join(sorted(ALL_OPS))}")
            extra_keys = set(msg) - {"id", "op", "token"} - OP_FIELDS[op]
            if extra_keys:
                raise ApiError("bad_request", f"unexpected field(s) for {op}: {', '.join(sorted(extra_keys)[:5])}")
            for f in REQUIRED_FIELDS.get(op, ()):
                if f not in msg:
                    raise ApiError("bad_request", f'{op} needs "{f}"')
            authorised = op not in MUTATING_OPS or self.console.check_token(msg.get("token"))
            if op in SAFE_OPS:
                state["who"] = f"API {peer_name(ws)}" + ("" if authorised else " (without the token)")
            elif not authorised:
                self.refused_log.note(
                    logging.WARNING, "api: %s refused (missing or wrong token) from %s", op, peer_name(ws)
                )
                raise ApiError("unauthorized", f'{op} needs the operator token ("token" field)')
            validate_fields(op, msg)
            result = await self._dispatch(ws, op, msg, state)
            return dumps({"id": req_id, "ok": True, "result": result})
        except ApiError as e:
            return dumps({"id": req_id, "ok": False, "error": e.to_dict()})
        except RetaskError as e:
            return dumps({"id": req_id, "ok": False, "error": error_dict(e)})
        except Exception as e:  # a bug: report it, keep the connection
            self.refused_log.note(logging.ERROR, "api: internal error", exc_info=True)
            return dumps(
                {
                    "id": req_id,
                    "ok": False,
                    "error": {"kind": "internal", "message": f"{type(e).__name__}: {e}"},
                }
            )

    async def _dispatch(self, ws: Any, op: str, msg: dict, state: dict) -> Any:
        c = self.console
        if op == "ping":
            return {"pong": True}
        if op == "state":
            return summarize(c.op_state())
        if op == "detail":
            return self._detail(msg)
        if op == "subscribe":
            rate = msg.get("rate_hz", TELEMETRY_HZ_DEFAULT)  # checked by validate_fields
            self.fanout.add(ws, float(rate))
            return {"subscribed": True, "rate_hz": float(rate)}
        if op == "unsubscribe":
            return {"subscribed": False, "was_subscribed": self.fanout.remove(ws)}
        loop = asyncio.get_running_loop()
        if op == "event":
            return await loop.run_in_executor(self._pool, c.op_event, msg["name"], msg.get("value"))
        if op == "modify":
            return await loop.run_in_executor(self._pool, c.op_modify, msg["spec"], msg.get("dry_run", False),
                                              msg.get("give_way", ()))
        if op == "revert":
            return await loop.run_in_executor(self._pool, c.op_revert, msg["index"], msg.get("dry_run", False))
        if op == "open_replay":  # starts a replay console (seconds): off this connection's loop
            return await loop.run_in_executor(self._pool, c.op_open_replay, msg["path"])
        if op == "speed":
            return await loop.run_in_executor(self._pool, c.op_speed, msg["percent"])
        if op == "move":
            return await loop.run_in_executor(self._pool, c.op_move, msg["entity"], msg["x"], msg["y"])
        if op == "step":
            return await loop.run_in_executor(self._pool, c.op_step, msg.get("n", 1))
        if op == "pause":  # waits at most one control period for the step in progress: not on this loop
            return await loop.run_in_executor(self._control_pool, c.op_pause)
        if op == "resume":
            return c.op_resume()
        if op == "reset":
            return await loop.run_in_executor(self._pool, c.op_reset)
        if op == "seek":  # replay only (console.replay): no Session; another run reads the log's index again
            if msg.get("run") is not None:
                return await loop.run_in_executor(self._pool, c.op_seek, msg["t"], msg["run"])
            return c.op_seek(msg["t"])
        if op == "replay_speed":
            return c.op_replay_speed(msg["speed"])
        if op == "run_stop":  # never waits: no lock, no pool (see ConsoleApp.op_run_stop)
            return c.acting(state.get("who") or "API", lambda: c.op_run_stop(msg.get("reason")))
        raise ApiError("unknown_op", op)  # unreachable: ALL_OPS checked

    def _json_snapshot(self) -> dict:
        """The latest snapshot as JSON values, converted once per loop version (telemetry and detail share it)."""
        version = self.console.loop.version
        cached = self._json_cache
        if cached is None or cached[0] != version:
            cached = (version, jsonable(self.console.loop.snapshot()))
            self._json_cache = cached
        return cached[1]

    def _telemetry_text(self, seq: int) -> str:
        """Encode the latest snapshot's summary once per loop version, shared by all subscribers."""
        version = self.console.loop.version
        cached = self._tel_cache
        if cached is None or cached[0] != version:
            # "type" and "seq" come first so the placeholder replaced below is always this one
            body = {"type": "telemetry", "seq": -1, **summarize(self._json_snapshot())}
            text = dumps(body)
            cached = (version, text)
            self._tel_cache = cached
        return cached[1].replace('"seq":-1', f'"seq":{seq}', 1)

    def _detail(self, msg: dict) -> dict:
        """One page of a list the telemetry summary cut (docs/api.md, "detail")."""
        return page(self._json_snapshot(), msg["what"], msg.get("offset", 0), msg.get("limit", 100))  # validated

    def _on_snapshot(self) -> None:
        """Loop listener (any thread): wake the subscribers."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(self._wake)
        except RuntimeError:
            pass

    def _wake(self) -> None:
        self.fanout.notify()


@dataclasses.dataclass(frozen=True)
class _Ready:
    """A reply already made (an oversized frame's error), queued so that replies keep request order."""

    reply: str | None


class _NoFrameLogger(logging.LoggerAdapter):
    """websockets logs every frame at DEBUG — frames carry the token, so DEBUG is off for this logger."""

    def isEnabledFor(self, level: int) -> bool:  # noqa: N802 (logging API)
        return level > logging.DEBUG and self.logger.isEnabledFor(level)

    def debug(self, *args: Any, **kwargs: Any) -> None:
        return None

    def log(self, level: int, msg: Any, *args: Any, **kwargs: Any) -> None:
        """A refused ``Origin`` is one warning line, not a traceback per attempt."""
        exc = sys.exc_info()[1] if kwargs.get("exc_info") else None
        if isinstance(exc, InvalidOrigin):
            self.logger.warning("api: refused a websocket from origin %r (--allow-origin URL accepts one)", exc.origin)
            return
        super().log(level, msg, *args, **kwargs)


def _is_run_stop(raw: Any) -> bool:
    """Is this frame a ``run_stop`` request? (Parsed here only when it mentions run_stop: cheap for the rest.)"""
    if isinstance(raw, str):
        if "run_stop" not in raw or len(raw) > MAX_MESSAGE_BYTES:
            return False
    elif not isinstance(raw, (bytes, bytearray, memoryview)) or b"run_stop" not in raw or len(raw) > MAX_MESSAGE_BYTES:
        return False
    try:
        msg = json.loads(raw)
    except (ValueError, RecursionError):
        return False
    return isinstance(msg, dict) and msg.get("op") == "run_stop"


async def _send(ws: Any, reply: str | None) -> None:
    """Send a reply; a client that has gone only misses it (its requests were still carried out)."""
    if reply is None:
        return
    try:
        await ws.send(reply)
    except ConnectionClosed:
        pass


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def _valid_id(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, int):
        return abs(v) < 2**53
    return isinstance(v, str) and len(v) <= MAX_ID_CHARS

