"""Who may talk to the console's two websockets, and what one client may cost.

Both ports refuse a websocket upgrade whose ``Origin`` is not the console's own page (or an origin the
operator allowed with ``--allow-origin``), before the upgrade: a web page the operator happens to visit
cannot open either socket. A request without ``Origin`` (a script, not a browser) is let through; the
token, when set, is what gates it.

viser has no option for any of this, so the console reaches it through **one** documented ``websockets``
hook: while :func:`guarded_viser` constructs the ``ViserServer``, the ``websockets.asyncio.server.serve``
that viser calls gets four extra arguments — ``origins=`` (the live :class:`OriginPolicy`),
``max_size=`` (inbound frames: 4 MiB; viser asks for 50 MiB, a spec is at most 64 KiB), ``open_timeout=`` and
``create_connection=`` (:class:`GuardedConnection`, a ``ServerConnection`` subclass, the customisation
point websockets documents). The connection subclass

- drops every inbound viser message except the few the stock page sends to use *this* console (camera,
  a GUI value, a transform-control drag, a click on a scene node): viser's share-tunnel request, file
  uploads, forms, commands and any prop other than ``value`` on a GUI element (``visible``, ``disabled``,
  ``label`` of a shared button) never reach viser's handlers;
- hands a client to viser only once it has sent its first frame (the stock page sends its camera at
  once): a socket that connects and goes quiet never gets the scene replay built for it (the one big cost
  of a client: the Stretch URDF's meshes are ~9 MB) and is closed after ``hello_s``;
- bounds what a client that stops reading can hold: while a send waits, the unsent bytes must go down
  every ``stall_s``; when they do not, that client's connection is aborted and viser's own teardown frees
  its buffers (a slow reader that keeps reading is never dropped).

Until it is dropped, a stalled client holds viser's serialized copies of the one window it is stuck on
(msgpack, zstd, the joined frame, the transport's unsent rest: ~3.5x the window). viser batches up to 128
messages per window whatever their size, so the scene replay came as 2.3 and 7.1 MB windows; the
broadcast buffer's windows are therefore cut at ``WINDOW_BYTES`` of payload (a second, checked hook:
:func:`_bound_windows`), and the URDF's meshes are light copies (console.meshes), so no single message is
near that size. A stalled client then holds < 1 MB (bench/stalled.py, tests/test_access.py).

Both hooks, and every other viser private the console reads, live in console.viser_adapter, which
checks them before the server is built: a viser that lacks one, or stops calling ``serve`` that way,
makes :func:`guarded_viser` raise instead of starting an unguarded server (fail closed); the tests
exercise each guarantee on the real server.
"""

from __future__ import annotations

import asyncio
import collections.abc
import contextlib
import ctypes
import logging
import threading
import time
import tracemalloc
from collections.abc import AsyncIterator, Callable, Sequence
from typing import Any
from urllib.parse import urlsplit

import msgspec
import numpy as np
import viser
import websockets.asyncio.server as ws_server
from websockets.exceptions import ConnectionClosed
from websockets.protocol import State

from console import viser_adapter

log = logging.getLogger("retask.console.guard")

