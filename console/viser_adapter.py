"""Every private of viser, and the one patched function of websockets, the console relies on: here only.

viser (1.1) has no public way to do what the console needs for these, so each is read here, named, and
checked at start-up (issue 20 §5):

- ``ViserServer._websock_server``: the server's websocket side, for the three below;
- its ``_broadcast_buffer.window_generator``: wrapped so a window is at most a payload budget
  (console.guard's ``split_windows``; viser cuts windows at 128 messages whatever their size);
- its ``_incoming_handlers`` / ``unregister_handler`` and ``viser._messages.ShareUrlRequest`` /
  ``ShareUrlDisconnect``: the share tunnel's handlers taken away;
- its ``_live_connections``: the connected clients' websockets (status, bench/stalled.py, tests);
- ``websockets.asyncio.server.serve``: replaced while a ``ViserServer`` is constructed, so viser's
  websocket gets the console's ``origins``, ``max_size``, ``open_timeout`` and ``create_connection``
  (console.guard: the Origin check, the inbound allowlist, the stall bound);
- a GUI handle's ``_impl.uuid``: the page script finds RUN-STOP's and the pick box's elements by it;
- ``ViserUrdf._joint_frames`` / ``_joint_map_values``: the Stretch's lift, arm and finger frames moved
  directly (``ViserUrdf.update_cfg`` recomputes every joint: 10-14 ms on the render thread).

:func:`check` finds every one of them in the installed viser (an attribute by the method that assigns it,
read from the bytecode, so no server is started) and raises :class:`ViserMismatch` naming each that is
missing: the console refuses to start rather than run unguarded. pyproject.toml pins viser to
``PINNED_VISER`` (the minor release these were written against). The accessors below raise the same
error if an object still lacks what they read.
"""

from __future__ import annotations

import contextlib
import dataclasses
import dis
import inspect
import logging
import types
from collections.abc import Callable, Iterator
from typing import Any

import viser
import websockets.asyncio.server as ws_server
from viser import _assignable_props_api, _gui_handles, _messages
from viser.infra import WebsockMessageHandler, WebsockServer
from viser.infra._async_message_buffer import AsyncMessageBuffer

log = logging.getLogger("retask.console.viser_adapter")

PINNED_VISER = "1.1"
"""The viser minor release the privates here were written against (pyproject.toml: viser>=1.1.1,<1.2)."""


class ViserMismatch(RuntimeError):
    """The installed viser (or websockets) lacks a private the console relies on; the message names each."""


@dataclasses.dataclass(frozen=True)
class Private:
    """One private the console relies on: ``where`` (as the message names it), what it is for, and
    ``present()`` (looked up in the installed packages without starting anything)."""

    where: str
    used_for: str
    present: Callable[[], bool]


def _codes(co: types.CodeType) -> Iterator[types.CodeType]:
    yield co
    for c in co.co_consts:
        if isinstance(c, types.CodeType):
            yield from _codes(c)


def _assigns(cls: type, name: str) -> bool:
    """Whether a method of ``cls`` (or a function nested in one) assigns ``self.<name>``."""
    for f in vars(cls).values():
        co = getattr(getattr(f, "__func__", f), "__code__", None)
        if co is None:
            continue
        for c in _codes(co):
            if any(i.opname == "STORE_ATTR" and i.argval == name for i in dis.get_instructions(c)):
                return True
    return False


