"""The built-in lab: scenarios, specs and demo scripts, shipped as package data (``retask_static``).

Why a package: a regular ``pip install`` copies only packages, so the files here would be missing from an
installed ``retask`` and ``retask console`` run from another folder could not find its lab. In the repo
this folder stays ``static/`` (pyproject maps it to the package ``retask_static``); wherever it is
installed it is found through :mod:`importlib.resources`, never through a path relative to the sources.

The CLIs pass each file argument through :func:`resolve`: a file that exists is used as given; otherwise
a bare name (``lab``, ``lab.toml``, ``demo1``) or a repo path (``static/scenarios/lab.toml``) names the
shipped file, so the README's commands work from any folder. Anything else is returned unchanged, and the
caller's "no such file" error names what the user typed.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

KINDS: dict[str, tuple[str, str]] = {
    "scenario": ("scenarios", ".toml"),
    "spec": ("specs", ".stl"),
    "script": ("scripts", ".toml"),
}
"""kind -> (folder, suffix) of the shipped files."""


def root() -> Path:
    """The folder the built-in files live in (``static/`` in a checkout, ``retask_static/`` installed)."""
    here = importlib.resources.files(__name__)
    # pip installs packages as plain files, where files() is a Path; the shipped scenarios name their spec
    # by a relative path (spec_file = "../specs/collect.stl"), which needs real files
    return here if isinstance(here, Path) else Path(str(here))


def _kind(kind: str) -> tuple[str, str]:
    try:
        return KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})") from None


def names(kind: str) -> list[str]:
    """The shipped names of one kind, without suffix (e.g. ``["lab", "lab_far"]``)."""
    folder, suffix = _kind(kind)
    d = root() / folder
    return sorted(p.name[: -len(suffix)] for p in d.iterdir() if p.is_file() and p.name.endswith(suffix))


def builtin(kind: str, name: str) -> Path | None:
    """The shipped file ``name`` refers to (``lab``, ``lab.toml``, ``static/scenarios/lab.toml``), else None."""
    folder, suffix = _kind(kind)
    parts = Path(name).parts
    if not parts or (len(parts) > 1 and tuple(parts[-3:-1]) != ("static", folder)):
        return None
    stem = parts[-1][: -len(suffix)] if parts[-1].endswith(suffix) else parts[-1]
    if stem not in names(kind):  # only known names: no path tricks reach outside the folder
        return None
    return root() / folder / (stem + suffix)


def resolve(kind: str, name: str) -> str:
    """``name`` when it is an existing file, else the shipped file it names, else ``name`` unchanged."""
    if name == "-" or Path(name).is_file():
        return name
    found = builtin(kind, name)
    return str(found) if found is not None else name


def hint(kind: str) -> str:
    """`` (built-in: lab, lab_far)`` for an error about a missing file of this kind ('' if none ship)."""
    try:
        shipped = names(kind)
    except (ValueError, OSError):
        return ""
    return f" (built-in: {', '.join(shipped)})" if shipped else ""
