"""A minimal viser client from Python: speaks the stock page's wire protocol (msgpack frames up, viser's
zstd+msgpack windows down) well enough to act as a browser would, or as an attacker would (the protocol is
viser's private one: enough for these tests, not a client to build on). ``messages`` collects every decoded
server->client message (dicts with a ``type``). ``stalled_socket`` is a client that upgrades and never
reads (tests/test_access.py, bench/stalled.py)."""

from __future__ import annotations

import base64
import os
import socket
import threading
import time

import msgspec
import viser
import zstandard
from websockets.sync.client import connect


class ViserProbe:
    def __init__(self, page_url: str, origin: str | None = None, *, read: bool = True):
        headers = {"Origin": origin} if origin is not None else None
        self.ws = connect(
            page_url.replace("http://", "ws://"),
            subprotocols=[f"viser-v{viser.__version__}"],
            additional_headers=headers,
            max_size=None,
            compression=None,
            open_timeout=20,
        )
        self.messages: list[dict] = []
        self._lock = threading.Lock()
        self._closed = threading.Event()
        if read:
            threading.Thread(target=self._reader, daemon=True).start()

    # ------------------------------------------------------------------ up

    def send(self, kind: str, **fields) -> None:
        self.ws.send(msgspec.msgpack.encode({"type": kind, **fields}))

    def camera(self) -> None:
        """The first camera message is what makes viser count the client as connected."""
        self.send("ViewerCameraMessage", **CAMERA)

    def gui(self, uuid: str, **updates) -> None:
        self.send("GuiUpdateMessage", uuid=uuid, updates=updates)

    def click(self, uuid: str) -> None:
        self.gui(uuid, value=True)

    def drag(self, name: str, x: float, y: float) -> None:
        """A whole drag of a transform control, as the page sends it."""
        self.send("TransformControlsDragStartMessage", name=name, owner="")
        self.send("TransformControlsUpdateMessage", name=name, wxyz=(1.0, 0.0, 0.0, 0.0), position=(x, y, 0.0),
                  owner="")
        self.send("TransformControlsDragEndMessage", name=name, owner="")

    # ------------------------------------------------------------------ down

    def _reader(self) -> None:
        dctx = zstandard.ZstdDecompressor()
        try:
            while True:
                frame = self.ws.recv()
                n_inner = int.from_bytes(frame[0:8], "little")
                n_comp = int.from_bytes(frame[8:16], "little")
                inner = dctx.decompress(frame[16:16 + n_comp], max_output_size=n_inner)
                batch = msgspec.msgpack.decode(inner)
                with self._lock:
                    self.messages.extend(m for m in batch.get("messages", ()) if isinstance(m, dict))
        except Exception:
            self._closed.set()

    def seen(self, kind: str) -> list[dict]:
        with self._lock:
            return [m for m in self.messages if m.get("type") == kind]

    def wait_for(self, pred, timeout: float = 90.0, what: str = "message") -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                hit = next((m for m in self.messages if pred(m)), None)
            if hit is not None:
                return hit
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for {what}")

    def close(self) -> None:
        try:
            self.ws.close()
        except Exception:
            pass


def wait_until(fn, timeout: float = 60.0, what: str = "condition") -> None:
    """Poll ``fn()`` until it is true; AssertionError naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if fn():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


CAMERA = {"wxyz": (1.0, 0.0, 0.0, 0.0), "position": (3.0, 3.0, 3.0), "fov": 1.0, "near": 0.01, "far": 100.0,
          "image_height": 600, "image_width": 800, "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0)}
"""The camera message the stock page sends first (what makes viser count a client as connected)."""


def stalled_socket(port: int, hello: bool = True) -> socket.socket:
    """A client that completes the viser upgrade, sends one camera message (``hello``) or nothing, and then
    never reads a byte (a small receive buffer, so the server's sends back up quickly)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: viser-v{viser.__version__}\r\n\r\n").encode())
    if hello:
        payload = msgspec.msgpack.encode({"type": "ViewerCameraMessage", **CAMERA})
        mask = os.urandom(4)
        body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        assert len(payload) < 1 << 16
        s.sendall(bytes([0x82, 0x80 | 126]) + len(payload).to_bytes(2, "big") + mask + body)  # one masked frame
    return s