def _has_params(fn: Any, *names: str) -> bool:
    try:
        return callable(fn) and set(names) <= set(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        return False


def _server_privates() -> tuple[Private, ...]:
    fields = {f.name for f in dataclasses.fields(_gui_handles._GuiHandleState)}
    return (
        Private("viser.ViserServer._websock_server", "the websocket side of the page server",
                lambda: _assigns(viser.ViserServer, "_websock_server")),
        Private("viser.infra.WebsockServer._broadcast_buffer", "windows bounded in bytes",
                lambda: _assigns(WebsockServer, "_broadcast_buffer")),
        Private("viser.infra.AsyncMessageBuffer.window_generator(client_id, backlog_done_message)",
                "windows bounded in bytes",
                lambda: _has_params(getattr(AsyncMessageBuffer, "window_generator", None), "client_id",
                                    "backlog_done_message")),
        Private("viser.infra.WebsockMessageHandler._incoming_handlers", "the share tunnel closed",
                lambda: _assigns(WebsockMessageHandler, "_incoming_handlers")),
        Private("viser.infra.WebsockMessageHandler.unregister_handler", "the share tunnel closed",
                lambda: callable(getattr(WebsockMessageHandler, "unregister_handler", None))),
        Private("viser._messages.ShareUrlRequest, ShareUrlDisconnect", "the share tunnel closed",
                lambda: all(hasattr(_messages, n) for n in ("ShareUrlRequest", "ShareUrlDisconnect"))),
        Private("viser.ViserServer.request_share_url", "the share tunnel closed",
                lambda: callable(getattr(viser.ViserServer, "request_share_url", None))),
        Private("viser.infra.WebsockServer._live_connections", "the connected clients' websockets",
                lambda: _assigns(WebsockServer, "_live_connections")),
        Private("websockets.asyncio.server.serve", "viser's websocket guarded (origins, limits, connection)",
                lambda: callable(getattr(ws_server, "serve", None))),
        Private("a GUI handle's _impl.uuid", "the page script's RUN-STOP and pick box",
                lambda: _assigns(_assignable_props_api.AssignablePropsBase, "_impl") and "uuid" in fields),
    )


def _urdf_privates() -> tuple[Private, ...]:
    from viser.extras import ViserUrdf  # Why here: yourdfpy and trimesh, ~0.5 s, paid only when drawn

    return tuple(Private(f"viser.extras.ViserUrdf.{n}", "the Stretch's joints moved without update_cfg",
                         lambda n=n: _assigns(ViserUrdf, n)) for n in ("_joint_frames", "_joint_map_values"))


def missing(urdf: bool = False) -> list[Private]:
    """The privates the installed viser lacks (the URDF robot's too when ``urdf``)."""
    wanted = _server_privates() + (_urdf_privates() if urdf else ())
    return [p for p in wanted if not p.present()]


def mismatch(what: list[str]) -> ViserMismatch:
    """The error naming what is missing, with the installed and the pinned versions."""
    installed = getattr(viser, "__version__", "?")
    return ViserMismatch(
        f"the installed viser {installed} lacks what this console relies on: {'; '.join(what)} (written "
        f"against viser {PINNED_VISER}.x: pip install 'viser>={PINNED_VISER}.1,<1.2'); refusing to start")


def check(urdf: bool = False) -> None:
    """Raise :class:`ViserMismatch` naming every private the installed viser lacks (see the module doc)."""
    gone = missing(urdf)
    if gone:
        raise mismatch([f"{p.where} ({p.used_for})" for p in gone])
    if not str(getattr(viser, "__version__", "")).startswith(PINNED_VISER + "."):
        log.warning("viser %s is not the pinned %s.x; its privates checked out", viser.__version__, PINNED_VISER)


def _read(obj: Any, *path: str) -> Any:
    """``obj.<path[0]>.<path[1]>...``, or ViserMismatch naming the first one missing."""
    for name in path:
        try:
            obj = getattr(obj, name)
        except AttributeError:
            raise mismatch([f"{type(obj).__name__}.{name}"]) from None
    return obj


# ---------------------------------------------------------------------------------------------- the server


@contextlib.contextmanager
def patched_serve(adapt: Callable[[tuple, dict], tuple[tuple, dict] | None]) -> Iterator[None]:
    """Within this block, ``websockets.asyncio.server.serve`` (what viser's server thread calls at start-up)
    calls ``adapt(args, kwargs)`` first and is called with what it returns (unchanged when None)."""
    original = ws_server.serve

    def serve(*args: Any, **kwargs: Any) -> Any:
        changed = adapt(args, kwargs)
        if changed is not None:
            args, kwargs = changed
        return original(*args, **kwargs)

    ws_server.serve = serve
    try:
        yield
    finally:
        ws_server.serve = original


def wrap_windows(server: Any, wrap: Callable[[Any], Any]) -> None:
    """Every window generator viser's broadcast buffer hands a client's sender is passed through ``wrap``."""
    buffer = _read(server, "_websock_server", "_broadcast_buffer")
    original = getattr(buffer, "window_generator", None)
    if not callable(original):
        raise mismatch(["the broadcast buffer's window_generator (windows bounded in bytes)"])

    def window_generator(client_id: int, backlog_done_message: Any = None) -> Any:
        return wrap(original(client_id, backlog_done_message=backlog_done_message))

    buffer.window_generator = window_generator


def close_share_tunnel(server: Any, refuse: Callable[..., None]) -> None:
    """Take viser's share-tunnel handlers away and make ``request_share_url`` call ``refuse`` instead."""
    ws = _read(server, "_websock_server")
    handlers = _read(ws, "_incoming_handlers")
    for cls in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        if cls in handlers:
            ws.unregister_handler(cls)
    server.request_share_url = refuse


def live_connections(server: Any) -> dict[int, Any]:
    """{client id: websocket connection} of the viser clients connected now."""
    return dict(_read(server, "_websock_server", "_live_connections"))


# ---------------------------------------------------------------------------------------------- handles


def gui_uuid(handle: Any) -> str:
    """The id viser gives a GUI element in the page (its DOM carries it)."""
    return str(_read(handle, "_impl", "uuid"))


def urdf_joint_frames(vu: Any) -> list[tuple[Any, Any]]:
    """(yourdfpy joint, viser frame handle) of each joint a ViserUrdf draws, in its order."""
    frames, joints = _read(vu, "_joint_frames"), _read(vu, "_joint_map_values")
    if len(frames) != len(joints):
        raise mismatch([f"ViserUrdf._joint_frames ({len(frames)}) matching _joint_map_values ({len(joints)})"])
    return list(zip(joints, frames, strict=True))
