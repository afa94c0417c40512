"""A run log's chunk indexes wait in a temporary file, not in memory (issue 24: memory flat over long runs).

The writer finishes a chunk every cycle; mcap's `Writer` kept one `ChunkIndex` object per
chunk until the end. `logs.chunk_indexes` moves them to disk; the file written must be the
same, byte for byte, as one written with the indexes in memory.
"""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

import logs.writer
from logs.chunk_indexes import SpilledChunkIndexes
from logs.reader import RunReader
from logs.writer import RunLog

CYCLES = 300


def _write(path: Path) -> RunLog:
    log = RunLog(path, run={"procedure": "play", "rig": "demo"}, start_ns=1_700_000_000_000_000_000)
    for cycle in range(CYCLES):
        for row in range(3):
            tick = 3 * cycle + row + 1
            log.sample({"cycle": cycle, "tick": tick, "t": tick * 0.01, "command": [2048, 2048],
                        "response": [2040 + row, 2050]})
        log.cycle({"cycle": cycle, "t": (3 * cycle + 3) * 0.01, "ticks": 3, "verdict": "ok"})
    log.close(result={"verdict": "ok", "cycles": CYCLES})
    return log


def test_every_cycle_chunk_index_is_spilled_and_the_file_is_unchanged(tmp_path, monkeypatch):
    spilled = _write(tmp_path / "spilled.mcap")
    assert isinstance(spilled._chunk_indexes, SpilledChunkIndexes)
    assert spilled._mcap._Writer__chunk_indices is spilled._chunk_indexes  # the writer's list is the file
    assert len(spilled._chunk_indexes) >= CYCLES  # one chunk a cycle at least: nothing of it in memory

    monkeypatch.setattr(logs.writer, "spill_chunk_indexes", lambda writer: None)
    in_memory = _write(tmp_path / "in_memory.mcap")
    assert isinstance(in_memory._mcap._Writer__chunk_indices, list)
    assert (tmp_path / "spilled.mcap").read_bytes() == (tmp_path / "in_memory.mcap").read_bytes()

    with open(tmp_path / "spilled.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.chunk_indexes) == len(spilled._chunk_indexes)
    with RunReader(tmp_path / "spilled.mcap") as reader:
        assert [c["cycle"] for c in reader.cycles()] == list(range(CYCLES))
        assert len(reader.samples()["tick"]) == 3 * CYCLES
