"""The replay console a live console opens beside itself (``op_open_replay``, issue 19 §3).

``ReplayChild`` owns that child: at most one ``console.replay.ReplayProcess`` at a time (opening another
closes the previous one), on free ports near the live console's, with the live console's token, origins and
robot model. The live console's process never reads the log, so its robot, memory and descriptors are
untouched; ``stop()`` (the console stopping) closes the child and refuses any later open.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Collection, Sequence

from console.replay import ReplayProcess
from core.errors import RetaskError

log = logging.getLogger("retask.console")


class ReplayChild:
    """The live console's one replay console (a child process); thread-safe."""

    def __init__(self, host: str, token: str | None, allow_origins: Sequence[str] = (), urdf: bool = True):
        self.host = host
        self._token = token
        self._origins = tuple(allow_origins)
        self._urdf = urdf
        self._lock = threading.Lock()
        self._current: ReplayProcess | None = None
        self._stopped = False

    @property
    def current(self) -> ReplayProcess | None:
        """The replay console open now (None: none)."""
        return self._current

    def open(self, path: str, near: int, avoid: Collection[int]) -> ReplayProcess:
        """Start a replay console for the log ``path`` with its page on the first free port from ``near`` on
        and its API on the next one (never one of ``avoid``: the live console's own ports). Closes the one
        open before; returns when the child's page and API are up, or raises its RetaskError."""
        with self._lock:
            if self._stopped:
                raise RetaskError("the console is stopping", kind="state")
            if self._current is not None:
                self._current.stop()
                self._current = None
            taken = set(avoid)
            page = free_port(self.host, near, taken)
            child = ReplayProcess(path, host=self.host, port=page, api_port=free_port(self.host, page + 1,
                                  taken | {page}), token=self._token, allow_origins=self._origins, urdf=self._urdf)
            self._current = child
        try:
            child.start()  # waits on a pipe: this console's loop, memory and descriptors are not the replay's
        except RetaskError:
            with self._lock:
                if self._current is child:
                    self._current = None
            raise
        log.info("replay of %s opened at %s (process %s)", path, child.url, child.proc.pid)
        return child

    def close(self) -> bool:
        """Close the open replay console (its page and API go away); False if none was open."""
        with self._lock:
            child, self._current = self._current, None
        if child is None:
            return False
        child.stop()
        return True

    def stop(self) -> None:
        """The console is stopping: close the child, refuse every later ``open``."""
        with self._lock:
            self._stopped = True
        self.close()


def free_port(host: str, start: int, avoid: Collection[int]) -> int:
    """The first port from ``start`` on that is not in ``avoid`` and binds on ``host`` now."""
    bind = "0.0.0.0" if host in ("", "0.0.0.0") else ("::" if host == "::" else host)
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    for port in range(max(1, start), min(start + 64, 65536)):
        if port in avoid:
            continue
        with socket.socket(family, socket.SOCK_STREAM) as s:
            try:
                s.bind((bind, port))
            except OSError:
                continue
        return port
    raise RetaskError(f"no free port for the replay console from {start} on", kind="state")
