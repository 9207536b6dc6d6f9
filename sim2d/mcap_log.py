"""MCAP run log: JSON messages with JSON schemas, appended in small chunks (opens in Foxglove).

Topics (sim time ``t`` in seconds is in every message; MCAP log times are the wall clock at the start of
the run plus ``t``):

    /state         robot state by name, gripper tip, entity positions, held object   (every control step)
    /control       u by name, unicycle (v, w), followed automaton, QP status, step ms (every control step)
    /obligations   active propositions with window, deadline, robustness and slack   (every control step)
    /event         an event set, latched or pulsed
    /modification  a modification: text, kinds, ok, time split, resulting spec
    /warning       a pre-failure warning when it appears
    /feedback      operator feedback of a modification
    /move          an entity moved by the operator / script
    /world         grasp and release events of the gripper

The file is written through a flushing stream with a small chunk size, so a crash loses at most the
chunk being filled. :func:`read_log` reads a complete or a truncated file back.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator
from pathlib import Path

from mcap.writer import CompressionType, Writer

from core.errors import RetaskError

_OBJ = {"type": "object"}
_NUM = {"type": "number"}
SCHEMAS: dict[str, dict] = {
    "/state": {
        "title": "retask.State",
        "type": "object",
        "properties": {
            "t": _NUM,
            "state": _OBJ,
            "tip": _OBJ,
            "entities": _OBJ,
            "held": {"type": ["string", "null"]},
        },
    },
    "/control": {
        "title": "retask.Control",
        "type": "object",
        "properties": {"t": _NUM, "u": _OBJ, "v": _NUM, "w": _NUM, "qp_status": {"type": "string"}},
    },
    "/obligations": {
        "title": "retask.Obligations",
        "type": "object",
        "properties": {"t": _NUM, "active": {"type": "array"}},
    },
    "/event": {
        "title": "retask.Event",
        "type": "object",
        "properties": {"t": _NUM, "name": {"type": "string"}, "value": {"type": ["boolean", "null"]}},
    },
    "/modification": {
        "title": "retask.Modification",
        "type": "object",
        "properties": {
            "t": _NUM,
            "text": {"type": "string"},
            "ok": {"type": "boolean"},
            "kinds": {"type": "array"},
        },
    },
    "/warning": {
        "title": "retask.Warning",
        "type": "object",
        "properties": {"t": _NUM, "kind": {"type": "string"}, "text": {"type": "string"}},
    },
    "/feedback": {
        "title": "retask.Feedback",
        "type": "object",
        "properties": {"t": _NUM, "kind": {"type": "string"}, "text": {"type": "string"}},
    },
    "/move": {
        "title": "retask.Move",
        "type": "object",
        "properties": {"t": _NUM, "entity": {"type": "string"}, "x": _NUM, "y": _NUM},
    },
    "/world": {
        "title": "retask.WorldEvent",
        "type": "object",
        "properties": {"t": _NUM, "text": {"type": "string"}},
    },
}


def _default(o):
    # numpy scalars / arrays and other odd values
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    return str(o)


class _FlushingFile:
    """A file whose every write reaches the OS at once (the mcap writer writes whole chunks)."""

    def __init__(self, path: str):
        self._f = open(path, "wb")  # noqa: SIM115 - closed in close()

    def write(self, data) -> int:
        n = self._f.write(data)
        self._f.flush()
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


class McapLog:
    """Append-only MCAP writer for one run. ``write(topic, t, payload)``; ``close()`` writes the summary."""

    def __init__(self, path: str | Path, *, chunk_size: int = 32 * 1024, t0_wall_ns: int | None = None):
        self.path = str(path)
        try:
            self._f = _FlushingFile(self.path)
        except OSError as e:
            raise RetaskError(f"{self.path}: cannot write log: {e.strerror or e}") from None
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="retask")
        self._channels: dict[str, int] = {}
        for topic, schema in SCHEMAS.items():
            sid = self._w.register_schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
            self._channels[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._t0 = time.time_ns() if t0_wall_ns is None else int(t0_wall_ns)
        self._seq = 0
        self.count = 0
        self.closed = False

    def write(self, topic: str, t: float, payload: dict) -> None:
        if self.closed:
            return
        cid = self._channels.get(topic)
        if cid is None:
            raise RetaskError(f"unknown log topic {topic!r}")
        msg = dict(payload)
        msg["t"] = float(t)
        data = json.dumps(msg, default=_default, allow_nan=False, separators=(",", ":")).encode()
        ns = self._t0 + int(round(float(t) * 1e9))
        self._seq += 1
        self._w.add_message(channel_id=cid, log_time=ns, data=data, publish_time=ns, sequence=self._seq)
        self.count += 1

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._w.finish()
        finally:
            self._f.close()

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def iter_log(path: str | Path) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time_ns, message) in file order; tolerates a truncated file (stops at the damage)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        reader = NonSeekingReader(f)
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                yield channel.topic, message.log_time, json.loads(message.data)
        except (McapError, EOFError, ValueError, OSError, struct.error):
            return  # a cut or damaged tail: everything before it has been yielded


def read_log(path: str | Path) -> dict[str, list[dict]]:
    """``{topic: [message, ...]}`` for a log file (complete or truncated)."""
    out: dict[str, list[dict]] = {topic: [] for topic in SCHEMAS}
    for topic, _ns, msg in iter_log(path):
        out.setdefault(topic, []).append(msg)
    return out