VISER_MAX_FRAME_BYTES = 4 << 20
"""Largest inbound viser frame (4 MiB); larger ones close that client (1009). A spec is at most 64 KiB."""
STALL_S = 10.0
"""A viser client whose unsent bytes have not gone down for this long (checked every STALL_S while a send
waits; so 10-20 s after it stopped reading) is disconnected."""
WINDOW_BYTES = 256 << 10
"""Most payload bytes (bytes fields and arrays of its messages) in one window viser sends to a client;
a single larger message still goes whole, alone."""
TRIM_AFTER_S = 2.0
"""After a stalled client is dropped, wait this long (viser's teardown) before giving memory back."""
HELLO_S = 30.0
"""A viser client that has sent nothing this long after its upgrade is disconnected. viser's page sends its
camera within a second of connecting; until a client has spoken, viser is not told about it at all, so a
socket that connects and then neither reads nor writes costs only its connection object."""
HEADER_S = 10.0
"""A connection whose HTTP upgrade request (the headers) has not arrived this long after it was accepted is
closed (both ports). Why: slowloris sockets were held 30 s each."""
MAX_CONNECTIONS_PER_ADDRESS = 256
"""Connections one remote address may hold open on one port (a browser tab holds one websocket and, briefly,
its page requests; bench/runstop.py's subscriber load holds 200 API connections from loopback)."""
MAX_PENDING_PER_ADDRESS = 32
"""Of those, how many may be still in their opening handshake (headers not yet in, or, on viser's port, the
hello not yet sent): what a slowloris flood holds, each for at most HEADER_S."""
INBOUND_ALLOWED = frozenset(
    {
        "ViewerCameraMessage",
        "GuiUpdateMessage",
        "TransformControlsUpdateMessage",
        "TransformControlsDragStartMessage",
        "TransformControlsDragEndMessage",
        "SceneNodeClickMessage",  # a ring or an entity clicked: selects its obligation row (display only)
    }
)
"""The viser client->server messages the console uses; every other kind is dropped unread."""


# ---------------------------------------------------------------------------------------------- origins


def normalise_origin(url: str) -> str:
    """``scheme://host[:port]`` as a browser sends it in ``Origin`` (lower case, no path, no default port).

    Raises ValueError for anything that is not an http(s) origin.
    """
    u = urlsplit(str(url).strip())
    if u.scheme not in ("http", "https") or not u.hostname:
        raise ValueError(f"not an http(s) origin: {url!r} (expected e.g. http://192.168.1.5:8080)")
    if u.path not in ("", "/") or u.query or u.fragment or u.username or u.password:
        raise ValueError(f"an origin is scheme://host[:port] only, got {url!r}")
    host = u.hostname.lower()
    host = f"[{host}]" if ":" in host else host
    port = u.port
    default = {"http": 80, "https": 443}[u.scheme]
    return f"{u.scheme}://{host}" + ("" if port in (None, default) else f":{port}")


def own_origins(host: str, port: int) -> tuple[str, ...]:
    """The origins of the console's own page: loopback names and the bound host, on the page port."""
    names = ["127.0.0.1", "localhost", "[::1]"]
    if host not in ("", "0.0.0.0", "::"):
        names.append(f"[{host}]" if ":" in host and not host.startswith("[") else host)
    out: list[str] = []
    for n in names:
        o = normalise_origin(f"http://{n}:{port}")
        if o not in out:
            out.append(o)
    return tuple(out)


class OriginPolicy(collections.abc.Sequence):
    """The ``origins`` websockets checks at every upgrade: own page origins, extra ones, and ``None``
    (no ``Origin`` header: not a browser). Live: ``set_own`` after the page port is known."""

    def __init__(self, extra: collections.abc.Iterable[str] = ()):
        self._extra = tuple(normalise_origin(o) for o in extra)
        self._own: tuple[str, ...] = ()
        self._items: tuple[str | None, ...] = (None, *self._extra)

    def set_own(self, origins: collections.abc.Iterable[str]) -> None:
        self._own = tuple(origins)
        self._items = (None, *self._own, *self._extra)

    def allows(self, origin: str | None) -> bool:
        return origin in self._items

    @property
    def browser_origins(self) -> tuple[str, ...]:
        return tuple(o for o in self._items if o is not None)

    def __getitem__(self, i: Any) -> Any:
        return self._items[i]

    def __len__(self) -> int:
        return len(self._items)


# ---------------------------------------------------------------------------------------------- connections


