"""The MCAP writer's chunk indexes kept in a temporary file while a log is written, not in memory.

`mcap.writer.Writer` keeps one ``ChunkIndex`` object per finished chunk in a list until
``finish`` writes them to the summary. A run log finishes a chunk at every cycle (crash
safety, SPEC §9: a killed run keeps every completed cycle), so that list grows by one object
— about 0.5 kB of Python objects with its dict and ints — per cycle, as long as the run lasts:
the soak's memory growth of ~0.75 kB per cycle with no plateau (issue 24) was mostly this.
`SpilledChunkIndexes` takes the list's place: each index is serialised as it is appended
(the same bytes the summary will hold, ~120 B) to an anonymous temporary file, and read back
one record at a time when the summary is written.
"""

from __future__ import annotations

import struct
import tempfile
from collections.abc import Iterator

from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex
from mcap.writer import Writer

_HEADER = struct.Struct("<BQ")
"""An MCAP record's opcode and content length."""


class _SerialisedRecord:
    """One record's bytes, written as they are where the writer asks a record to write itself."""

    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data

    def write(self, builder: RecordBuilder) -> None:
        builder.write(self.data)


class SpilledChunkIndexes:
    """The list of chunk indexes an `mcap.writer.Writer` keeps, on disk: ``append``, ``len`` and iteration."""

    def __init__(self) -> None:
        self._file = tempfile.TemporaryFile()  # unlinked at once: nothing is left behind, even on a crash
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        """Serialise ``index`` to the file."""
        builder = RecordBuilder()
        index.write(builder)
        self._file.write(builder.end())
        self._count += 1

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[_SerialisedRecord]:
        """Each index in order, as a record that writes its bytes (the writer calls ``write(builder)``)."""
        self._file.flush()
        self._file.seek(0)
        try:
            while header := self._file.read(_HEADER.size):
                _, length = _HEADER.unpack(header)
                yield _SerialisedRecord(header + self._file.read(length))
        finally:
            self._file.seek(0, 2)  # later appends go to the end again

    def close(self) -> None:
        """Delete the file (after the writer has finished)."""
        self._file.close()


def spill_chunk_indexes(writer: Writer) -> SpilledChunkIndexes | None:
    """Make ``writer`` keep its chunk indexes in a `SpilledChunkIndexes`; returns it, or None if this mcap differs.

    Call before the first chunk is finished. The list is a private attribute of the writer
    (mcap 1.x): with a version that names it otherwise, nothing changes and the indexes stay
    in memory, as before.
    """
    attribute = "_Writer__chunk_indices"
    current = getattr(writer, attribute, None)
    if not isinstance(current, list) or current:
        return None
    spilled = SpilledChunkIndexes()
    setattr(writer, attribute, spilled)
    return spilled
