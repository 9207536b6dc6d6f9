"""MCAP run log: JSON messages with JSON schemas (opens in Foxglove), durable where it matters.

Topics (sim time ``t`` in seconds is in every message; MCAP log times are the wall clock at the start of
the log plus ``t``; a later run of the same file (a Reset's ``/run``) starts RUN_GAP_S after the previous
run's last record, so the runs follow each other on the log's time axis while each keeps its own ``t``):

    /run           the start (and every reset): scenario, vocabulary, initial spec, dt
    /state         robot state by name, gripper tip, entity positions, held object   (every control step,
                   all taken at the instant the executor observed, before the step)
    /control       u by name, unicycle (v, w), followed automaton, QP status, step ms (every control step)
    /obligations   active propositions with window, deadline, robustness and slack, and the inactive ones
                   (waiting or met)                                                  (every control step)
    /event         an event set, latched or pulsed
    /modification  a modification: text, kinds, ok, time split, resulting spec
    /warning       a pre-failure warning when it appears (t: since when; raised_at: the step reporting it)
    /feedback      operator feedback of a modification
    /move          an entity moved by the operator / script
    /world         grasp and release events of the gripper
    /tf, /scene    the robot's frames and the lab in Foxglove's protobuf schemas (sim2d/task/foxglove_scene.py)

Durability: the high-rate topics go into zstd chunks of ``chunk_size`` bytes, each handed to the OS as
soon as it is complete, so a crash of the process loses at most the chunk being filled. A record that
someone will be told about (an accepted modification) is written with :meth:`McapLog.write_durable` or
followed by :meth:`McapLog.sync`: that ends the chunk in progress, flushes it and fsyncs the file, so
once it returns the record survives a SIGKILL of the process and a power cut of the machine.

Failures: a log that cannot be opened raises ``RetaskError`` naming the file. A write that fails later
(disk full, file system gone) never stops the run: the log records the error (:attr:`McapLog.error`),
warns once on the ``retask.log`` logger, and drops every later record (counted in ``dropped``).

Rotation: with ``max_bytes``, once a file has grown past it the log is finished (summary written) and
continues in ``<stem>.1.mcap``, ``<stem>.2.mcap``, … (:attr:`McapLog.paths`). :func:`read_log` reads a
complete or a truncated file back (a file cut by a crash has no summary; it is read record by record).
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message
from mcap.writer import MCAP0_MAGIC as MAGIC
from mcap.writer import CompressionType, Writer

from core.errors import RetaskError
from sim2d.task.jsonable import json_default

log = logging.getLogger("retask.log")

_OBJ = {"type": "object"}
_NUM = {"type": "number"}
SCHEMAS: dict[str, dict] = {
    "/run": {
        "title": "retask.Run",
        "type": "object",
        "properties": {"t": _NUM, "scenario": {"type": "string"}, "spec": {"type": "string"}, "vocabulary": _OBJ},
    },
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
        "properties": {"t": _NUM, "active": {"type": "array"}, "inactive": {"type": "array"}},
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
            "n": {"type": "integer"},
            "text": {"type": "string"},
            "ok": {"type": "boolean"},
            "kinds": {"type": "array"},
            "mods": {"type": ["object", "null"]},
            "author": {"type": ["string", "null"]},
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
    "/speed": {
        "title": "retask.SpeedLimit",
        "type": "object",
        "properties": {"t": _NUM, "speed_scale": _NUM},
    },
}


RUN_GAP_S = 1.0
"""Log time between the last record of a run and the next run's /run (after a Reset): the runs of one file
never share a log time, each keeps its own task time ``t`` in its payloads."""

LOG_FILE_MODE = 0o600
"""Log files are the owner's only: they hold every spec and edit (and who made it)."""


def _oserror_text(e: OSError) -> str:
    return e.strerror or str(e)


