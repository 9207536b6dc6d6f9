"""The console's replay ops (handlers of ``console.commands``), mixed into ``console.app.ConsoleApp``.

Two concerns, one per kind of console:

- a **replay console** (``--replay``: ``self.replay`` is the log played, ``self.loop`` a ``ReplayLoop``):
  ``op_seek``, ``op_replay_speed`` and ``op_open_log`` (another log of the same scenario, played here);
- a **live console**: ``op_open_replay`` opens a log in a replay console of its own beside this one
  (``console.replaychild.ReplayChild``, the one owner of that child process), ``close_replay`` closes it, and
  ``log_files`` lists the runs folder's newest logs (``console.runlog.list_logs``) for Open log.

State owned here: ``self.replays`` (made by ``_setup_replay_ops``); ``self.replay`` changes only in ``_play``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from console.replay import ReplayLoop, ReplayProcess, ReplaySource
from console.replaychild import ReplayChild
from console.runlog import list_logs
from core.errors import RetaskError


class ReplayOps:
    """``op_seek``/``op_replay_speed``/``op_open_log`` (replay consoles), ``op_open_replay`` (live ones)."""

    replay: ReplaySource | None
    loop: Any
    session: Any
    timeline: Any
    host: str
    port: int
    api_port: int

    def _setup_replay_ops(self, token: str | None, allow_origins: tuple[str, ...], urdf: bool) -> None:
        self.replays = ReplayChild(self.host, token, allow_origins, urdf)
        """A live console's replay console beside it (op_open_replay): a process of its own (its page, API and
        Session), so that opening a log never touches this console's robot (issue 19 §3)."""
        if self.replay is not None:
            for t, kind, text, who in self.replay.marks:
                self.timeline.add(t, kind, text, who)

    # ------------------------------------------------------------------ a replay console

    def _replay_loop(self) -> ReplayLoop:
        if self.replay is None:
            raise RetaskError("not replaying a log: start the console with --replay run.mcap", kind="state")
        return self.loop

    def op_seek(self, t: float, run: int | None = None) -> dict:
        """Replay only: show the logged run at sim time ``t`` (clamped to the run); with ``run`` (1-based),
        that run of the log first (a console's log holds one run per Reset, each with its own task time)."""
        loop = self._replay_loop()
        if run is not None:
            if run != self.replay.shown:
                self._play(loop, ReplaySource(self.replay.path, run=run))  # RetaskError if the log has no such run
        shown = loop.seek(t)
        return {**self.loop.replay_status(), "t": shown}

    def _play(self, loop: ReplayLoop, src: ReplaySource) -> None:
        """Play ``src`` from its start (paused), its marks on the timeline."""
        self.replay = src
        self.timeline.clear()
        for t, kind, text, who in src.marks:
            self.timeline.add(t, kind, text, who)
        loop.load(src)

    def op_open_log(self, path: str) -> dict:
        """Replay only: play another log of the same scenario (the scene shows this scenario's lab)."""
        loop = self._replay_loop()
        src = ReplaySource(path)  # RetaskError naming the file when it is not a run log
        have, got = (self.replay.run or {}).get("scenario"), (src.run or {}).get("scenario")
        if got != have:
            raise RetaskError(
                f"{path}: a run of scenario {got!r}, this console shows {have!r}; start "
                f"`retask console --replay {path}` for it",
                kind="bad_request",
            )
        self._play(loop, src)
        return loop.replay_status()

    def op_replay_speed(self, speed: float) -> dict:
        """Replay only: playback speed, x real time (one of console.replay.SPEEDS)."""
        loop = self._replay_loop()
        loop.set_speed(speed)
        return loop.replay_status()

    # ------------------------------------------------------------------ a live console's replay beside it

    def log_files(self) -> list[str]:
        """The newest MCAP logs in this console's runs folder (its own log's folder, else ``runs/``), newest
        first, for Open log."""
        return list_logs(getattr(getattr(self.session, "log", None), "current", None))

    @property
    def replay_app(self) -> ReplayProcess | None:
        """The replay console op_open_replay opened (None: none is open)."""
        return self.replays.current

    def op_open_replay(self, path: str) -> dict:
        """Open a log in a replay console of its own beside this one: a process of its own (``retask console
        --replay``, console.replay.ReplayProcess) with its page and API on free ports near this console's,
        its own Session (the log's lab) that nothing steps, the same token. This console's process never
        reads the log, so its robot, memory and descriptors are untouched (issue 19 §3); the replay refuses
        every op that would command a robot (``_refuse_in_replay``). One replay at a time: opening another
        closes the previous one. Returns when the replay's page and API are up (or with its error)."""
        if self.replay is not None:
            raise RetaskError("this console is a replay already: its Open log control opens another log here",
                              kind="state")
        full = os.path.abspath(path)
        if not Path(full).is_file():  # the quick refusals here; the child reads the log
            raise RetaskError(f"{path}: no such log file", kind="bad_request")
        own = getattr(self.session, "log", None)
        if own is not None:
            own.sync()  # this console's own log: its records so far on disk (not only its completed chunks)
        child = self.replays.open(path, self.port + 2, {self.port, self.api_port})
        return {"path": path, "url": child.url, "api_url": child.api_url, "port": child.port,
                "api_port": child.api_port, "t_start": child.t_start, "t_end": child.t_end, "runs": child.runs}

    def close_replay(self) -> bool:
        """Close the replay console op_open_replay opened (its page and API go away); False if none was open."""
        return self.replays.close()
