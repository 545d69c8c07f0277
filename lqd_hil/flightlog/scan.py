"""Sequential, damage-tolerant scan of an MCAP file.

The ``mcap`` package's readers stop at the first bad byte. A flight log cut short by a crash, or
with bytes corrupted on an SD card, should instead be read up to the damage, the damage reported
by byte offset, and reading resumed at the next intact record. This module does that: it walks
the top-level records, checks every record's structure (and each chunk's CRC), and after a bad
record searches forward for the next offset where a record parses and is followed by another
(or a chunk whose CRC matches).
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from io import BytesIO
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])

# A record starts with an opcode byte and a little-endian u64 length; any real record is shorter
# than 4 GiB, so the top four length bytes are zero. This pattern pre-filters resync candidates.
_CANDIDATE = re.compile(rb"[\x01-\x0f][\x00-\xff]{4}\x00\x00\x00\x00", re.DOTALL)

_READERS: dict[int, Callable[[ReadDataStream, int], Any]] = {
    Opcode.HEADER: lambda s, n: Header.read(s),
    Opcode.FOOTER: lambda s, n: Footer.read(s),
    Opcode.SCHEMA: lambda s, n: Schema.read(s),
    Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: lambda s, n: Message.read(s, n),
    Opcode.CHUNK: lambda s, n: Chunk.read(s),
    Opcode.MESSAGE_INDEX: lambda s, n: MessageIndex.read(s),
    Opcode.CHUNK_INDEX: lambda s, n: ChunkIndex.read(s),
    Opcode.ATTACHMENT: lambda s, n: Attachment.read(s),
    Opcode.ATTACHMENT_INDEX: lambda s, n: AttachmentIndex.read(s),
    Opcode.STATISTICS: lambda s, n: Statistics.read(s),
    Opcode.METADATA: lambda s, n: Metadata.read(s),
    Opcode.METADATA_INDEX: lambda s, n: MetadataIndex.read(s),
    Opcode.SUMMARY_OFFSET: lambda s, n: SummaryOffset.read(s),
    Opcode.DATA_END: lambda s, n: DataEnd.read(s),
}


@dataclass(frozen=True, slots=True)
class Damage:
    """A damaged region of a log file.

    ``kind`` is ``corrupt`` (bytes that do not form valid records, skipped), ``truncated`` (the
    file ends inside a record), ``unfinalised`` (the file ends cleanly but the writer never closed
    it: no summary or footer) or ``bad_message`` (an intact record whose content did not decode).
    """

    offset: int
    length: int
    kind: str
    message: str


class _Bad(Exception):
    def __init__(self, reason: str, truncated: bool = False) -> None:
        super().__init__(reason)
        self.truncated = truncated


@dataclass(frozen=True, slots=True)
class ScannedMessage:
    offset: int
    """File offset of the record holding the message (the chunk, for chunked messages)."""
    message: Message


def _parse(buf: Any, pos: int, end: int) -> tuple[Any, int]:
    """Parse the record at ``pos``; return (record, next offset) or raise :class:`_Bad`."""
    if pos + 9 > end:
        raise _Bad(f"{end - pos} bytes left, too few for a record header", truncated=True)
    opcode = buf[pos]
    reader = _READERS.get(opcode)
    if reader is None:
        raise _Bad(f"unknown record opcode 0x{opcode:02x}")
    length = int.from_bytes(buf[pos + 1 : pos + 9], "little")
    body_end = pos + 9 + length
    if body_end > end:
        raise _Bad(f"{Opcode(opcode).name} record of {length} bytes runs past the end of the file",
                   truncated=True)
    stream = ReadDataStream(BytesIO(buf[pos + 9 : body_end]))
    try:
        record = reader(stream, length)
    except Exception as exc:
        raise _Bad(f"{Opcode(opcode).name} record does not parse ({exc!r})") from None
    if stream.count != length:
        raise _Bad(f"{Opcode(opcode).name} record length {length} does not match its content "
                   f"({stream.count} bytes)")
    if isinstance(record, Chunk):
        _check_chunk(record)
    return record, body_end


def _chunk_bytes(chunk: Chunk) -> bytes:
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    else:
        raise _Bad(f"chunk compression {chunk.compression!r} is not zstd, lz4 or none")
    return bytes(data)


def _check_chunk(chunk: Chunk) -> None:
    try:
        data = _chunk_bytes(chunk)
    except _Bad:
        raise
    except Exception as exc:
        raise _Bad(f"chunk does not decompress ({exc!r})") from None
    if len(data) != chunk.uncompressed_size:
        raise _Bad(f"chunk decompresses to {len(data)} bytes, header says "
                   f"{chunk.uncompressed_size}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Bad("chunk CRC does not match its content")
    chunk.data = data  # keep the decompressed bytes for the caller
    chunk.compression = ""


# Records that lqd-hil writes only inside chunks (and, for schemas and channels, repeated in the
# summary). Inside an uncompressed chunk they look like top-level records, so they are never
# accepted as resynchronisation points: resuming there could accept a message from the damaged
# chunk itself, whose CRC failed.
_NOT_RESYNC = frozenset((Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL))


def _resync(buf: Any, start: int, end: int) -> int | None:
    """Offset of the next plausible top-level record at or after ``start``, or None."""
    pos = start
    while True:
        m = _CANDIDATE.search(buf, pos, end)
        if m is None:
            return None
        cand = m.start()
        if buf[cand] in _NOT_RESYNC:
            pos = cand + 1
            continue
        try:
            record, nxt = _parse(buf, cand, end)
            if not isinstance(record, Chunk) and nxt < end:
                # weakly checked record: require the next one to parse too
                _parse(buf, nxt, end)
            return cand
        except _Bad:
            pos = cand + 1


def _inner_records(chunk: Chunk) -> Iterator[Any]:
    data = chunk.data
    pos, end = 0, len(data)
    while pos < end:
        record, pos = _parse(data, pos, end)
        if not isinstance(record, Schema | Channel | Message):
            raise _Bad(f"{type(record).__name__} record inside a chunk")
        yield record


def scan(buf: Any, on_damage: Callable[[Damage], None]) -> Iterator[tuple[int, Any]]:
    """Yield ``(offset, record)`` for every intact record of the MCAP bytes ``buf``.

    Chunks are expanded: their schemas, channels and messages are yielded with the chunk's
    offset. Damaged regions are reported through ``on_damage`` and skipped. Stops at the footer.
    """
    end = len(buf)
    if end < len(MAGIC) or bytes(buf[: len(MAGIC)]) != MAGIC:
        raise ValueError("not an MCAP file (bad magic)")
    pos = len(MAGIC)
    while pos < end:
        try:
            record, nxt = _parse(buf, pos, end)
        except _Bad as bad:
            found = _resync(buf, pos + 1, end)
            if found is None:
                kind = "truncated" if bad.truncated else "corrupt"
                on_damage(Damage(pos, end - pos, kind,
                                 f"{kind} at byte offset {pos}: {bad}; the {end - pos} bytes "
                                 "to the end of the file were not read"))
                return
            on_damage(Damage(pos, found - pos, "corrupt",
                             f"corrupt at byte offset {pos}: {bad}; skipped {found - pos} bytes, "
                             f"resumed at offset {found}"))
            pos = found
            continue
        if isinstance(record, Chunk):
            try:
                for inner in _inner_records(record):
                    yield pos, inner
            except _Bad as bad:
                on_damage(Damage(pos, nxt - pos, "corrupt",
                                 f"corrupt chunk content at byte offset {pos}: {bad}"))
        else:
            yield pos, record
        if isinstance(record, Footer):
            return
        pos = nxt
    on_damage(Damage(end, 0, "unfinalised",
                     f"log not finalised: no footer (the writer did not close it); read up to "
                     f"byte offset {end}"))
