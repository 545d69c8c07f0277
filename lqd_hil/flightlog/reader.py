"""Flight-log reader: :meth:`FlightLog.open` loads config, meta, ticks, events, MAVLink, result.

A finalised log (closed by :meth:`FlightLogWriter.close`) is read through its summary: the chunk
index says where every chunk is, so a damaged chunk is reported by offset and the others are
still read. A log without a valid summary (the writer was killed, the file was truncated, or the
summary itself is damaged) is scanned record by record from the start, skipping damaged bytes and
resuming at the next intact record. Every damaged region becomes a :class:`Damage` in
``FlightLog.damage`` and a :class:`FlightLogDamageWarning` naming its byte offset.
"""

from __future__ import annotations

import base64
import binascii
import json
import mmap
import os
import warnings
import zlib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
)

from .channels import (
    CHANNEL_VERSION_KEY,
    LIBRARY_PREFIX,
    META_NAME,
    RESULT_NAME,
    TOPIC_CONFIG,
    TOPIC_EVENTS,
    TOPIC_IMAGE,
    TOPIC_MAVLINK,
    TOPIC_TICK,
    channel_defs,
)
from .errors import (
    FlightLogDamageWarning,
    FlightLogReadError,
    NotAFlightLogError,
    UnsupportedSchemaVersionError,
)
from .record import SCHEMA_VERSION, Event, RecordError, TickRecord
from .scan import MAGIC, Damage, _Bad, _inner_records, _parse, scan

_FOOTER_RECORD_SIZE = 1 + 8 + 8 + 8 + 4
_LQD_TOPICS = frozenset(c.topic for c in channel_defs())

__all__ = [
    "ChannelInfo",
    "Damage",
    "FlightLog",
    "LoggedFrame",
    "LoggedResult",
    "MavlinkPacket",
]


@dataclass(frozen=True, slots=True)
class LoggedFrame:
    """A recorded camera frame: capture time (run clock), vision frame id, JPEG bytes."""

    t_s: float
    frame_id: int
    format: str
    data: bytes


@dataclass(frozen=True, slots=True)
class MavlinkPacket:
    """A raw MAVLink packet: run-clock and wall time, direction (rx/tx), bytes."""

    t_s: float
    t_wall_s: float
    direction: str
    data: bytes


@dataclass(frozen=True, slots=True)
class LoggedResult:
    """The result record written at close: result code, reason and the writer's counters."""

    code: str
    reason: str
    counters: Mapping[str, str]


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """One MCAP channel: topic, schema, encodings and the number of messages read from it."""

    id: int
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    message_count: int
    metadata: Mapping[str, str]


def _check_version(path: str, value: str | None) -> None:
    """Logs of this schema version and of every earlier one read (later versions only add
    optional fields); a newer or unknown version does not."""
    if value is not None and value not in {str(v) for v in range(1, SCHEMA_VERSION + 1)}:
        raise UnsupportedSchemaVersionError(path, value, SCHEMA_VERSION)


