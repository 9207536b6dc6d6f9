"""The console's run log: an MCAP file per run under ``runs/`` by default, rotated by size.

A console runs for days and is the one place where operators change the robot's task, so it keeps a log
unless told not to: ``--log PATH`` picks the file, ``--no-log`` turns it off, ``--log-max-mb`` sets the
size at which it continues in a new file (``run.1.mcap``, ``run.2.mcap``, …). The default file is
``runs/retask-YYYYmmddTHHMMSSZ.mcap`` (UTC) in the working directory, never overwriting an earlier run.
What the log guarantees (accepted modifications fsynced before they are acknowledged, write errors never
stopping the run) is ``sim2d.task.mcap_log``'s.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from core.errors import RetaskError
from sim2d.task.mcap_log import McapLog

RUNS_DIR = Path("runs")
DEFAULT_MAX_MB = 256.0
"""Default rotation size: at 20 Hz a file holds roughly half a day of /state, /control, /obligations."""
MAX_MB_RANGE = (0.01, 1e6)


def add_log_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--log", metavar="PATH", default=None,
                   help=f"MCAP run log (default: a new timestamped file under {RUNS_DIR}/)")
    g.add_argument("--no-log", action="store_true", help="keep no run log")
    p.add_argument("--log-max-mb", type=float, default=DEFAULT_MAX_MB, metavar="MB",
                   help="continue the log in a new numbered file past this size (default %(default)g MB)")


def default_log_path(now: float | None = None, runs: Path = RUNS_DIR) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now is None else now))
    return runs / f"retask-{stamp}.mcap"


def open_run_log(args: argparse.Namespace) -> McapLog | None:
    """The log the arguments ask for (None with ``--no-log``). RetaskError names the option and the file."""
    if args.no_log:
        return None
    mb = args.log_max_mb
    lo, hi = MAX_MB_RANGE
    if not (math.isfinite(mb) and lo <= mb <= hi):
        raise RetaskError(f"--log-max-mb must be between {lo:g} and {hi:g}, got {mb:g}")
    max_bytes = int(mb * 1e6)
    if args.log is not None:
        try:
            return McapLog(args.log, max_bytes=max_bytes)
        except RetaskError as e:
            raise RetaskError(f"--log {e.message}") from None
    path = default_log_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        msg = f"{path.parent}: cannot create the log folder: {e.strerror or e} (pass --log PATH or --no-log)"
        raise RetaskError(msg) from None
    for n in range(1, 100):  # two consoles started in the same second get different files
        candidate = path if n == 1 else path.with_name(f"{path.stem}-{n}{path.suffix}")
        if not candidate.exists():
            try:
                return McapLog(candidate, max_bytes=max_bytes, exclusive=True)
            except RetaskError as e:
                raise RetaskError(f"{e.message} (pass --log PATH or --no-log)") from None
    raise RetaskError(f"{path.parent}: no free log file name for {path.name} (pass --log PATH or --no-log)")


MAX_LOGS_LISTED = 30
"""Open log offers at most this many of the newest logs of the runs folder."""


def list_logs(own: str | None) -> list[str]:
    """The newest MCAP logs of the runs folder — the folder of ``own`` (a console's current log file), else
    ``runs/`` — newest first, at most ``MAX_LOGS_LISTED`` (a console's Open log)."""
    folder = Path(own).parent if own else RUNS_DIR
    try:
        files = [p for p in folder.glob("*.mcap") if p.is_file()]
        files.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:  # the folder went away: nothing to offer, a typed path still works
        return []
    return [str(p) for p in files[:MAX_LOGS_LISTED]]