class _FlushingFile:
    """A file whose every write reaches the OS at once (the mcap writer writes whole records and chunks)."""

    def __init__(self, path: str, exclusive: bool):
        # Why 0600: a log holds every spec and edit of the run; it was created 0644 (readable by every user)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC) | getattr(os, "O_CLOEXEC", 0)
        fd = os.open(path, flags, LOG_FILE_MODE)
        try:
            os.fchmod(fd, LOG_FILE_MODE)  # an existing file (--log PATH over an older one) is narrowed too
        except OSError:
            pass  # a file system without modes
        self._f = os.fdopen(fd, "wb")
        self.size = 0

    def write(self, data) -> int:
        n = self._f.write(data)
        self._f.flush()
        self.size += n
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def fsync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()


def _fsync_dir(path: str) -> None:
    """Make a new file's directory entry durable too (a fsynced file nobody can find is lost)."""
    try:
        fd = os.open(os.path.dirname(os.path.abspath(path)) or ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot fsync a directory; the file itself is still fsynced
    finally:
        os.close(fd)


def part_path(path: str | Path, n: int) -> str:
    """The n-th rotated file of a log: ``run.mcap`` -> ``run.1.mcap`` (n = 0 is ``path`` itself)."""
    p = Path(path)
    if n == 0:
        return str(p)
    suffix = p.suffix or ".mcap"
    return str(p.with_name(f"{p.stem if p.suffix else p.name}.{n}{suffix}"))


class McapLog:
    """Append-only MCAP writer for one run: ``write`` (chunked), ``write_durable`` / ``sync`` (on disk
    before they return), ``close()`` (summary). Thread-safe. See the module docstring for failures and
    rotation (``max_bytes``); ``exclusive`` refuses to overwrite an existing file (also for the parts)."""

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 32 * 1024,
        t0_wall_ns: int | None = None,
        max_bytes: int | None = None,
        exclusive: bool = False,
    ):
        if max_bytes is not None and (isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 1):
            raise RetaskError(f"log size limit must be a positive number of bytes, got {max_bytes!r}")
        self.path = str(path)
        self.paths: list[str] = []
        self.chunk_size = int(chunk_size)
        self.max_bytes = max_bytes
        self.exclusive = exclusive
        self._t0 = time.time_ns() if t0_wall_ns is None else int(t0_wall_ns)
        self._lock = threading.Lock()
        self._raw: dict[str, int] = {}
        self._raw_specs: dict[str, tuple[str, str, bytes, str]] = {}
        """Channels of messages encoded elsewhere (add_channel), registered again in every part."""
        self._seq = 0
        self._last_ns: int | None = None  # the latest log time written (a new /run starts after it)
        self.count = 0
        self.dropped = 0
        self.error: str | None = None
        self.closed = False
        self.on_new_file: list[Callable[[McapLog], None]] = []
        """Called (under the log's lock: write nothing) after each rotation opened a new file."""
        self.part_records: Callable[[], list[tuple[str, float, dict]]] | None = None
        """``() -> [(topic, t, payload)]``: the records each rotated file starts with (the Session's /run,
        with the spec running then, so that every file judges and replays alone); each gets ``part`` (its
        number) and ``previous`` (the file before it)."""
        self._open(self.path, part=0)

    # ------------------------------------------------------------ files

    def _open(self, path: str, part: int) -> None:
        """Open ``path`` and write the header, schemas and channels; RetaskError if that fails."""
        f = None
        try:
            f = _FlushingFile(path, self.exclusive)
            w = Writer(f, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
            w.start(profile="", library="retask")
            if part:
                w.add_metadata("retask.part", {"part": str(part), "previous": self.paths[-1]})
            channels: dict[str, int] = {}
            for topic, schema in SCHEMAS.items():
                sid = w.register_schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
                channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            raw: dict[str, int] = {}
            for topic, (name, schema_encoding, data, encoding) in self._raw_specs.items():
                sid = w.register_schema(name=name, encoding=schema_encoding, data=data)
                raw[topic] = w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)
            w.flush()
            f.fsync()
        except OSError as e:
            if f is not None:
                try:
                    f.close()
                    if self.exclusive:  # a file this log created: do not leave a broken stub behind
                        os.unlink(path)
                except OSError:
                    pass
            raise RetaskError(f"{path}: cannot write the log: {_oserror_text(e)}") from None
        _fsync_dir(path)
        self._f, self._w, self._channels, self._raw = f, w, channels, raw
        self.current = path
        self.paths.append(path)

    def _rotate(self) -> None:
        """Finish the current file (summary) and go on in the next part; a failure is a write failure."""
        self._w.finish()
        self._f.fsync()
        self._f.close()
        n = len(self.paths)
        while True:
            nxt = part_path(self.path, n)
            if not (self.exclusive and os.path.exists(nxt)):
                break
            n += 1
        previous = self.paths[-1]
        try:
            self._open(nxt, part=n)
        except RetaskError as e:
            raise OSError(e.message) from None
        self._write_part_records(n, previous)
        for cb in self.on_new_file:
            cb(self)

    def _write_part_records(self, n: int, previous: str) -> None:
        """A new part's first records (``part_records``), written under the lock the rotation holds."""
        if self.part_records is None:
            return
        try:
            records = self.part_records()
        except Exception:  # noqa: BLE001 - a part without its header is still a log; the run goes on
            log.exception("%s: the records this part starts with could not be made", self.current)
            return
        for topic, t, payload in records:
            msg = dict(payload, t=float(t), part=n, previous=previous)
            data = json.dumps(msg, default=json_default, allow_nan=False, separators=(",", ":")).encode()
            ns = self.log_time_ns(t)
            self._seq += 1
            self._w.add_message(channel_id=self._channels[topic], log_time=ns, data=data, publish_time=ns,
                                sequence=self._seq)
            self.count += 1

    def _fail(self, e: OSError) -> None:
        """A write failed: remember it, warn once, stop writing; the run goes on."""
        self.error = f"{self.current}: log write failed, no further records are written: {_oserror_text(e)}"
        self.closed = True
        log.error("%s", self.error)
        try:
            self._f.close()
        except OSError:
            pass

    # ------------------------------------------------------------ records

    def write(self, topic: str, t: float, payload: dict) -> None:
        """Append one record (in the chunk being filled: on disk once that chunk is complete)."""
        if topic not in self._channels:
            raise RetaskError(f"unknown log topic {topic!r}")
        msg = dict(payload)
        msg["t"] = float(t)
        data = json.dumps(msg, default=json_default, allow_nan=False, separators=(",", ":")).encode()
        if topic == "/run":
            self._new_run(float(t))
        self._add(False, topic, self.log_time_ns(t), data)

    def _new_run(self, t: float) -> None:
        """A ``/run`` after other records (a Reset): the run's log times start RUN_GAP_S after the last record
        written, its payloads keep their own task time. Why: every run of a console's log started at the
        same log time, so Foxglove drew them on top of each other (issue 21 §4)."""
        with self._lock:
            if self._last_ns is not None:
                self._t0 = self._last_ns + int(RUN_GAP_S * 1e9) - int(round(t * 1e9))

    def _add(self, raw: bool, topic: str, ns: int, data: bytes) -> None:
        """Append one encoded message to the current part (JSON channel, or ``raw``: one of add_channel's)."""
        with self._lock:
            if self.closed:
                if self.error is not None:
                    self.dropped += 1
                return
            try:
                self._seq += 1
                cid = (self._raw if raw else self._channels)[topic]  # this part's channel ids
                self._w.add_message(channel_id=cid, log_time=ns, data=data, publish_time=ns, sequence=self._seq)
                self.count += 1
                self._last_ns = ns if self._last_ns is None else max(ns, self._last_ns)
                if self.max_bytes is not None and self._f.size >= self.max_bytes:
                    self._rotate()
            except OSError as e:
                self.dropped += 1  # this record may or may not have reached the file
                self._fail(e)

    def sync(self) -> bool:
        """End the chunk in progress, flush and fsync: every record written so far is on disk.

        Returns False (and the log is failed, see ``error``) when that could not be done."""
        with self._lock:
            if self.closed:
                return False
            try:
                self._w.flush()
                self._f.fsync()
                return True
            except OSError as e:
                self._fail(e)
                return False

    def write_durable(self, topic: str, t: float, payload: dict) -> bool:
        """``write`` then ``sync``: the record is on disk when this returns True."""
        self.write(topic, t, payload)
        return self.sync()

    def status(self) -> dict:
        """``{"path", "paths", "records", "dropped", "error"}`` for telemetry and summaries."""
        return {"path": self.current, "paths": list(self.paths), "records": self.count, "dropped": self.dropped,
                "error": self.error}

    def add_channel(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, encoding: str) -> None:
        """A channel beside the JSON ones for messages encoded elsewhere (Foxglove's protobuf scene,
        sim2d/task/foxglove_scene.py); written with :meth:`write_bytes`, skipped by :func:`iter_log`."""
        with self._lock:
            if topic in self._channels or topic in self._raw_specs:
                raise RetaskError(f"log topic {topic!r} exists already")
            self._raw_specs[topic] = (schema_name, schema_encoding, schema, encoding)
            if self.closed:
                return
            sid = self._w.register_schema(name=schema_name, encoding=schema_encoding, data=schema)
            self._raw[topic] = self._w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)

    def log_time_ns(self, t: float) -> int:
        """The MCAP log time of sim time ``t`` (wall clock at the start of the run plus t)."""
        return self._t0 + int(round(float(t) * 1e9))

    def write_bytes(self, topic: str, t: float, data: bytes) -> None:
        """An already-encoded message on a channel made by :meth:`add_channel` (as ``write``: chunked,
        rotated, a failure stops the log and the run goes on)."""
        if topic not in self._raw_specs:
            raise RetaskError(f"unknown log topic {topic!r}")
        self._add(True, topic, self.log_time_ns(t), data)

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            try:
                self._w.finish()
                self._f.fsync()
            except OSError as e:
                self._fail(e)
                return
            self.closed = True
            try:
                self._f.close()
            except OSError:
                pass

    def discard(self) -> None:
        """Close and delete every file of this log (a run that never started leaves no stub behind)."""
        self.close()
        for p in self.paths:
            try:
                os.unlink(p)
            except OSError:
                pass

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------- reading

