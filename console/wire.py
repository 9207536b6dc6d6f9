"""What crosses the console's edge, checked the same way whatever port or widget it arrives through.

The limits of a request's fields (``console.commands`` declares every op's fields with them and checks
them), the error dictionary a reply or the GUI shows, and the operator token. ``console.app`` (the composition root),
``console.api``, ``console.gui``, the robot's (``console.robot``, ``console.robotdoor``) and the fleet console's
(``console.fleet``, ``console.fleetpage``) modules all import it; it imports nothing
of the console, so none of them needs the composition root (``console.app`` imports ``console.api`` and
``console.gui`` to build them: importing the root back from them would be a circle).
JSON values themselves come from ``sim2d.task.jsonable``.
"""

from __future__ import annotations

import argparse
import hmac
import ipaddress
import os
import stat
import sys
from pathlib import Path
from typing import Any

from core.errors import RetaskError, SpecError

MAX_SPEC_CHARS = 64 * 1024
"""Longest spec text accepted from the GUI or the API in characters; its UTF-8 is capped at the same
64 KiB (the API checks it up front, the parser for every source: ``core.parse.MAX_BYTES``)."""
MAX_NAME_CHARS = 128
MAX_TOKEN_CHARS = 1024
TOKEN_ENV = "RETASK_TOKEN"
"""Environment variable the console reads the operator token from (not on the command line)."""
FLEET_TOKEN_ENV = "RETASK_FLEET_TOKEN"
"""The fleet's token variable (robots and the fleet console); ``TOKEN_ENV`` when it is not set."""
COORD_LIMIT = 1e4
"""|x|, |y| of a move must be below this many metres (the Session checks the arena itself)."""
SPEED_PERCENT_MIN = 10
SPEED_PERCENT_MAX = 100
"""The operator's speed limit, in percent of the model's velocity bounds (base and joints)."""


# ---------------------------------------------------------------------------------------------- errors


def error_dict(e: BaseException) -> dict:
    """``{"kind", "message", "line"?, "column"?, "expected"?, "source_line"?}`` for a reply or the GUI."""
    if isinstance(e, RetaskError):
        d = dict(e.to_dict())
        if isinstance(e, SpecError) and e.source_line is not None:
            d["source_line"] = e.source_line
        return d
    return {"kind": "internal", "message": f"{type(e).__name__}: {e}"}


REPLACE_HINT = "use 'replace' to restart with the new spec instead"
CONSOLE_HINT = (
    "keep the running spec in the edit (change its bounds or predicates, or add with '& …' / '| …'); "
    "Reset restarts with the scenario's spec"
)


def console_error(e: RetaskError) -> RetaskError:
    """The core suggests its ``replace_spec`` for a spec that does not contain the running one; the console
    and the API have no such way, so their operators are told what they can do instead."""
    if not isinstance(e, SpecError) or REPLACE_HINT not in e.message:
        return e
    return SpecError(
        e.message.replace(REPLACE_HINT, CONSOLE_HINT),
        line=e.line,
        column=e.column,
        expected=e.expected,
        source_line=e.source_line,
        source=e.source,
        kind=e.kind,
    )


# ---------------------------------------------------------------------------------------------- the token


def token_matches(token: str | None, given: Any) -> bool:
    """Does ``given`` equal the operator ``token`` (constant time; True when no token is set)?"""
    if token is None:
        return True
    if not isinstance(given, str):
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), token.encode("utf-8"))


MAX_TOKEN_FILE_BYTES = 4096
"""A token file is read up to this many bytes (a token is one line of at most MAX_TOKEN_CHARS characters)."""


def read_token_file(path: str | Path, notes: list[str] | None = None) -> str:
    """The token in ``path``: a regular file of at most MAX_TOKEN_FILE_BYTES, stripped. ValueError names the
    file and the problem; a file other users can read adds a warning to ``notes``. Why: ``--token-file
    /dev/zero`` (or a FIFO, a terminal) hung start-up reading forever: the file is opened non-blocking and
    checked to be a regular file before a bounded read."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as e:
        raise ValueError(f"--token-file {path}: cannot read it ({e.strerror or e})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"--token-file {path}: not a regular file (a device, FIFO or folder cannot hold a token)")
        data = os.read(fd, MAX_TOKEN_FILE_BYTES + 1)
    except OSError as e:
        raise ValueError(f"--token-file {path}: cannot read it ({e.strerror or e})") from None
    finally:
        os.close(fd)
    if len(data) > MAX_TOKEN_FILE_BYTES:
        raise ValueError(f"--token-file {path}: longer than {MAX_TOKEN_FILE_BYTES} bytes (a token is one short line)")
    try:
        token = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ValueError(f"--token-file {path}: cannot read it (not UTF-8 text)") from None
    if not token:
        raise ValueError(f"--token-file {path}: the file is empty")
    if st.st_mode & 0o077 and notes is not None:
        notes.append(f"WARNING: --token-file {path} is readable by other users; chmod 600 it.")
    return token


def resolve_token(args: argparse.Namespace, environ: Any, env_name: str = TOKEN_ENV) -> tuple[str | None, list[str]]:
    """The operator token and the warnings to print: ``--token`` or ``--token-file`` (never both), else
    ``$RETASK_TOKEN`` (``env_name``). Raises ValueError (with the place) for an unreadable, empty or
    non-regular token file, and for a token that is empty or only white space wherever it comes from
    (Why: ``RETASK_TOKEN=`` silently started an open console). ``--no-token`` (``args.no_token``) asks
    for open access explicitly: it cannot be combined with a token from the environment."""
    notes: list[str] = []
    if args.token is not None:
        notes.append(
            "WARNING: --token is visible to every local user (ps, /proc/PID/cmdline); prefer "
            f"{TOKEN_ENV}=... in the environment or --token-file PATH."
        )
        token: str | None = args.token
        if not token.strip():
            raise ValueError("--token is empty or only white space: give a token, or --no-token for open access")
    elif args.token_file is not None:
        token = read_token_file(args.token_file, notes)
    else:
        token = environ.get(env_name)
        if token is not None and not token.strip():
            raise ValueError(
                f"${env_name} is set but {'empty' if not token else 'only white space'}: set it to the operator "
                f"token, or unset it and pass --no-token for open access"
            )
        if token is not None and getattr(args, "no_token", False):
            raise ValueError(f"--no-token asks for open access, but ${env_name} holds a token: unset one of them")
    if token is not None and (len(token) > MAX_TOKEN_CHARS or any(c in token for c in "\r\n\0")):
        raise ValueError(f"the token must be one line of at most {MAX_TOKEN_CHARS} characters")
    return token, notes


def fleet_token(args: argparse.Namespace, environ: Any, prog: str) -> str | None:
    """A fleet's token (robots and the fleet console hold the same one): as :func:`resolve_token`, from
    ``$RETASK_FLEET_TOKEN``, else ``$RETASK_TOKEN``; its warnings printed. A bad ``--token-file`` is
    printed as ``prog: ...`` and ends the program (exit status 2)."""
    name = FLEET_TOKEN_ENV if environ.get(FLEET_TOKEN_ENV) is not None else TOKEN_ENV
    try:
        token, notes = resolve_token(args, environ, name)
    except ValueError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    for note in notes:
        print(note, file=sys.stderr)
    return token


def is_loopback(host: str) -> bool:
    """Is ``host`` this machine only (then a console without a token is not reachable from elsewhere)?"""
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
