"""What crosses the console's edge, checked the same way whatever port or widget it arrives through.

The limits of a request's fields (``console.commands`` declares every op's fields with them and checks
them), the error dictionary a reply or the GUI shows, and the operator token. ``console.app`` (the composition root),
``console.api``, ``console.gui``, ``console.robot`` and ``console.fleet`` all import it; it imports nothing
of the console, so none of them needs the composition root (``console.app`` imports ``console.api`` and
``console.gui`` to build them: importing the root back from them would be a circle).
JSON values themselves come from ``sim2d.jsonable``.
"""

from __future__ import annotations

import argparse
import hmac
import ipaddress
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


def resolve_token(args: argparse.Namespace, environ: Any) -> tuple[str | None, list[str]]:
    """The operator token and the warnings to print: ``--token`` or ``--token-file`` (never both), else
    ``$RETASK_TOKEN``. Raises ValueError (with the place) for an unreadable or empty token file."""
    notes: list[str] = []
    if args.token is not None:
        notes.append(
            "WARNING: --token is visible to every local user (ps, /proc/PID/cmdline); prefer "
            f"{TOKEN_ENV}=... in the environment or --token-file PATH."
        )
        token = args.token
    elif args.token_file is not None:
        path = Path(args.token_file)
        try:
            token = path.read_text(encoding="utf-8").strip()
            mode = path.stat().st_mode
        except (OSError, UnicodeDecodeError) as e:
            raise ValueError(f"--token-file {path}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
        if not token:
            raise ValueError(f"--token-file {path}: the file is empty")
        if mode & 0o077:
            notes.append(f"WARNING: --token-file {path} is readable by other users; chmod 600 it.")
    else:
        token = environ.get(TOKEN_ENV) or None
    if token is not None and (len(token) > MAX_TOKEN_CHARS or any(c in token for c in "\r\n\0")):
        raise ValueError(f"the token must be one line of at most {MAX_TOKEN_CHARS} characters")
    return token, notes


def fleet_token(args: argparse.Namespace, environ: Any, prog: str) -> str | None:
    """A fleet's token (robots and the fleet console hold the same one): as :func:`resolve_token`, from
    ``$RETASK_FLEET_TOKEN``, else ``$RETASK_TOKEN``; its warnings printed. A bad ``--token-file`` is
    printed as ``prog: ...`` and ends the program (exit status 2)."""
    try:
        token, notes = resolve_token(args, {TOKEN_ENV: environ.get(FLEET_TOKEN_ENV) or environ.get(TOKEN_ENV) or ""})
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
