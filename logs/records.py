"""Low-level access to MCAP records in a buffer (a memory-mapped file or a chunk's records).

The mcap library reads records from a stream; the run-log reader wants to jump straight to
a chunk, a message index or one message by offset and to survive a file cut mid-record, so
these few helpers parse the record layout of the MCAP specification directly. Damaged or
truncated records raise :class:`drivers.errors.BadValue` naming where they are.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode

from drivers.errors import BadValue

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
RECORD_HEAD = struct.Struct("<BQ")  # opcode, body length
MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed CRC
FOOTER_BYTES = RECORD_HEAD.size + 20


@dataclass
class ChunkRef:
    """Where one chunk sits in the file and how to find a channel's messages in it."""

    offset: int
    """File offset of the chunk record (its opcode byte)."""
    length: int
    """Length of the whole record, bytes."""
    message_index: dict[int, int] = field(default_factory=dict)
    """Channel id → file offset of that channel's message-index record after the chunk."""
    damage: str | None = None
    """Why the chunk's records cannot be read (CRC, compression), once a read found out."""
    checked: bool = False
    """True once the chunk's records decompressed and their CRC checked."""


@dataclass
class Damage:
    """A stretch of a log that cannot be read: a damaged chunk, or bytes between whole records."""

    offset: int
    """File offset where it starts."""
    length: int
    """Its length, bytes."""
    reason: str
    """What is wrong, in words."""

    def describe(self) -> str:
        """``"bytes A..B: reason"``."""
        return f"bytes {self.offset}..{self.offset + self.length - 1}: {self.reason}"


@dataclass
class AttachmentRef:
    """One attachment: its name, media type and where its record is."""

    name: str
    media_type: str
    offset: int
    size: int


