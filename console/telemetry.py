"""Telemetry on the wire: every message under ``MAX_TELEMETRY_BYTES``; the long lists on demand, in pages.

Why: a task with many propositions (or a long modification history with big specs) made one telemetry
message larger than 1 MiB, and a client built on websockets' defaults (``max_size`` = 1 MiB) was then
disconnected on every message. So ``state`` and the subscription stream carry a **summary** — at most
``LIST_CAP`` entries of each long list, the newest ``HISTORY_CAP`` modifications without their resulting
specs, strings clipped — plus ``counts`` (the full length of each list) and ``truncated`` (which ones were
cut). ``page`` serves the rest (the ``detail`` op): one list, from ``offset``, as many entries as fit in
``PAGE_BYTES``; or the running spec's text in chunks. A last check drops whole sections (named in
``omitted``) if a summary still does not fit, so the bound holds whatever the snapshot holds.
"""

from __future__ import annotations

import json
from typing import Any

MAX_TELEMETRY_BYTES = 256 * 1024
"""Upper bound of one telemetry message / ``state`` reply / ``detail`` reply, encoded (bytes)."""
LIST_CAP = 50
"""Entries of each long list (props, active, barriers, warnings, automata) a summary carries."""
HISTORY_CAP = 20
"""Newest modifications a summary's ``history`` carries (without ``spec``; ``detail`` has them whole)."""
TEXT_CAP = 2000
"""Characters of a string inside a summary's list entries (a proposition's text, a modification's text)."""
SPEC_CAP = 32_000
"""Characters of the running spec a summary carries; ``detail`` with what = "spec" pages through the rest."""
PAGE_BYTES = 192 * 1024
"""Encoded size a ``detail`` page fills at most (then ``next`` says where to go on)."""
PAGE_LIMIT = 200
"""Most entries one ``detail`` page returns."""

LISTS = ("props", "active", "barriers", "warnings", "automata")
PAGED = LISTS + ("history", "feedback", "world_events")
DETAIL_WHAT = PAGED + ("spec",)
# what a summary drops first when it is still too large (the cheapest to re-fetch, the least urgent)
_DROP_ORDER = ("automata", "history", "barriers", "props", "feedback", "world_events", "active", "warnings",
               "last_modification", "spec", "entities")


def dumps(obj: Any) -> str:
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


def clip(s: str, n: int) -> str:
    """The first n characters of s, marked when cut."""
    return s if len(s) <= n else s[:n] + f"… [{len(s) - n} more characters]"


def _clip_strings(obj: Any, n: int) -> Any:
    if isinstance(obj, str):
        return clip(obj, n)
    if isinstance(obj, dict):
        return {k: _clip_strings(v, n) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clip_strings(v, n) for v in obj]
    return obj


def _mod_summary(m: Any) -> Any:
    if not isinstance(m, dict):
        return m
    out = {k: v for k, v in m.items() if k != "spec"}
    return _clip_strings(out, TEXT_CAP)


def summarize(snap: dict) -> dict:
    """The summary of a JSON-able snapshot (see the module doc); always under MAX_TELEMETRY_BYTES encoded."""
    out = dict(snap)
    counts: dict[str, int] = {}
    cut: list[str] = []
    for key in PAGED:
        v = snap.get(key)
        if isinstance(v, list):
            counts[key] = len(v)
    for key in LISTS:
        v = snap.get(key)
        if isinstance(v, list):
            if len(v) > LIST_CAP:
                cut.append(key)
            out[key] = _clip_strings(v[:LIST_CAP], TEXT_CAP)
    hist = snap.get("history")
    if isinstance(hist, list):
        if len(hist) > HISTORY_CAP:
            cut.append("history")
        out["history"] = [_mod_summary(m) for m in hist[-HISTORY_CAP:]]
    for key in ("feedback", "world_events"):
        if isinstance(snap.get(key), list):
            out[key] = _clip_strings(snap[key][-LIST_CAP:], TEXT_CAP)
    if snap.get("last_modification") is not None:
        out["last_modification"] = _mod_summary(snap["last_modification"])
    spec = snap.get("spec")
    if isinstance(spec, str) and len(spec) > SPEC_CAP:
        out["spec"] = clip(spec, SPEC_CAP)
        cut.append("spec")
    if isinstance(spec, str):
        counts["spec"] = len(spec)
    out["counts"] = counts
    out["truncated"] = cut
    return fit(out)


def fit(out: dict, limit: int = MAX_TELEMETRY_BYTES) -> dict:
    """Drop whole sections (listed in ``omitted``) until the encoded message is under ``limit`` bytes."""
    budget = limit - 2048  # room for the stream's "type"/"seq" and the omitted list itself
    sizes = {k: len(dumps(k)) + len(dumps(v)) + 1 for k, v in out.items()}  # each section encoded once
    total = sum(sizes.values()) + 1
    omitted: list[str] = []
    for key in _DROP_ORDER:
        if total <= budget:
            break
        if out.get(key) not in (None, [], {}, ""):
            out[key] = [] if isinstance(out[key], list) else None
            total += len(dumps(key)) + len(dumps(out[key])) + 1 - sizes[key]
            omitted.append(key)
    if total > budget:  # only the small, fixed-size fields that matter most are kept
        keep = ("t", "dt", "steps", "scenario", "state", "tip", "u", "base", "console", "stopped", "run_stop")
        omitted += [k for k in out if k not in keep]
        out = {k: out[k] for k in keep if k in out}
    if omitted:
        out["omitted"] = omitted
    return out


def page(snap: dict, what: str, offset: int = 0, limit: int = 100) -> dict:
    """One page of a list of the JSON-able snapshot (or a chunk of the running spec's text).

    ``{"what", "t", "steps", "total", "offset", "items" | "text", "next"}``: ``next`` is the offset of the
    following page, or None at the end. Entries are whole (their strings clipped to fit a page).
    """
    meta = {"what": what, "t": snap.get("t"), "steps": snap.get("steps")}
    if what == "spec":
        text = snap.get("spec") or ""
        chunk = text[offset : offset + SPEC_CAP]
        end = offset + len(chunk)
        return meta | {"total": len(text), "offset": offset, "text": chunk, "next": end if end < len(text) else None}
    items = snap.get(what) or []
    out: list = []
    size = 0
    i = offset
    while i < len(items) and len(out) < limit:
        item = _clip_strings(items[i], SPEC_CAP)
        n = len(dumps(item)) + 1
        if n > PAGE_BYTES:  # one entry alone too large (non-ASCII text escapes to 6 bytes a character)
            item = _clip_strings(items[i], TEXT_CAP)
            n = len(dumps(item)) + 1
        if out and size + n > PAGE_BYTES:
            break
        out.append(item)
        size += n
        i += 1
    return meta | {"total": len(items), "offset": offset, "items": out, "next": i if i < len(items) else None}
