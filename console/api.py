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
excess. Every request is decoded by ``console.commands`` (the one declaration of each op: its fields, their
types and ranges, a spec at most ``MAX_SPEC_CHARS`` bytes of UTF-8, the right it needs) before anything
runs, with an error naming the field. The token (``--token``) is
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
import sys
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any

from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed, InvalidOrigin

from console import commands
from console.commands import Right, Via
from console.fanout import TelemetryFanout
from console.guard import HEADER_S, MAX_CONNECTIONS_PER_ADDRESS, MAX_PENDING_PER_ADDRESS, capped_connection
from console.guard import peer as peer_name
from console.ratelimit import TokenBucket
from console.telemetry import page, summarize
from console.wire import error_dict
from core.errors import RetaskError
from sim2d.task.jsonable import jsonable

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
REFUSED_LOG_PER_S = 10.0
"""Log lines per second about refused requests, for the whole server (any number of connections)."""
REFUSED_LOG_BURST = 50.0
REFUSED_LOG_SUMMARY_S = 1.0
"""How soon after the first left-out line the count of left-out lines is logged."""
TELEMETRY_HZ_DEFAULT = commands.Subscribe().rate_hz
TELEMETRY_HZ_RANGE = commands.TELEMETRY_HZ_RANGE
MAX_PUSH_HZ = 100.0
"""Telemetry is pushed on every new snapshot, but never faster than this."""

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
        self._lanes = commands.Lanes(control=self._control_pool, brief=self._pool, slow=self._pool)
        self.connections = 0  # currently open
        self.total_connections = 0
        self._tel_cache: tuple[int, str] | None = None
        self.fanout = TelemetryFanout(self._telemetry_text, lambda: self.console.loop.version, MAX_PUSH_HZ,
                                      busy=self._foreground)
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
                    with self._foreground():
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
            cmd = commands.command(op if isinstance(op, str) else None, commands.API)
            authorised = cmd.right is Right.NONE or self.console.check_token(msg.get("token"))
            if cmd.right is Right.VIEWER:  # RUN-STOP: every viewer's; the log and the timeline name who sent it
                state["who"] = f"API {peer_name(ws)}" + ("" if authorised else " (without the token)")
            elif not authorised:
                self.refused_log.note(
                    logging.WARNING, "api: %s refused (missing or wrong token) from %s", op, peer_name(ws)
                )
                raise ApiError("unauthorized", f'{op} needs the operator token ("token" field)')
            req = commands.decode(op, {k: v for k, v in msg.items() if k not in _ENVELOPE}, commands.API)
            result = await self._dispatch(ws, cmd, req, state)
            return dumps({"id": req_id, "ok": True, "result": result})
        except ApiError as e:
            return dumps({"id": req_id, "ok": False, "error": e.to_dict()})
        except RetaskError as e:
            err = error_dict(e)
            if getattr(e, "field", None):
                err["field"] = e.field  # type: ignore[attr-defined]
            return dumps({"id": req_id, "ok": False, "error": err})
        except Exception as e:  # a bug: report it, keep the connection
            self.refused_log.note(logging.ERROR, "api: internal error", exc_info=True)
            return dumps(
                {
                    "id": req_id,
                    "ok": False,
                    "error": {"kind": "internal", "message": f"{type(e).__name__}: {e}"},
                }
            )

    async def _dispatch(self, ws: Any, cmd: commands.Command, req: Any, state: dict) -> Any:
        """The ops this door answers itself, then the command layer's handler on the lane its ``via`` names."""
        if isinstance(req, commands.Ping):
            return {"pong": True}
        if isinstance(req, commands.State):
            return summarize(commands.execute(self.console, req))
        if isinstance(req, commands.Detail):
            return page(self._json_snapshot(), req.what, req.offset, req.limit)
        if isinstance(req, commands.Subscribe):
            self.fanout.add(ws, req.rate_hz)
            return {"subscribed": True, "rate_hz": req.rate_hz}
        if isinstance(req, commands.Unsubscribe):
            return {"subscribed": False, "was_subscribed": self.fanout.remove(ws)}
        # the op's lane is its declaration's: NOW on this loop (run_stop: no lock, no pool; resume, the replay's
        # speed), CONTROL (pause: at most one control period) on a pool slow work never occupies, the rest on
        # the pool; run_stop names who sent it (every viewer may stop: the log says who did)
        who = state.get("who") if cmd.right is Right.VIEWER else None
        fut = commands.submit(self.console, req, self._lanes,
                              (lambda call: self.console.acting(who or "API", call)) if who else None)
        return fut.result() if fut.done() else await asyncio.wrap_future(fut)

    def _foreground(self) -> AbstractContextManager:
        """A busy section of the task's foreground gate (the background predictor pauses meanwhile)."""
        fg = getattr(getattr(self.console, "session", None), "foreground", None)
        return nullcontext() if fg is None else fg.busy()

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


_AT_ONCE = frozenset(n for n, c in commands.COMMANDS.items() if c.safety and c.via is Via.NOW)
"""The ops a frame is answered for the moment it is read (the declaration's safety ops that wait on nothing:
``run_stop``), ahead of the connection's queued requests."""


def _is_run_stop(raw: Any) -> bool:
    """Is this frame a request for an ``_AT_ONCE`` op (``run_stop``)? (Parsed here only when it mentions one:
    cheap for the rest.)"""
    if isinstance(raw, str):
        if len(raw) > MAX_MESSAGE_BYTES or not any(n in raw for n in _AT_ONCE):
            return False
    elif not isinstance(raw, (bytes, bytearray, memoryview)) or len(raw) > MAX_MESSAGE_BYTES or \
            not any(n.encode() in raw for n in _AT_ONCE):
        return False
    try:
        msg = json.loads(raw)
    except (ValueError, RecursionError):
        return False
    return isinstance(msg, dict) and msg.get("op") in _AT_ONCE


async def _send(ws: Any, reply: str | None) -> None:
    """Send a reply; a client that has gone only misses it (its requests were still carried out)."""
    if reply is None:
        return
    try:
        await ws.send(reply)
    except ConnectionClosed:
        pass


_ENVELOPE = frozenset({"id", "op", "token"})
"""A request's keys that are not the op's fields."""


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def _valid_id(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, int):
        return abs(v) < 2**53
    return isinstance(v, str) and len(v) <= MAX_ID_CHARS