@dataclass
class RawMessage:
    """One message as stored: channel, sequence, log and publish time (ns) and the JSON bytes."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


def record_body(view: Any, offset: int) -> ReadDataStream:
    opcode, length = RECORD_HEAD.unpack_from(view, offset)
    start = offset + RECORD_HEAD.size
    return ReadDataStream(BytesIO(view[start : start + length]))


def chunk_records(view: Any, ref: ChunkRef, *, check_crc: bool = True) -> bytes:
    """The decompressed records of the chunk at ``ref``.

    Raises:
        BadValue: unknown compression, a chunk that does not decompress, or a CRC mismatch.
    """
    start = ref.offset + RECORD_HEAD.size
    try:
        if view[ref.offset] != Opcode.CHUNK:
            raise ValueError(f"opcode {view[ref.offset]:#04x}")
        _t0, _t1, size, crc = CHUNK_HEAD.unpack_from(view, start)
        pos = start + CHUNK_HEAD.size
        (name_len,) = struct.unpack_from("<I", view, pos)
        compression = bytes(view[pos + 4 : pos + 4 + name_len]).decode()
        pos += 4 + name_len
        (data_len,) = struct.unpack_from("<Q", view, pos)
    except (struct.error, ValueError, IndexError) as exc:
        raise BadValue(f"chunk at byte {ref.offset}", f"an unreadable chunk header ({exc})", "a chunk") from exc
    payload = view[pos + 8 : pos + 8 + data_len]
    try:
        if compression == "zstd":
            data = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(payload)
        elif compression == "":
            data = bytes(payload)
        else:
            raise BadValue(f"chunk at byte {ref.offset}", compression, "zstd, lz4 or no compression")
    except zstandard.ZstdError as exc:
        raise BadValue(f"chunk at byte {ref.offset}", f"undecodable data ({exc})", "a zstd frame") from exc
    if check_crc and crc != 0 and zlib.crc32(data) != crc:
        raise BadValue(f"chunk at byte {ref.offset}", f"CRC {zlib.crc32(data):#010x}", f"CRC {crc:#010x}")
    return data


_DATA_END_BODY = 4


def find_intact_record(view: Any, start: int, end: int) -> int | None:
    """The offset of the first record at or after ``start`` that proves itself whole.

    After damage the record framing cannot be trusted, so a reader looks for where it can be
    again: a chunk whose records decompress to its CRC, an attachment whose CRC checks, or
    the DataEnd record (opcode and length both fixed). A bit pattern that merely looks like
    a record header fails these checks, so the scan never resumes inside garbage.

    Args:
        view: the file's bytes (a memory map).
        start, end: the byte range to search.
    """
    pos = start
    while pos < end:
        hits = [hit for opcode in (Opcode.CHUNK, Opcode.ATTACHMENT, Opcode.DATA_END)
                if (hit := view.find(bytes([opcode]), pos, end)) >= 0]
        if not hits:
            return None
        pos = min(hits)
        if _proves_whole(view, pos, end):
            return pos
        pos += 1
    return None


def _proves_whole(view: Any, pos: int, end: int) -> bool:
    if pos + RECORD_HEAD.size > end:
        return False
    opcode, length = RECORD_HEAD.unpack_from(view, pos)
    record_end = pos + RECORD_HEAD.size + length
    if record_end > end:
        return False
    if opcode == Opcode.DATA_END:
        return length == _DATA_END_BODY
    body = pos + RECORD_HEAD.size
    try:
        if opcode == Opcode.CHUNK:
            (crc,) = struct.unpack_from("<I", view, body + 24)
            (name_len,) = struct.unpack_from("<I", view, body + CHUNK_HEAD.size)
            (data_len,) = struct.unpack_from("<Q", view, body + CHUNK_HEAD.size + 4 + name_len)
            if crc == 0 or CHUNK_HEAD.size + 4 + name_len + 8 + data_len != length:
                return False
            chunk_records(view, ChunkRef(pos, record_end - pos))
            return True
        if opcode == Opcode.ATTACHMENT:
            (crc,) = struct.unpack_from("<I", view, record_end - 4)
            return crc != 0 and zlib.crc32(view[body : record_end - 4]) == crc
    except (struct.error, BadValue):
        return False
    return False


def iter_chunk_messages(records: bytes, channel_id: int | None = None) -> Iterator[RawMessage]:
    """Every message record in a chunk's records, in file order (optionally one channel's).

    Raises:
        BadValue: a record runs past the end of the chunk.
    """
    pos, end = 0, len(records)
    while pos < end:
        if pos + RECORD_HEAD.size > end:
            raise BadValue(f"record at {pos} of a chunk", "a cut record header", "whole records")
        opcode, length = RECORD_HEAD.unpack_from(records, pos)
        body = pos + RECORD_HEAD.size
        if body + length > end or (opcode == Opcode.MESSAGE and length < MESSAGE_HEAD.size):
            raise BadValue(f"record at {pos} of a chunk", f"{length} bytes long", f"at most {end - body}")
        if opcode == Opcode.MESSAGE:
            cid, seq, log_time, publish_time = MESSAGE_HEAD.unpack_from(records, body)
            if channel_id is None or cid == channel_id:
                yield RawMessage(cid, seq, log_time, publish_time, records[body + MESSAGE_HEAD.size : body + length])
        pos = body + length


def iter_records(buffer: bytes) -> Iterator[tuple[int, int, int]]:
    pos, end = 0, len(buffer)
    while pos < end:
        opcode, length = RECORD_HEAD.unpack_from(buffer, pos)
        yield opcode, pos, pos + RECORD_HEAD.size + length
        pos += RECORD_HEAD.size + length


def message_at(records: bytes, offset: int) -> RawMessage:
    if offset + RECORD_HEAD.size + MESSAGE_HEAD.size > len(records) or records[offset] != Opcode.MESSAGE:
        raise BadValue(f"message index entry {offset}", "no message there", "the offset of a message in its chunk")
    _, length = RECORD_HEAD.unpack_from(records, offset)
    body = offset + RECORD_HEAD.size
    cid, seq, log_time, publish_time = MESSAGE_HEAD.unpack_from(records, body)
    return RawMessage(cid, seq, log_time, publish_time, records[body + MESSAGE_HEAD.size : body + length])


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown (opcode {opcode:#04x})"
