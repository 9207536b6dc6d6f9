"""A replay console in a process of its own (issue 19 §3): ``ReplayProcess`` starts ``retask console
--replay FILE`` beside a live console; ``watch_parent_pipe`` ends a replay process with its parent."""

from __future__ import annotations

import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from console.wire import TOKEN_ENV
from core.errors import RetaskError

log = logging.getLogger("retask.console.replay")

START_TIMEOUT_S = 300.0
"""How long a replay console may take to come up (imports, the lab, reading the log's index)."""
STOP_TIMEOUT_S = 10.0
_STARTED = "Ctrl-C to quit"
_ROOT = str(Path(__file__).resolve().parents[2])  # the checkout (console/replay/..)


PARENT_PIPE_ENV = "RETASK_REPLAY_PARENT_PIPE"
"""Set in a replay process's environment: its stdin is a pipe from the console that started it, and its
end (that console exited or was killed, whichever thread started the replay) ends the replay too."""


def watch_parent_pipe(on_end: Any) -> None:
    """In a replay process (``PARENT_PIPE_ENV`` set): call ``on_end()`` once stdin reaches its end."""
    if os.environ.get(PARENT_PIPE_ENV) != "1":
        return

    def watch() -> None:
        try:
            while sys.stdin.buffer.read(4096):
                pass
        except (OSError, ValueError):
            pass
        on_end()

    threading.Thread(target=watch, name="retask-replay-parent", daemon=True).start()


class ReplayProcess:
    """A replay console in a process of its own (issue 19 §3): ``retask console --replay FILE`` on the
    given ports, with the live console's token (in its environment, never on its command line) or
    ``--no-token``. The live console's process never reads the log: its control loop, memory and
    descriptors are not the replay's. ``start()`` waits until the child's page and API are up, or raises
    the child's own error (a RetaskError naming the file); ``stop()`` ends it. Its output is drained all
    along (the last lines kept in ``lines``)."""

    def __init__(self, path: str, *, host: str, port: int, api_port: int, token: str | None,
                 allow_origins: tuple[str, ...] = (), urdf: bool = True, start_timeout_s: float = START_TIMEOUT_S):
        self.path = str(path)
        self.host = host
        self.port, self.api_port = int(port), int(api_port)
        self.url = self.api_url = ""
        self.t_start = self.t_end = 0.0
        self.runs = 0
        self._token = token
        self._origins = tuple(allow_origins)
        self._urdf = urdf
        self._timeout = float(start_timeout_s)
        self.lines: deque[str] = deque(maxlen=200)
        self._started = threading.Event()
        self.proc: subprocess.Popen | None = None

    def _command(self) -> tuple[list[str], dict]:
        cmd = [sys.executable, "-m", "console.cli", "console", f"--replay={self.path}", "--host", self.host,
               "--port", str(self.port), "--api-port", str(self.api_port)]
        if not self._urdf:
            cmd.append("--no-urdf")
        for o in self._origins:
            cmd += ["--allow-origin", o]
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_PIPE_ENV: "1"})
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_ROOT, env.get("PYTHONPATH")) if p)
        env.pop(TOKEN_ENV, None)
        if self._token is not None:
            env[TOKEN_ENV] = self._token
        else:
            cmd.append("--no-token")
        return cmd, env

    def start(self) -> ReplayProcess:
        cmd, env = self._command()
        try:
            # stdin: a pipe only this process holds; the child ends when it closes (console.startup main)
            self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT, text=True, errors="replace", close_fds=True)
        except OSError as e:
            raise RetaskError(f"cannot start the replay console: {e.strerror or e}", kind="state") from None
        threading.Thread(target=self._drain, name="retask-replay-output", daemon=True).start()
        deadline = time.monotonic() + self._timeout
        while not self._started.wait(0.1):
            ended = self.proc.poll() is not None
            if ended or time.monotonic() > deadline:
                self.stop()
                self.proc.wait(STOP_TIMEOUT_S)
                time.sleep(0.05)  # the drain thread's last lines
                raise self._failure(timed_out=not ended)
        return self

    def _failure(self, timed_out: bool) -> RetaskError:
        if timed_out:
            return RetaskError(f"the replay console for {self.path} did not start within {self._timeout:g} s",
                               kind="state")
        said = [ln[len("retask console: "):] for ln in self.lines if ln.startswith("retask console: ")]
        if not said:
            return RetaskError(f"the replay console for {self.path} ended at start-up (status "
                               f"{self.proc.returncode if self.proc else '?'})", kind="state")
        msg = said[-1][len("--replay "):] if said[-1].startswith("--replay ") else said[-1]
        return RetaskError(msg, kind="bad_log" if msg.startswith(self.path) else "state")

    def _drain(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            log.debug("replay %s: %s", self.proc.pid, line)
            if not self._started.is_set():
                self._parse(line)
        self.proc.stdout.close()

    def _parse(self, line: str) -> None:
        if m := re.match(r"retask console: open (http\S+)", line):
            self.url = m.group(1)
            self.port = int(re.search(r":(\d+)/?$", self.url).group(1))
        elif m := re.search(r"websocket API at (ws\S+)", line):
            self.api_url = m.group(1)
            self.api_port = int(re.search(r":(\d+)/?$", self.api_url).group(1))
        elif m := re.search(r"replaying .* \(t = (\S+) to (\S+) s, (\d+) runs?", line):
            self.t_start, self.t_end, self.runs = float(m.group(1)), float(m.group(2)), int(m.group(3))
        elif _STARTED in line:
            self._started.set()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        """Ctrl-C to the child (it closes its page and API), killed after STOP_TIMEOUT_S."""
        p = self.proc
        if p is None or p.poll() is not None:
            return
        try:
            p.stdin.close()  # the child's parent-pipe watcher ends it (Ctrl-C), as if this process had gone
            if not self._started.is_set():
                p.send_signal(signal.SIGINT)  # still starting: its watcher is not up yet
            p.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(STOP_TIMEOUT_S)
        except OSError:
            pass