class _Collector:
    """Turns MCAP records (from either read path) into the FlightLog's contents."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.library: str | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] = {}
        self.meta: dict[str, str] | None = None
        self.result: LoggedResult | None = None
        self.config: dict[str, Any] | None = None
        self.ticks: list[TickRecord] = []
        self.events: list[Event] = []
        self.mavlink: list[MavlinkPacket] = []
        self.damage: list[Damage] = []

    def record(self, offset: int, rec: Any) -> None:
        if isinstance(rec, Message):
            self.message(offset, rec)
        elif isinstance(rec, Channel):
            self.channel(rec)
        elif isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.metadata(rec)
        elif isinstance(rec, Header):
            self.library = rec.library

    def channel(self, ch: Channel) -> None:
        if ch.topic in _LQD_TOPICS:
            _check_version(self.path, ch.metadata.get(CHANNEL_VERSION_KEY))
        self.channels[ch.id] = ch

    def metadata(self, md: Metadata) -> None:
        if md.name == META_NAME:
            _check_version(self.path, md.metadata.get(CHANNEL_VERSION_KEY, "missing"))
            self.meta = dict(md.metadata)
        elif md.name == RESULT_NAME:
            counters = {k: v for k, v in md.metadata.items() if k not in ("code", "reason")}
            self.result = LoggedResult(md.metadata.get("code", "unknown"),
                                    md.metadata.get("reason", ""), counters)

    def topic(self, channel_id: int) -> str | None:
        ch = self.channels.get(channel_id)
        if ch is not None:
            return ch.topic
        # The channel records live in the first chunk; if it was lost, fall back to the fixed
        # registration order of the lqd-hil writer.
        if self.library is not None and self.library.startswith(LIBRARY_PREFIX):
            defs = channel_defs()
            if 1 <= channel_id <= len(defs):
                d = defs[channel_id - 1]
                self.schemas.setdefault(channel_id, Schema(
                    id=channel_id, data=d.schema_bytes(), encoding="jsonschema",
                    name=d.schema_name))
                self.channels[channel_id] = Channel(
                    id=channel_id, topic=d.topic, message_encoding="json", schema_id=channel_id,
                    metadata={"recovered": "by the writer's fixed channel order"})
                return d.topic
        return None

    def message(self, offset: int, msg: Message) -> None:
        topic = self.topic(msg.channel_id)
        self.counts[msg.channel_id] = self.counts.get(msg.channel_id, 0) + 1
        if topic is None or topic == TOPIC_IMAGE:  # frames are read lazily by frames()
            return
        try:
            obj = json.loads(msg.data)
            if topic == TOPIC_TICK:
                self.ticks.append(TickRecord.from_dict(obj))
            elif topic == TOPIC_EVENTS:
                self.events.append(Event.from_dict(obj))
            elif topic == TOPIC_MAVLINK:
                self.mavlink.append(MavlinkPacket(
                    float(obj["t_s"]), float(obj["t_wall_s"]), str(obj["direction"]),
                    base64.b64decode(obj["data"], validate=True)))
            elif topic == TOPIC_CONFIG:
                if not isinstance(obj, dict):
                    raise RecordError("config message is not a JSON object")
                if self.config is None:
                    self.config = obj
        except (ValueError, KeyError, TypeError, binascii.Error) as exc:
            self.damage.append(Damage(offset, 0, "bad_message",
                                      f"undecodable {topic} message in the record at byte offset "
                                      f"{offset}: {exc}"))


def _decode_frame(msg: Message, obj: Mapping[str, Any]) -> LoggedFrame:
    ts = obj["timestamp"]
    return LoggedFrame(int(ts["sec"]) + int(ts["nsec"]) * 1e-9, msg.sequence, str(obj["format"]),
                 base64.b64decode(obj["data"], validate=True))


@dataclass(frozen=True, slots=True)
class _Summary:
    footer_offset: int
    chunk_indexes: list[ChunkIndex]
    metadata_offsets: list[int]
    channels: list[Channel]
    schemas: list[Schema]


def _read_summary(buf: Any) -> _Summary | None:
    """Parse footer and summary; None when absent or damaged (then the file is scanned)."""
    end = len(buf)
    footer_at = end - len(MAGIC) - _FOOTER_RECORD_SIZE
    if footer_at < len(MAGIC) or bytes(buf[end - len(MAGIC):]) != MAGIC:
        return None
    try:
        footer, _ = _parse(buf, footer_at, end - len(MAGIC))
    except _Bad:
        return None
    if not isinstance(footer, Footer) or not (len(MAGIC) < footer.summary_start < footer_at):
        return None
    if footer.summary_crc != 0:
        crc = zlib.crc32(buf[footer.summary_start : footer_at + 1 + 8 + 8 + 8])
        if crc != footer.summary_crc:
            return None
    pos = footer.summary_start
    out = _Summary(footer_at, [], [], [], [])
    try:
        while pos < footer_at:
            rec, pos = _parse(buf, pos, footer_at)
            if isinstance(rec, ChunkIndex):
                out.chunk_indexes.append(rec)
            elif isinstance(rec, Channel):
                out.channels.append(rec)
            elif isinstance(rec, Schema):
                out.schemas.append(rec)
            elif isinstance(rec, MetadataIndex):
                out.metadata_offsets.append(rec.offset)
    except _Bad:
        return None
    if not out.chunk_indexes:
        return None
    return out


def _iter_indexed(buf: Any, summary: _Summary, on_damage: Callable[[Damage], None],
                  topic_ids: set[int] | None = None) -> Iterator[tuple[int, Any]]:
    """Yield ``(offset, record)`` through the summary's indexes; a bad chunk is reported and
    skipped. With ``topic_ids``, only chunks holding messages of those channels are read."""
    try:
        header, _ = _parse(buf, len(MAGIC), len(buf))
        yield len(MAGIC), header
    except _Bad as bad:
        on_damage(Damage(len(MAGIC), 0, "corrupt",
                         f"corrupt header at byte offset {len(MAGIC)}: {bad}"))
    for s in summary.schemas:
        yield summary.footer_offset, s
    for ch in summary.channels:
        yield summary.footer_offset, ch
    for off in summary.metadata_offsets:
        try:
            md, _ = _parse(buf, off, summary.footer_offset)
        except _Bad as bad:
            on_damage(Damage(off, 0, "corrupt",
                             f"corrupt metadata record at byte offset {off}: {bad}"))
            continue
        yield off, md
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if topic_ids is not None and not topic_ids & set(ci.message_index_offsets):
            continue
        off = ci.chunk_start_offset
        try:
            chunk, _ = _parse(buf, off, off + ci.chunk_length)
            if not isinstance(chunk, Chunk):
                raise _Bad(f"expected a chunk, found {type(chunk).__name__}")
            inner = list(_inner_records(chunk))
        except _Bad as bad:
            on_damage(Damage(off, ci.chunk_length, "corrupt",
                             f"corrupt chunk at byte offset {off} ({ci.chunk_length} bytes, "
                             f"messages at t = {ci.message_start_time / 1e9:.3f}.."
                             f"{ci.message_end_time / 1e9:.3f} s lost): {bad}"))
            continue
        for rec in inner:
            yield off, rec


@contextmanager
def _records(path: str, damage: list[Damage],
             only_topic: str | None = None) -> Iterator[tuple[bool, Iterator[tuple[int, Any]]]]:
    """Open ``path`` and give (finalised, iterator of (offset, record)); damage is appended to
    ``damage`` as it is met. With ``only_topic``, a finalised file skips the other chunks."""
    try:
        size = os.path.getsize(path)
    except OSError as exc:
        raise FlightLogReadError(f"cannot open flight log {path}: {exc.strerror}") from exc
    if size < len(MAGIC):
        raise NotAFlightLogError(f"{path}: not an MCAP flight log ({size} bytes, no MCAP magic)")
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise FlightLogReadError(f"cannot open flight log {path}: {exc.strerror}") from exc
    with f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if bytes(buf[: len(MAGIC)]) != MAGIC:
            raise NotAFlightLogError(f"{path}: not an MCAP file (bad magic bytes at offset 0)")
        summary = _read_summary(buf)
        if summary is not None:
            ids = None
            if only_topic is not None:
                ids = {c.id for c in summary.channels if c.topic == only_topic}
            yield True, _iter_indexed(buf, summary, damage.append, ids)
        else:
            yield False, scan(buf, damage.append)


def _load(path: str) -> tuple[_Collector, bool]:
    """Read ``path`` (camera frames excepted) into a collector; returns (collector, finalised)."""
    col = _Collector(path)
    with _records(path, col.damage) as (finalised, records):
        for offset, rec in records:
            col.record(offset, rec)
    if col.meta is None and not any(c.topic == TOPIC_TICK for c in col.channels.values()) \
            and not (col.library or "").startswith(LIBRARY_PREFIX):
        why = f"; the file is damaged: {col.damage[0].message}" if col.damage else ""
        raise NotAFlightLogError(
            f"{path}: an MCAP file, but not an lqd-hil flight log (no {META_NAME} metadata, no "
            f"{TOPIC_TICK} channel){why}")
    if col.meta is None:
        col.damage.append(Damage(0, 0, "bad_message",
                                 f"{META_NAME} metadata record missing: versions unknown"))
    return col, finalised


class FlightLog:
    """A flight log read into memory (camera frames excepted: see :meth:`frames`).

    Attributes: ``path``, ``config`` (dict, None if lost), ``meta`` (str -> str: versions and
    the writer's meta), ``ticks`` (list of :class:`TickRecord`), ``events`` (list of
    :class:`Event`), ``mavlink`` (list of :class:`MavlinkPacket`), ``result`` (:class:`LoggedResult`
    or None when the run did not close its log), ``channels`` (list of :class:`ChannelInfo`),
    ``damage`` (list of :class:`Damage`), ``finalised`` (the file has a valid summary),
    ``library`` (writer identification from the MCAP header).
    """

    def __init__(self, path: str, col: _Collector, finalised: bool) -> None:
        self.path = path
        self.library = col.library
        self.config = col.config
        self.meta: dict[str, str] = col.meta or {}
        self.ticks = col.ticks
        self.events = col.events
        self.mavlink = col.mavlink
        self.result = col.result
        self.damage = col.damage
        self.finalised = finalised
        self.channels = [
            ChannelInfo(
                id=ch.id, topic=ch.topic,
                schema_name=col.schemas[ch.schema_id].name if ch.schema_id in col.schemas else "",
                schema_encoding=(col.schemas[ch.schema_id].encoding
                                 if ch.schema_id in col.schemas else ""),
                message_encoding=ch.message_encoding,
                message_count=col.counts.get(ch.id, 0),
                metadata=dict(ch.metadata),
            )
            for ch in sorted(col.channels.values(), key=lambda c: c.id)
        ]
        self.frame_count = sum(c.message_count for c in self.channels if c.topic == TOPIC_IMAGE)

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, warn: bool = True) -> FlightLog:
        """Read a flight log.

        Raises :class:`NotAFlightLogError` for a file that is not an lqd-hil MCAP log,
        :class:`UnsupportedSchemaVersionError` for a log of another schema version and
        :class:`FlightLogReadError` when the file cannot be opened. Damage does not raise: it is
        listed in ``damage`` and, with ``warn``, emitted as :class:`FlightLogDamageWarning`.
        """
        p = os.fspath(path)
        col, finalised = _load(p)
        log = cls(p, col, finalised)
        if warn:
            for d in log.damage:
                warnings.warn(f"{p}: {d.message}", FlightLogDamageWarning, stacklevel=2)
        return log

    def frames(self) -> Iterator[LoggedFrame]:
        """Iterate the recorded camera frames, one at a time (frames are not kept in memory).

        Re-reads the file; on a finalised log only the chunks holding frames are read. Damage is
        not reported again (see ``damage``); an undecodable frame is skipped."""
        col = _Collector(self.path)
        with _records(self.path, [], only_topic=TOPIC_IMAGE) as (_finalised, records):
            for _offset, rec in records:
                if not isinstance(rec, Message):
                    col.record(_offset, rec)
                elif col.topic(rec.channel_id) == TOPIC_IMAGE:
                    try:
                        yield _decode_frame(rec, json.loads(rec.data))
                    except (ValueError, KeyError, TypeError, binascii.Error):
                        continue

    @property
    def missing_seqs(self) -> list[tuple[int, int]]:
        """Gaps in the tick sequence as inclusive ``(first, last)`` seq ranges: ticks lost to
        damage or dropped on queue overflow (before the first read tick: from 0). Replay of a log
        with gaps cannot be bit-exact across them."""
        gaps: list[tuple[int, int]] = []
        expected = 0
        for t in self.ticks:
            if t.seq > expected:
                gaps.append((expected, t.seq - 1))
            expected = max(expected, t.seq + 1)
        return gaps

    @property
    def schema_version(self) -> int:
        return int(self.meta.get(CHANNEL_VERSION_KEY, SCHEMA_VERSION))

    @property
    def duration_s(self) -> float:
        """Run-clock time from the first to the last tick, s (0 with fewer than two ticks)."""
        return self.ticks[-1].t_s - self.ticks[0].t_s if len(self.ticks) > 1 else 0.0

