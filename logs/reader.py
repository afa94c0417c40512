"""Reading run logs: finished files through their summary, unfinished ones by a linear scan.

A finished file (footer, summary, closing magic) is opened from its summary alone: topic
counts come from the statistics record and one topic's messages are found through the
per-chunk message indexes, so ``bench logs info`` and ``cycles`` never decode the samples.
The summary is trusted only when its CRC checks and its indexes point at the records they
name; otherwise (bytes inserted or removed, a damaged summary) the file is scanned. A file cut
short (a killed run) has no summary either; it is scanned record by record, and the message
indexes the writer leaves after every chunk stand in for the summary's.

Damage does not end the reading: a chunk whose records fail their CRC or do not decompress is
skipped and the reading goes on with the next; where the record framing itself is broken the
scan looks forward for the next record that proves itself whole (a chunk or attachment whose
CRC checks, the DataEnd record). What was skipped is listed in :attr:`RunReader.damage`.

Bad input — a missing, empty or non-MCAP file — raises :class:`drivers.errors.BadValue`.
"""

from __future__ import annotations

import json
import mmap
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

from drivers.errors import BadValue
from logs.records import (
    CHUNK_HEAD,
    FOOTER_BYTES,
    MAGIC,
    RECORD_HEAD,
    AttachmentRef,
    ChunkRef,
    Damage,
    RawMessage,
    chunk_records,
    find_intact_record,
    iter_chunk_messages,
    iter_records,
    message_at,
    opcode_name,
    record_body,
)
from logs.schema import TOPIC_CYCLE, TOPIC_SAMPLE

_OPCODES = frozenset(int(opcode) for opcode in Opcode)
_FOOTER_CRC_SPAN = RECORD_HEAD.size + 16  # the footer's opcode, length and two offsets


def _decode_metadata(record: Metadata) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, text in record.metadata.items():
        try:
            out[key] = json.loads(text)
        except ValueError:  # written by another tool: keep the string
            out[key] = text
    return out