MAX_RECORD_BYTES = 16 << 20
"""Largest MCAP record (a chunk is one record, compressed) a log may hold; a larger one refuses the log."""
MAX_CHUNK_BYTES = 32 << 20
"""Largest decompressed chunk; decompression stops there (a chunk that claims or inflates to more refuses
the log). The writer's chunks are 32 KiB."""
MAX_MESSAGE_BYTES = 4 << 20
"""Largest message a log may hold (the biggest retask writes is a modification of a 64 KiB spec)."""


@dataclass(frozen=True)
class ChunkRef:
    """Where a group of messages is in a log file: a chunk record at ``offset`` (``count`` = 0), or
    ``count`` messages outside any chunk starting at ``offset``."""

    offset: int
    count: int = 0


def _bad(path: str, where: str, problem: str) -> RetaskError:
    return RetaskError(f"{path}: {where}: {problem}", kind="bad_log")


class LogReader:
    """A run log read by streaming (issue 19 §3): record by record, every record, chunk and message bounded
    (MAX_RECORD_BYTES, MAX_CHUNK_BYTES, MAX_MESSAGE_BYTES) before it is read or inflated. mcap's own record
    parsers read the fields; the framing is walked here so that a size is checked before a single byte of
    the body is read. A file cut short (a crash) ends at its last whole record; anything malformed or over a
    limit is a ``RetaskError`` (kind ``bad_log``) naming the file and the byte offset.

    ``groups()`` walks the data section once (``(ChunkRef, [(topic, log_time_ns, raw bytes)])``); ``read(ref)``
    reads one group again (a chunk's summary index offset, or one ``groups`` gave) for random access."""

    def __init__(self, path: str | Path):
        self.path = str(path)
        self.channels: dict[int, tuple[str, str]] = {}  # id -> (topic, message encoding)
        try:
            self._f = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise RetaskError(f"{self.path}: cannot read the log: {_oserror_text(e)}", kind="bad_log") from None
        if self._f.read(len(MAGIC)) != MAGIC:
            self._f.close()
            raise _bad(self.path, "byte 0", "not a retask run log (not an MCAP file: no MCAP magic)")

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _frame(self, offset: int) -> tuple[int, int] | None:
        """(opcode, length) of the record at ``offset``, or None where the file ends (cut short)."""
        self._f.seek(offset)
        head = self._f.read(9)
        if len(head) < 9:
            return None
        opcode, length = struct.unpack("<BQ", head)
        return opcode, length

    def _body(self, offset: int, opcode: int, length: int) -> bytes | None:
        limit = MAX_RECORD_BYTES if opcode == Opcode.CHUNK else MAX_MESSAGE_BYTES + 1024
        if length > limit:
            what = "chunk" if opcode == Opcode.CHUNK else f"record (opcode {opcode:#x})"
            raise _bad(self.path, f"byte {offset}", f"a {what} of {length} bytes, over the {limit}-byte limit")
        body = self._f.read(length)
        return body if len(body) == length else None

    def groups(self) -> Iterator[tuple[ChunkRef, list[tuple[str, int, bytes]]]]:
        """Every message of the data section in file order, a chunk (or a run of loose messages) at a time."""
        offset = len(MAGIC)
        loose: list[tuple[str, int, bytes]] = []
        loose_at = offset
        while True:
            frame = self._frame(offset)
            if frame is None or frame[0] in (Opcode.DATA_END, Opcode.FOOTER):
                break
            opcode, length = frame
            body = self._body(offset, opcode, length)
            if body is None:
                break  # cut short by a crash: everything before it has been given
            if opcode == Opcode.MESSAGE:
                if not loose:
                    loose_at = offset
                loose.extend(self._message(offset, body))
            else:
                if loose:
                    yield ChunkRef(loose_at, len(loose)), loose
                    loose = []
                if opcode == Opcode.CHANNEL:
                    self._channel(offset, body)
                elif opcode == Opcode.CHUNK:
                    yield ChunkRef(offset), self._chunk(offset, body)
            offset += 9 + length
        if loose:
            yield ChunkRef(loose_at, len(loose)), loose

    def read(self, ref: ChunkRef) -> list[tuple[str, int, bytes]]:
        """The messages of one group again (as ``groups`` gave them)."""
        if ref.count == 0:
            frame = self._frame(ref.offset)
            if frame is None or frame[0] != Opcode.CHUNK:
                raise _bad(self.path, f"byte {ref.offset}", "no chunk there (the file changed?)")
            body = self._body(ref.offset, *frame)
            if body is None:
                raise _bad(self.path, f"byte {ref.offset}", "the chunk is cut short (the file changed?)")
            return self._chunk(ref.offset, body)
        out: list[tuple[str, int, bytes]] = []
        offset = ref.offset
        while len(out) < ref.count:
            frame = self._frame(offset)
            body = None if frame is None else self._body(offset, *frame)
            if body is None:
                raise _bad(self.path, f"byte {offset}", "the message is cut short (the file changed?)")
            if frame[0] == Opcode.MESSAGE:
                out.extend(self._message(offset, body))
            offset += 9 + frame[1]
        return out

    def _channel(self, offset: int, body: bytes) -> None:
        try:
            ch = Channel.read(ReadDataStream(io.BytesIO(body)))
        except (McapError, EOFError, ValueError, struct.error) as e:
            raise _bad(self.path, f"byte {offset}", f"a malformed channel record ({e or type(e).__name__})") from None
        self.channels[ch.id] = (ch.topic, ch.message_encoding)

    def _message(self, offset: int, body: bytes) -> list[tuple[str, int, bytes]]:
        if len(body) < 22:
            raise _bad(self.path, f"byte {offset}", f"a malformed message record ({len(body)} bytes)")
        try:
            m = Message.read(ReadDataStream(io.BytesIO(body)), len(body))
        except (McapError, EOFError, ValueError, struct.error) as e:
            raise _bad(self.path, f"byte {offset}", f"a malformed message record ({e or type(e).__name__})") from None
        if len(m.data) > MAX_MESSAGE_BYTES:
            raise _bad(self.path, f"byte {offset}", f"a message of {len(m.data)} bytes, over the "
                       f"{MAX_MESSAGE_BYTES}-byte limit")
        ch = self.channels.get(m.channel_id)
        if ch is None:
            raise _bad(self.path, f"byte {offset}", f"a message on channel {m.channel_id}, which is not declared")
        return [(ch[0], m.log_time, m.data)] if ch[1] == "json" else []  # not Foxglove's protobuf scene

    def _chunk(self, offset: int, body: bytes) -> list[tuple[str, int, bytes]]:
        where = f"chunk at byte {offset}"
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        except (McapError, EOFError, ValueError, struct.error) as e:
            raise _bad(self.path, where, f"malformed ({e or type(e).__name__})") from None
        if chunk.uncompressed_size > MAX_CHUNK_BYTES:
            raise _bad(self.path, where, f"{chunk.uncompressed_size} bytes uncompressed, over the "
                       f"{MAX_CHUNK_BYTES}-byte limit")
        data = _inflate(chunk, self.path, where)
        out: list[tuple[str, int, bytes]] = []
        pos = 0
        while pos < len(data):
            if pos + 9 > len(data):
                raise _bad(self.path, where, f"a record cut short at byte {pos} of the chunk")
            opcode, length = struct.unpack_from("<BQ", data, pos)
            at = f"{where}, record at byte {pos}"
            if length > len(data) - pos - 9:
                raise _bad(self.path, at, f"{length} bytes, past the chunk's end")
            body = data[pos + 9: pos + 9 + length]
            if opcode == Opcode.CHANNEL:
                self._channel(offset, body)
            elif opcode == Opcode.MESSAGE:
                if length > MAX_MESSAGE_BYTES + 1024:
                    raise _bad(self.path, at, f"a message of {length} bytes, over the {MAX_MESSAGE_BYTES}-byte limit")
                out.extend(self._message(offset, body))
            pos += 9 + length
        return out