class AddressCap:
    """How many connections each remote address holds open on one port now, and how many of them have not
    finished their opening handshake; past ``limit`` open or ``pending_limit`` unfinished, a new one is
    closed as it is accepted. Why: 300 slowloris sockets from one address shared the process's descriptor
    limit with everyone else; with these caps (and the header timeout) another address always gets a
    socket, so an operator's RUN-STOP does. Used from one event loop (one per port); locked anyway."""

    def __init__(self, limit: int, pending_limit: int | None = None):
        for what, v in (("connections", limit), ("unfinished connections", pending_limit)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ValueError(f"{what} per address must be a positive integer, got {v!r}")
        self.limit = limit
        self.pending_limit = limit if pending_limit is None else min(pending_limit, limit)
        self.open: dict[str, int] = {}
        self.pending: dict[str, int] = {}
        self.refused = 0
        self._lock = threading.Lock()

    def admit(self, peername: Any) -> str | None:
        """The address key if this connection may stay (counted, and pending, until :meth:`release`), else None."""
        key = str(peername[0]) if isinstance(peername, tuple) and peername else "?"
        with self._lock:
            n, w = self.open.get(key, 0), self.pending.get(key, 0)
            if n >= self.limit or w >= self.pending_limit:
                self.refused += 1
                return None
            self.open[key], self.pending[key] = n + 1, w + 1
        return key

    def opened(self, key: str) -> None:
        """The connection's opening handshake is over (accepted or not): it is no longer pending."""
        with self._lock:
            _dec(self.pending, key)

    def release(self, key: str, pending: bool) -> None:
        with self._lock:
            _dec(self.open, key)
            if pending:
                _dec(self.pending, key)


def _dec(counts: dict[str, int], key: str) -> None:
    n = counts.get(key, 0) - 1
    if n > 0:
        counts[key] = n
    else:
        counts.pop(key, None)


class CappedConnection(ws_server.ServerConnection):
    """A websocket connection counted against its address's :class:`AddressCap` from the moment it is
    accepted, and closed if its HTTP upgrade request has not arrived within ``header_s`` (websockets'
    ``open_timeout`` covers the whole opening handshake; on viser's port that includes the hello). Both
    ports use it (the JSON API through :func:`capped_connection`, viser through GuardedConnection)."""

    cap: AddressCap = AddressCap(MAX_CONNECTIONS_PER_ADDRESS, MAX_PENDING_PER_ADDRESS)
    header_s: float = HEADER_S

    def connection_made(self, transport: Any) -> None:
        self._cap_key: str | None = None
        self._pending = False
        self._cut: str | None = None
        super().connection_made(transport)
        self._cap_key = self.cap.admit(transport.get_extra_info("peername"))
        if self._cap_key is None:
            self._cut = "over the per-address connection limit"
            self._log_cut(logging.WARNING)
            transport.abort()
        else:
            self._pending = True

    def connection_lost(self, exc: Exception | None) -> None:
        key, self._cap_key = getattr(self, "_cap_key", None), None
        if key is not None:
            self.cap.release(key, self._pending)
            self._pending = False
        super().connection_lost(exc)

    async def handshake(self, *args: Any, **kwargs: Any) -> None:
        if self._cut is not None:
            return  # not OPEN: websockets closes it without a handler (and without an error in the log)
        timer = self.loop.call_later(self.header_s, self._header_late)
        try:
            await super().handshake(*args, **kwargs)
        except Exception:
            if self._cut is None:
                raise
        finally:
            timer.cancel()
            if not self._hello_first:
                self._opened()

    _hello_first = False
    """viser's connection counts as pending until its hello too (GuardedConnection calls _opened)."""

    def _opened(self) -> None:
        if self._pending and self._cap_key is not None:
            self._pending = False
            self.cap.opened(self._cap_key)

    def _header_late(self) -> None:
        if self.request is None and not self.transport.is_closing():
            self._cut = f"no upgrade request within {self.header_s:g} s"
            self._log_cut(logging.INFO)
            self.transport.abort()

    def _log_cut(self, level: int) -> None:
        now = time.monotonic()
        if now - _last_cut_log[0] > 5.0:  # a flood is one line every few seconds, not one per socket
            _last_cut_log[0] = now
            log.log(level, "connection from %s closed: %s (%d refused over the cap so far)",
                    peer(self), self._cut, self.cap.refused)


_last_cut_log = [0.0]


def capped_connection(limit: int = MAX_CONNECTIONS_PER_ADDRESS, header_s: float = HEADER_S,
                      pending_limit: int = MAX_PENDING_PER_ADDRESS) -> type:
    """A ``create_connection`` class for ``websockets.serve`` with its own :class:`AddressCap` (one per port)."""
    return type("CappedApiConnection", (CappedConnection,),
                {"cap": AddressCap(limit, pending_limit), "header_s": float(header_s)})


class GuardedConnection(CappedConnection):
    """viser's per-client websocket with an inbound allowlist and a bounded, timed outbound path."""

    stall_s: float = STALL_S
    hello_s: float = HELLO_S
    _hello_first = True
    windows_bounded: bool = False  # set once guarded_viser has bounded viser's windows

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.inflight_bytes = 0  # frames handed to send() and not yet drained
        self.dropped_inbound = 0
        self.stalled = False
        self.silent = False
        self._first: list[Any] = []
        self._last_drop_log = 0.0
        self._raised: list[BaseException] = []

    async def handshake(self, *args: Any, **kwargs: Any) -> None:
        """The upgrade, then the client's first frame: viser's handler (and with it the scene replay, the
        one big cost of a client) starts only for a client that speaks. Until then it counts as pending
        against its address (AddressCap)."""
        try:
            await super().handshake(*args, **kwargs)
            if self.protocol.state is not State.OPEN:
                return
            if not self.windows_bounded:  # the server is still being set up (see guarded_viser)
                self._give_up("silent", "connected before the console was ready")
            else:
                timer = self.loop.call_later(self.hello_s, self._give_up, "silent", "sent nothing in %.0f s",
                                             self.hello_s)
                try:
                    self._first.append(await super().recv())
                except ConnectionClosed:
                    pass
                finally:
                    timer.cancel()
            if self.transport.is_closing():  # let websockets see the close before it would start the handler
                await asyncio.shield(self.connection_lost_waiter)
        finally:
            self._opened()

    async def recv(self, decode: bool | None = None) -> Any:
        while True:
            try:
                raw = self._first.pop() if self._first else await super().recv(decode)
            except BaseException as e:
                self._raised.append(e)
                raise
            why = inbound_refusal(raw)
            if why is None:
                return raw
            self.dropped_inbound += 1
            now = time.monotonic()
            if now - self._last_drop_log > 5.0:
                self._last_drop_log = now
                log.warning("viser client %s: dropped a message (%s)", peer(self), why)

    async def send(self, message: Any, text: bool | None = None) -> None:
        """websockets' send, watched: every ``stall_s`` the transport's unsent bytes must have gone down;
        if they have not, the client has stopped reading and the transport is aborted, which fails the
        pending drain (ConnectionClosed, viser's expected disconnect). A slow reader that keeps reading is
        never dropped. No task is cancelled, so nothing can swallow it (asyncio.wait_for on 3.11 can)."""
        size = len(message) if isinstance(message, (bytes, bytearray, memoryview, str)) else 0
        self.inflight_bytes += size
        watch: list[Any] = []
        watch.append(self.loop.call_later(self.stall_s, self._watch, watch, None, size))
        try:
            await super().send(message, text)
        except BaseException as e:
            self._raised.append(e)
            raise
        finally:
            watch[-1].cancel()
            self.inflight_bytes -= size

    def forget_raised(self) -> None:
        """Drop the tracebacks of what send()/recv() raised, once viser's handler is done with them.

        Why: a ConnectionClosed (or the CancelledError of a sibling) raised out of send() carries viser's
        producer frame (its window's msgpack, zstd and joined copies) in its traceback, and viser's
        handler frame, whose task list holds the tasks that hold those exceptions: a reference cycle that
        only a full GC pass frees (minutes later, or 170-370 ms of GIL when forced). Without the tracebacks
        it is freed the moment the handler returns."""
        for e in self._raised:
            while e is not None:
                e.__traceback__ = None
                e = e.__cause__ or e.__context__  # type: ignore[assignment]
        self._raised.clear()

    def _watch(self, watch: list, last: int | None, size: int) -> None:
        unsent = self.transport.get_write_buffer_size()
        if last is None or unsent == 0 or unsent < last:  # first look, or the client took some: wait on
            watch[:] = [self.loop.call_later(self.stall_s, self._watch, watch, unsent, size)]
            return
        self._give_up("stalled", "took none of %d unsent bytes in %.0f s", unsent, self.stall_s)

    def _give_up(self, kind: str, why: str, *args: Any) -> None:
        if self.transport.is_closing():
            return
        setattr(self, kind, True)
        level = logging.WARNING if kind == "stalled" else logging.INFO
        log.log(level, "viser client %s " + why + "; disconnecting it", peer(self), *args)
        self.transport.abort()
        if kind == "stalled":  # once viser's teardown has dropped the frames, give the pages back
            self.loop.call_later(TRIM_AFTER_S, lambda: self.loop.run_in_executor(None, release_freed_memory))

    def queued_bytes(self) -> int:
        """Bytes this client has been sent but has not taken yet (in send() or the transport buffer)."""
        return self.inflight_bytes + self.transport.get_write_buffer_size()


_trim_lock = threading.Lock()
_last_trim = [0.0]


def release_freed_memory() -> bool:
    """Return freed heap pages to the OS (glibc ``malloc_trim``; at most once a second). A stalled client's
    frames are megabytes; freed, glibc keeps them mapped, so the process would not shrink back. False
    where there is no glibc."""
    with _trim_lock:
        now = time.monotonic()
        if now - _last_trim[0] < 1.0:
            return False
        _last_trim[0] = now
    try:
        return bool(ctypes.CDLL(None).malloc_trim(0))
    except (OSError, AttributeError):
        return False


SEND_PATH_FILES = ("*/viser/infra/*", "*/websockets/*", "*/asyncio/*", "*/console/guard.py")
"""Where the outgoing path allocates (viser's producer: a window's msgpack, zstd and joined frame;
websockets' frames; asyncio's transport buffer; this module): what a stalled client can hold."""


def traced_send_path_bytes() -> int:
    """Bytes ``tracemalloc`` (when tracing) sees allocated now on the outgoing path (bench/stalled.py and
    the tests measure a stalled client's cost with it); 0 when not tracing."""
    if not tracemalloc.is_tracing():
        return 0
    keep = [tracemalloc.Filter(True, pattern) for pattern in SEND_PATH_FILES]
    return sum(st.size for st in tracemalloc.take_snapshot().filter_traces(keep).statistics("filename"))


def inbound_refusal(raw: Any) -> str | None:
    """Why a viser client->server frame is dropped, or None when it may reach viser's handlers."""
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        return "not a binary frame"
    try:
        msg = msgspec.msgpack.decode(raw)
    except (msgspec.DecodeError, ValueError):
        return "not msgpack"
    if not isinstance(msg, dict):
        return "not a message"
    kind = msg.get("type")
    if kind not in INBOUND_ALLOWED:
        return f"{str(kind)[:40]!r} is not accepted by this console"
    if kind == "GuiUpdateMessage":
        updates = msg.get("updates")
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            keys = sorted(updates)[:5] if isinstance(updates, dict) else updates
            return f"a GUI update may set only its value, not {keys}"
    return None


def peer(conn: Any) -> str:
    """'host:port' of a websocket connection's remote end, for log lines ('?' once it is gone)."""
    try:
        a = conn.remote_address
        return f"{a[0]}:{a[1]}"
    except Exception:
        return "?"


# ---------------------------------------------------------------------------------------------- viser

_construct_lock = threading.Lock()


def _serve_with(overrides: dict, calls: list) -> contextlib.AbstractContextManager:
    """Within this block, the ``serve`` viser's server thread calls at start-up gets ``overrides`` (through
    console.viser_adapter's patch); callers that pass those arguments themselves (the JSON API) are not
    touched."""

    def adapt(args: tuple, kwargs: dict) -> tuple[tuple, dict] | None:
        if "origins" in kwargs:
            return None
        calls.append(kwargs.get("port", args[2] if len(args) > 2 else None))
        return (_forgetting(args[0]), *args[1:]), {**kwargs, **overrides}

    return viser_adapter.patched_serve(adapt)


def _forgetting(handler: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """viser's connection handler, then :meth:`GuardedConnection.forget_raised` (its teardown is done)."""

    async def handle(connection: Any) -> None:
        try:
            await handler(connection)
        finally:
            if isinstance(connection, GuardedConnection):
                connection.forget_raised()

    return handle


def guarded_viser(
    host: str, port: int, policy: OriginPolicy, *, stall_s: float = STALL_S, hello_s: float = HELLO_S,
    header_s: float = HEADER_S, max_per_address: int = MAX_CONNECTIONS_PER_ADDRESS,
    max_pending_per_address: int = MAX_PENDING_PER_ADDRESS, **kw: Any
) -> Any:
    """A ``viser.ViserServer`` whose websocket checks ``Origin``, admits only the console's messages,
    disconnects clients that stop reading, bounds each address's connections and the wait for their
    headers, and can never open viser's share tunnel."""
    bounds = {"stall_s": float(stall_s), "hello_s": float(hello_s), "header_s": float(header_s),
              "cap": AddressCap(max_per_address, max_pending_per_address)}
    connection = type("GuardedViserConnection", (GuardedConnection,), bounds)
    calls: list = []
    overrides = {
        "origins": policy,
        "max_size": VISER_MAX_FRAME_BYTES,
        "create_connection": connection,
        "open_timeout": header_s + hello_s + 10.0,  # websockets' bound on the upgrade, which includes the hello
    }
    viser_adapter.check()  # ViserMismatch naming each viser private missing: refuse, never run unguarded
    with _construct_lock, _serve_with(overrides, calls):
        server = viser.ViserServer(host=host, port=port, **kw)
    if not calls:
        server.stop()
        raise viser_adapter.ViserMismatch("viser did not start its websocket through websockets' serve(): refusing "
                                          "to run unguarded")
    try:
        _close_share_tunnel(server)
        _bound_windows(server, WINDOW_BYTES)
    except viser_adapter.ViserMismatch:
        server.stop()
        raise
    connection.windows_bounded = True
    return server


def payload_bytes(message: Any, _depth: int = 0) -> int:
    """The bulk a viser message puts on the wire: its bytes fields and arrays, one props level deep."""
    n = 0
    for v in vars(message).values() if hasattr(message, "__dict__") else ():
        if isinstance(v, (bytes, bytearray, memoryview, str)):
            n += len(v)
        elif isinstance(v, np.ndarray):
            n += v.nbytes
        elif _depth < 2 and hasattr(v, "__dict__"):
            n += payload_bytes(v, _depth + 1)
    return n


async def split_windows(windows: AsyncIterator[Sequence[Any]], budget: int) -> AsyncIterator[list[Any]]:
    """``windows`` re-cut, in order, so no part exceeds ``budget`` payload bytes (a larger message goes
    alone). The next part is made only when the sender asks for it, i.e. once the last one was drained."""
    try:
        async for window in windows:
            part: list[Any] = []
            size = 0
            for message in window:
                n = payload_bytes(message)
                if part and size + n > budget:
                    yield part
                    part, size = [], 0
                part.append(message)
                size += n
            if part:
                yield part
    finally:
        await windows.aclose()  # type: ignore[attr-defined]


def _bound_windows(server: Any, budget: int) -> None:
    """Make every window viser's broadcast buffer hands a client's sender at most ``budget`` payload bytes
    (viser's own cap is 128 messages, whatever their size). Raises ViserMismatch if viser's buffer no
    longer has the ``window_generator`` this wraps."""
    viser_adapter.wrap_windows(server, lambda windows: split_windows(windows, budget))


def _close_share_tunnel(server: Any) -> None:
    """The share request never arrives (not in INBOUND_ALLOWED); also take viser's handlers away and make
    ``request_share_url`` a refusal, so nothing in this process can open the tunnel either."""

    def refuse(*_a: Any, **_k: Any) -> None:
        log.warning("viser's public tunnel was requested; this console never opens it")
        return None

    viser_adapter.close_share_tunnel(server, refuse)


def viser_connections(server: Any) -> dict[int, GuardedConnection]:
    """{client id: connection} of the viser clients connected now (for status and tests)."""
    return viser_adapter.live_connections(server)