class RunReader:
    """A run log opened for reading.

    Args:
        path: the ``.mcap`` file.

    Raises:
        BadValue: the file is missing, empty, not MCAP, or its start is unreadable.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        """The file read."""
        try:
            handle = open(self.path, "rb")
        except OSError as exc:
            raise BadValue("log file", str(self.path), f"a readable MCAP file ({exc.strerror})") from exc
        with handle:
            self.size = self.path.stat().st_size
            """File size, bytes."""
            if self.size == 0:
                raise BadValue("log file", str(self.path), "an MCAP file (this one is empty)")
            self._view = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        if self.size < len(MAGIC) or self._view[: len(MAGIC)] != MAGIC:
            raise BadValue("log file", str(self.path), "an MCAP file (it does not start with the MCAP magic)")
        self.schemas: dict[int, Schema] = {}
        """Schema id → schema record."""
        self.channels: dict[int, Channel] = {}
        """Channel id → channel record."""
        self.chunks: list[ChunkRef] = []
        """The chunks, in file order."""
        self.attachments: list[AttachmentRef] = []
        """The attachments, in file order."""
        self.metadata: dict[str, dict[str, Any]] = {}
        """Metadata record name → decoded values (``run``, ``result``)."""
        self.metadata_raw: dict[str, dict[str, str]] = {}
        """Metadata record name → the stored strings."""
        self.statistics: Statistics | None = None
        """The summary's statistics record (None when unfinished)."""
        self.finished = False
        """True when the file has its footer and summary."""
        self.scan_stop: str | None = None
        """Why the linear scan stopped early, or None."""
        self.damage: list[Damage] = []
        """What could not be read and was stepped over, in file order (see :meth:`check`)."""
        self.footer: Footer | None = None
        """The footer, when the file ends with one and the closing magic."""
        self.footer_offset: int | None = None
        """File offset of the footer record."""
        self.summary_problem: str | None = None
        """Why a file with a footer could not be opened through its summary, or None."""
        self.header = Header(profile="", library="")
        """The MCAP header record (profile, library); empty when unreadable."""
        self.header_problem: str | None = None
        """Why the header record could not be read, or None."""
        try:
            if self._view[len(MAGIC)] != Opcode.HEADER:
                raise ValueError(f"opcode {self._view[len(MAGIC)]:#04x}")
            self.header = Header.read(record_body(self._view, len(MAGIC)))
        except (IndexError, struct.error, ValueError, McapError) as exc:
            self.header_problem = f"unreadable header record ({exc or type(exc).__name__})"
        if not self._open_summary():
            self._scan()
        self.topics = {channel.topic: cid for cid, channel in self.channels.items()}
        """Topic → channel id."""

    # --- opening ----------------------------------------------------------------------

    def _open_summary(self) -> bool:
        view, size = self._view, self.size
        if size < 2 * len(MAGIC) + FOOTER_BYTES or view[size - len(MAGIC) :] != MAGIC:
            return False
        footer_at = size - len(MAGIC) - FOOTER_BYTES
        try:
            if view[footer_at] != Opcode.FOOTER:
                return False
            footer = Footer.read(record_body(view, footer_at))
            self.footer, self.footer_offset = footer, footer_at
            if not 0 < footer.summary_start < footer_at:
                self.summary_problem = f"the footer points to no summary (summary_start {footer.summary_start})"
                return False
            statistics, schemas, channels, chunk_indexes, metadata_indexes, attachments = None, {}, {}, [], [], []
            pos = footer.summary_start
            while pos < footer_at:
                opcode, length = RECORD_HEAD.unpack_from(view, pos)
                body = record_body(view, pos)
                if opcode == Opcode.SCHEMA:
                    record = Schema.read(body)
                    schemas[record.id] = record
                elif opcode == Opcode.CHANNEL:
                    record = Channel.read(body)
                    channels[record.id] = record
                elif opcode == Opcode.STATISTICS:
                    statistics = Statistics.read(body)
                elif opcode == Opcode.CHUNK_INDEX:
                    chunk_indexes.append(ChunkIndex.read(body))
                elif opcode == Opcode.METADATA_INDEX:
                    metadata_indexes.append(MetadataIndex.read(body))
                elif opcode == Opcode.ATTACHMENT_INDEX:
                    record = AttachmentIndex.read(body)
                    attachments.append(AttachmentRef(record.name, record.media_type, record.offset, record.data_size))
                pos += RECORD_HEAD.size + length
            mismatch = self._summary_mismatch(footer, footer_at, chunk_indexes, metadata_indexes, attachments)
            if mismatch:
                self.summary_problem = f"its summary does not match the file ({mismatch})"
                return False
            metadata = {index.name: Metadata.read(record_body(view, index.offset)) for index in metadata_indexes}
        except (struct.error, ValueError, UnicodeDecodeError, KeyError, McapError) as exc:
            # A damaged summary: fall back to the scan; `verify` says what is wrong.
            self.summary_problem = f"unreadable summary ({exc})"
            return False
        self.schemas, self.channels, self.statistics, self.attachments = schemas, channels, statistics, attachments
        self.chunks = [
            ChunkRef(index.chunk_start_offset, index.chunk_length, dict(index.message_index_offsets))
            for index in sorted(chunk_indexes, key=lambda index: index.chunk_start_offset)
        ]
        self.metadata_raw = {name: record.metadata for name, record in metadata.items()}
        self.metadata = {name: _decode_metadata(record) for name, record in metadata.items()}
        self.finished = True
        return True

    def _summary_mismatch(self, footer: Footer, footer_at: int, chunk_indexes: list[ChunkIndex],
                          metadata_indexes: list[MetadataIndex], attachments: list[AttachmentRef]) -> str | None:
        """Why the summary cannot be trusted to describe this file, or None."""
        view = self._view
        summary = view[footer.summary_start : footer_at + _FOOTER_CRC_SPAN]
        if footer.summary_crc and zlib.crc32(summary) != footer.summary_crc:
            return "summary CRC mismatch"

        def record_at(offset: int, opcode: int, length: int | None = None) -> bool:
            if not 0 < offset <= self.size - RECORD_HEAD.size or view[offset] != opcode:
                return False
            return length is None or RECORD_HEAD.size + RECORD_HEAD.unpack_from(view, offset)[1] == length

        for index in chunk_indexes:
            if not record_at(index.chunk_start_offset, Opcode.CHUNK, index.chunk_length):
                return f"no chunk of {index.chunk_length} bytes at byte {index.chunk_start_offset}"
            for offset in index.message_index_offsets.values():
                if not record_at(offset, Opcode.MESSAGE_INDEX):
                    return f"no message index at byte {offset}"
        for index in metadata_indexes:
            if not record_at(index.offset, Opcode.METADATA):
                return f"no metadata record {index.name!r} at byte {index.offset}"
        for ref in attachments:
            if not record_at(ref.offset, Opcode.ATTACHMENT):
                return f"no attachment {ref.name!r} at byte {ref.offset}"
        return None

    def _scan(self) -> None:
        view, size = self._view, self.size
        pos = len(MAGIC)
        while pos < size:
            if pos + RECORD_HEAD.size > size:
                self._stop(pos, "the file ends inside a record header")
                return
            opcode, length = RECORD_HEAD.unpack_from(view, pos)
            end = pos + RECORD_HEAD.size + length
            if opcode not in _OPCODES or opcode == Opcode.MESSAGE:  # no message lives outside a chunk
                problem = f"no record starts here ({opcode_name(opcode)})"
            elif end > size:
                problem = f"the file ends inside a {opcode_name(opcode)} record"
            else:
                try:
                    self._scan_record(opcode, pos, end)
                except (struct.error, ValueError, UnicodeDecodeError, McapError) as exc:
                    problem = f"unreadable {opcode_name(opcode)} record ({exc or type(exc).__name__})"
                else:
                    if opcode == Opcode.FOOTER:
                        return
                    pos = end
                    continue
            resume = find_intact_record(view, pos + 1, size)
            if resume is None:
                self._stop(pos, problem)
                return
            self.damage.append(Damage(pos, resume - pos, f"{problem}; read on from the next whole record"))
            pos = resume

    def _stop(self, offset: int, reason: str) -> None:
        self.scan_stop = f"{reason} at byte {offset} of {self.size}"
        if self.chunks and self.chunks[-1].offset < offset:
            # The file may end inside the message indexes after the last chunk: read it whole.
            self.chunks[-1].message_index.clear()

    def _scan_record(self, opcode: int, pos: int, end: int) -> None:
        view = self._view
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            self._define(opcode, view, pos)
        elif opcode == Opcode.CHUNK:
            chunk = ChunkRef(pos, end - pos)
            self.chunks.append(chunk)
            records = self._records(chunk)
            if records is not None:
                for inner_opcode, inner_pos, _ in iter_records(records):
                    if inner_opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                        self._define(inner_opcode, records, inner_pos)
        elif opcode == Opcode.MESSAGE_INDEX and self.chunks:
            (channel_id,) = struct.unpack_from("<H", view, pos + RECORD_HEAD.size)
            self.chunks[-1].message_index[channel_id] = pos
        elif opcode == Opcode.METADATA:
            record = Metadata.read(record_body(view, pos))
            self.metadata_raw[record.name] = record.metadata
            self.metadata[record.name] = _decode_metadata(record)
        elif opcode == Opcode.ATTACHMENT:
            record = Attachment.read(record_body(view, pos))
            self.attachments.append(AttachmentRef(record.name, record.media_type, pos, len(record.data)))

    def _define(self, opcode: int, buffer: Any, pos: int) -> None:
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(record_body(buffer, pos))
            self.schemas[schema.id] = schema
        else:
            channel = Channel.read(record_body(buffer, pos))
            self.channels[channel.id] = channel

    # --- reading ----------------------------------------------------------------------

    @property
    def run(self) -> dict[str, Any]:
        """The run description (metadata ``run``), empty if absent."""
        return self.metadata.get("run", {})

    @property
    def result(self) -> dict[str, Any] | None:
        """The run's outcome (metadata ``result``), None for a run that never finished."""
        return self.metadata.get("result")

    @property
    def start_ns(self) -> int | None:
        """Wall-clock ns of t = 0 as the writer recorded it."""
        value = self.run.get("start_ns")
        return int(value) if isinstance(value, (int, float)) else None

    def counts(self) -> dict[str, int]:
        """Topic → number of messages, from the statistics or the message indexes."""
        if self.statistics is not None:
            by_id = self.statistics.channel_message_counts
            return {channel.topic: int(by_id.get(cid, 0)) for cid, channel in self.channels.items()}
        counts = dict.fromkeys(self.channels, 0)
        for chunk in self.chunks:
            if chunk.damage is not None:
                continue
            try:
                indexed = {cid: len(self._index_offsets(offset)) for cid, offset in chunk.message_index.items()}
            except BadValue:  # a damaged message index: count the chunk's own records instead
                indexed = {}
            if indexed:
                for cid, n in indexed.items():
                    counts[cid] = counts.get(cid, 0) + n
            elif (records := self._records(chunk)) is not None:
                for message in iter_chunk_messages(records):
                    counts[message.channel_id] = counts.get(message.channel_id, 0) + 1
        return {self.channels[cid].topic: n for cid, n in counts.items() if cid in self.channels}

    def time_range_ns(self) -> tuple[int, int] | None:
        """First and last message log time, ns (None for a file with no messages)."""
        if self.statistics is not None:
            if self.statistics.message_count == 0:
                return None
            return self.statistics.message_start_time, self.statistics.message_end_time
        times = [self._chunk_times(chunk) for chunk in self.chunks]
        if not times:
            return None
        return min(t[0] for t in times), max(t[1] for t in times)

    def raw(self, topic: str) -> Iterator[RawMessage]:
        """The stored messages of ``topic`` in file order (nothing for an absent topic)."""
        cid = self.topics.get(topic)
        if cid is None:
            return
        for chunk in self.chunks:
            if chunk.message_index and cid not in chunk.message_index:
                continue
            records = self._records(chunk)
            if records is None:
                continue  # listed in `damage`
            if not chunk.message_index:
                yield from iter_chunk_messages(records, cid)
                continue
            try:
                found = [message_at(records, int(offset)) for offset in self._index_offsets(chunk.message_index[cid])]
            except BadValue:  # a damaged message index: the chunk itself says where its messages are
                found = list(iter_chunk_messages(records, cid))
            yield from found

    def check(self) -> list[Damage]:
        """Read every chunk once (decompress, CRC) and return :attr:`damage`, in file order."""
        for chunk in self.chunks:
            if not chunk.checked and chunk.damage is None:
                self._records(chunk)
        return self.damage

    def segments(self) -> Iterator[tuple[int, bytes | None, Damage | None]]:
        """The data section in file order: ``(offset, records, None)`` for each readable chunk,
        ``(offset, None, damage)`` for each damaged chunk or stretch of unreadable bytes."""
        chunk_offsets = {chunk.offset for chunk in self.chunks}
        items: list[ChunkRef | Damage] = [*self.chunks, *(d for d in self.damage if d.offset not in chunk_offsets)]
        for item in sorted(items, key=lambda item: item.offset):
            if isinstance(item, Damage):
                yield item.offset, None, item
            elif (records := self._records(item)) is not None:
                yield item.offset, records, None
            else:
                yield item.offset, None, next(d for d in self.damage if d.offset == item.offset)

    def messages(self, topic: str) -> list[dict[str, Any]]:
        """The decoded messages of ``topic``, in file order.

        Raises:
            BadValue: a message that is not JSON (``bench logs verify`` lists them all).
        """
        raw = list(self.raw(topic))
        try:
            # One parse of a JSON array is about twice as fast as one parse per message.
            return json.loads(b"[" + b",".join(message.data for message in raw) + b"]")
        except ValueError:
            pass
        out = []
        for message in raw:
            try:
                out.append(json.loads(message.data))
            except ValueError as exc:
                raise BadValue(f"{topic} message #{message.sequence}", f"undecodable JSON ({exc})", "JSON") from exc
        return out

    def cycles(self) -> list[dict[str, Any]]:
        """The per-cycle summaries, ordered by cycle number."""
        return sorted(self.messages(TOPIC_CYCLE), key=lambda message: message.get("cycle", -1))

    def samples(self, cycle: int | None = None) -> dict[str, np.ndarray]:
        """The samples as columns (``cycle``, ``tick``, ``t``, ``command`` (n, axes), …).

        Args:
            cycle: only this cycle's samples; all when None.
        """
        messages = self.messages(TOPIC_SAMPLE)
        if cycle is not None:
            messages = [message for message in messages if message.get("cycle") == cycle]
        return columns(messages)

    @property
    def buffer(self) -> mmap.mmap:
        """The whole file, memory-mapped read-only."""
        return self._view

    def attachment(self, ref: AttachmentRef) -> Attachment:
        """One attachment record: name, media type, times and data.

        Raises:
            BadValue: the record is damaged.
        """
        try:
            return Attachment.read(record_body(self._view, ref.offset))
        except (struct.error, ValueError, UnicodeDecodeError, McapError) as exc:
            raise BadValue(f"attachment {ref.name!r}", f"an unreadable record ({exc})", "an attachment") from exc

    def close(self) -> None:
        """Release the file mapping."""
        self._view.close()

    def __enter__(self) -> RunReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- internals --------------------------------------------------------------------

    def _records(self, chunk: ChunkRef) -> bytes | None:
        """The chunk's decompressed records, or None (and an entry in `damage`) when damaged."""
        if chunk.damage is not None:
            return None
        try:
            records = chunk_records(self._view, chunk)
        except BadValue as exc:
            chunk.damage = str(exc)
            self.damage.append(Damage(chunk.offset, chunk.length, f"damaged chunk ({exc})"))
            self.damage.sort(key=lambda d: d.offset)
            return None
        chunk.checked = True
        return records

    def _index_offsets(self, offset: int) -> np.ndarray:
        """Offsets within the chunk's records of one channel's messages (its message index)."""
        view = self._view
        body = offset + RECORD_HEAD.size
        if body + 6 > len(view) or view[offset] != Opcode.MESSAGE_INDEX:
            raise BadValue(f"message index at byte {offset}", "another record", "a message index")
        (pairs_bytes,) = struct.unpack_from("<I", view, body + 2)
        start = body + 6
        if pairs_bytes % 16 or start + pairs_bytes > len(view):
            raise BadValue(f"message index at byte {offset}", f"{pairs_bytes} bytes of entries", "whole entries")
        return np.frombuffer(view[start : start + pairs_bytes], dtype="<u8").reshape(-1, 2)[:, 1]

    def _chunk_times(self, chunk: ChunkRef) -> tuple[int, int]:
        start, end, _, _ = CHUNK_HEAD.unpack_from(self._view, chunk.offset + RECORD_HEAD.size)
        return start, end


def columns(messages: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Messages as numpy columns: one array per field present in every message.

    Numbers become 1-D arrays (int64 when every value is an integer), equal-length number
    lists 2-D arrays (message × item), strings object arrays; fields that are missing
    somewhere, ragged, nested or null are left out.

    Args:
        messages: decoded messages of one topic.
    """
    if not messages:
        return {}
    keys = [key for key in messages[0] if all(key in message for message in messages)]
    out: dict[str, np.ndarray] = {}
    for key in keys:
        values = [message[key] for message in messages]
        if isinstance(values[0], dict):
            continue
        try:
            array = np.asarray(values)
        except ValueError:
            continue  # ragged
        if array.dtype.kind in "iufb":
            out[key] = array.astype(np.int64) if array.dtype.kind in "ib" else array
        elif array.dtype.kind == "U" and array.ndim == 1:
            out[key] = array.astype(object)
    return out