def _inflate(chunk: Chunk, path: str, where: str) -> bytes:
    """A chunk's records, decompressed by at most MAX_CHUNK_BYTES (whatever its header claims)."""
    limit = min(chunk.uncompressed_size, MAX_CHUNK_BYTES)
    try:
        if chunk.compression == "zstd":
            reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data))
            parts, n = [], 0
            while n <= limit:
                part = reader.read(min(1 << 20, limit + 1 - n))
                if not part:
                    break
                parts.append(part)
                n += len(part)
            data = b"".join(parts)
        elif chunk.compression == "lz4":
            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=limit + 1)
        elif chunk.compression == "":
            data = chunk.data
        else:
            raise _bad(path, where, f"unknown compression {chunk.compression[:20]!r}")
    except (zstandard.ZstdError, RuntimeError, ValueError, OSError) as e:
        raise _bad(path, where, f"does not decompress ({e})") from None
    if len(data) != chunk.uncompressed_size:
        raise _bad(path, where, f"decompresses to {'more than ' if len(data) > limit else ''}{min(len(data), limit)} "
                   f"bytes, its header says {chunk.uncompressed_size}")
    return data


def decode(path: str, topic: str, ns: int, data: bytes) -> dict:
    """One JSON message as a dict with a finite number ``t``; a ``bad_log`` RetaskError naming the file,
    the topic and the log time otherwise (a ValueError or RecursionError was an ``internal`` error)."""
    where = f"{topic} message at log time {ns}"
    try:
        msg = json.loads(data)
    except RecursionError:
        raise _bad(path, where, "nested too deeply") from None
    except ValueError as e:  # also UnicodeDecodeError
        raise _bad(path, where, f"not JSON ({str(e)[:120]})") from None
    if not isinstance(msg, dict):
        raise _bad(path, where, f"not a JSON object but {type(msg).__name__}")
    t = msg.get("t")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise _bad(path, where, f"no finite number 't' (got {str(t)[:40]!r})")
    return msg


def iter_log(path: str | Path) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time_ns, message) of the JSON channels in file order, streamed (bounded memory); a
    truncated file ends at its last whole record; a malformed or oversized one is a located RetaskError."""
    with LogReader(path) as r:
        for _ref, msgs in r.groups():
            for topic, ns, data in msgs:
                yield topic, ns, decode(r.path, topic, ns, data)


def read_log(path: str | Path) -> dict[str, list[dict]]:
    """``{topic: [message, ...]}`` for a log file (complete or truncated)."""
    out: dict[str, list[dict]] = {topic: [] for topic in SCHEMAS}
    for topic, _ns, msg in iter_log(path):
        out.setdefault(topic, []).append(msg)
    return out
