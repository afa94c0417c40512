"""``bench logs verify``: is this run log whole, intact and consistent?

Checks, each adding a plain-language problem to the report when it fails:

- **finished** — footer, summary and closing magic present (a killed run has none: recover it);
- **CRC** — the data-section CRC of the DataEnd record, the summary CRC of the footer, every
  chunk's CRC of its uncompressed records, every attachment's CRC;
- **schema** — every message is JSON and valid against its channel's JSON Schema;
- **ticks** — within a cycle sample ticks rise strictly and lie in the cycle's
  ``first_tick + 1 .. first_tick + ticks`` (the runner's convention: the frame sent at the
  cycle's first tick is answered by the scan of the next); ticks may be missing only from a cycle that
  reports faults (a lost frame or a MUX slip is never logged as data, and one lost-frame
  fault can stand for several scans) or was aborted, so a gap nothing accounts for is a
  problem; cycles do not overlap;
- **cycles** — cycle numbers are 0..N-1, each once, with N the ``result`` metadata's
  ``cycles_logged`` (the summaries an interrupted run's writer saw into the file, see
  :mod:`logs.writer`), else its ``cycles_attempted`` (spoiled, repeated cycles included),
  else its ``cycles``; a recovered log's ``lost_cycles`` are declared missing and must be
  absent; samples belong to a cycle that has a summary. A cycle the writer closed as
  ``interrupted`` may lack ticks, as an aborted one may.

The report lists at most a few problems of each kind and counts the rest.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections import defaultdict
from typing import Any

import jsonschema
from mcap.exceptions import McapError

from drivers.errors import BadValue
from logs.reader import RunReader
from logs.records import chunk_records
from logs.schema import TOPIC_CYCLE, TOPIC_SAMPLE
from logs.writer import INTERRUPTED

_SHOWN_PER_KIND = 5
# What reading damaged bytes can raise, below the reader's own BadValue (a ValueError).
_DAMAGE = (
    ValueError, struct.error, IndexError, KeyError, UnicodeDecodeError, McapError, jsonschema.exceptions.UnknownType
)
_DATA_END_BYTES = 9 + 4


class _Problems:
    def __init__(self) -> None:
        self.listed: list[dict[str, str]] = []
        self.counts: dict[str, int] = defaultdict(int)

    def add(self, kind: str, text: str) -> None:
        self.counts[kind] += 1
        if self.counts[kind] <= _SHOWN_PER_KIND:
            self.listed.append({"check": kind, "problem": text})


def verify(path: str) -> dict[str, Any]:
    """Check one run log; ``ok`` is True only when no check found a problem.

    Args:
        path: the ``.mcap`` file.

    Returns:
        ``{"path", "ok", "finished", "problems": [{"check", "problem"}], "problem_counts",
        "checked": {...}}``.

    Raises:
        BadValue: the file is missing, empty or not MCAP at all.
    """
    problems = _Problems()
    with RunReader(path) as reader:
        _check_finished(reader, problems)
        checked_crcs = _guarded("crc", problems, 0, _check_crcs, reader, problems)
        messages = _guarded("schema", problems, 0, _check_schemas, reader, problems)
        cycles = _guarded("cycles", problems, [], _check_cycles, reader, problems)
        _guarded("ticks", problems, None, _check_ticks, reader, cycles, problems)
        finished = reader.finished
    return {
        "path": str(path),
        "ok": not problems.counts,
        "finished": finished,
        "problems": problems.listed,
        "problem_counts": dict(problems.counts),
        "checked": {"crcs": checked_crcs, "messages": messages, "cycles": len(cycles)},
    }


def _guarded(kind: str, problems: _Problems, fallback: Any, check: Any, *args: Any) -> Any:
    """Run one check; damage it trips over becomes a problem of that check, not a traceback."""
    try:
        return check(*args)
    except _DAMAGE as exc:
        problems.add(kind, f"the check stopped at damaged data ({exc or type(exc).__name__})")
        return fallback


def _check_finished(reader: RunReader, problems: _Problems) -> None:
    if reader.header_problem:
        problems.add("finished", f"the file starts with an {reader.header_problem}")
    if reader.finished:
        return
    if reader.summary_problem:
        problems.add("finished", f"the file has a footer but {reader.summary_problem}")
    else:
        reason = reader.scan_stop or "it has no footer and summary"
        problems.add("finished", f"unfinished: {reason}; `bench logs recover` rewrites it with a summary")


def _check_crcs(reader: RunReader, problems: _Problems) -> int:
    view, checked = reader.buffer, 0
    footer, footer_at = reader.footer, reader.footer_offset
    if footer is not None and footer_at is not None and footer.summary_start > _DATA_END_BYTES:
        data_end_at = footer.summary_start - _DATA_END_BYTES
        # The DataEnd record's opcode and length are the one place no CRC covers.
        if view[data_end_at : data_end_at + 9] == bytes([0x0F, 4, 0, 0, 0, 0, 0, 0, 0]):
            expected = int.from_bytes(view[data_end_at + 9 : data_end_at + 13], "little")
            if expected:
                checked += 1
                actual = zlib.crc32(view[:data_end_at])
                if actual != expected:
                    problems.add("crc", f"data section CRC {actual:#010x}, DataEnd says {expected:#010x}")
        else:
            problems.add("crc", f"no whole DataEnd record just before the summary (byte {data_end_at})")
        if footer.summary_crc:
            checked += 1
            actual = zlib.crc32(view[footer.summary_start : footer_at + 9 + 16])
            if actual != footer.summary_crc:
                problems.add("crc", f"summary CRC {actual:#010x}, footer says {footer.summary_crc:#010x}")
    for chunk in reader.chunks:
        checked += 1
        try:
            chunk_records(view, chunk, check_crc=True)
        except BadValue as exc:
            problems.add("crc", str(exc))
    for ref in reader.attachments:
        length = int.from_bytes(view[ref.offset + 1 : ref.offset + 9], "little")
        end = ref.offset + 9 + length
        if end > len(view):
            problems.add("crc", f"attachment {ref.name!r} runs past the end of the file")
            continue
        expected = int.from_bytes(view[end - 4 : end], "little")
        if expected:
            checked += 1
            actual = zlib.crc32(view[ref.offset + 9 : end - 4])
            if actual != expected:
                problems.add("crc", f"attachment {ref.name!r} CRC {actual:#010x}, record says {expected:#010x}")
    return checked


def _check_schemas(reader: RunReader, problems: _Problems) -> int:
    count = 0
    for channel_id, channel in reader.channels.items():
        schema = reader.schemas.get(channel.schema_id)
        if schema is None or schema.encoding != "jsonschema" or channel.message_encoding != "json":
            problems.add("schema", f"{channel.topic}: expected JSON messages with a JSON Schema")
            continue
        try:
            document = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(document)
            validator = jsonschema.Draft202012Validator(document)
        except ValueError as exc:
            problems.add("schema", f"{channel.topic}: its schema is not JSON ({exc})")
            continue
        except jsonschema.SchemaError as exc:
            problems.add("schema", f"{channel.topic}: its schema is not a valid JSON Schema ({exc.message})")
            continue
        try:
            for message in reader.raw(channel.topic):
                count += 1
                try:
                    decoded = json.loads(message.data)
                except ValueError as exc:
                    problems.add("schema", f"{channel.topic} #{message.sequence}: not JSON ({exc})")
                    continue
                if not validator.is_valid(decoded):
                    error = jsonschema.exceptions.best_match(validator.iter_errors(decoded))
                    where = "/".join(str(part) for part in error.absolute_path) or "(message)"
                    problems.add("schema", f"{channel.topic} #{message.sequence} at {where}: {error.message}")
        except BadValue as exc:  # a damaged chunk: already reported by the CRC check
            problems.add("schema", f"{channel.topic}: could not read every message ({exc})")
    return count


def _check_cycles(reader: RunReader, problems: _Problems) -> list[dict[str, Any]]:
    try:
        cycles = [c for c in reader.cycles() if isinstance(c.get("cycle"), int)]
    except (BadValue, ValueError) as exc:
        problems.add("cycles", f"could not read the cycle summaries ({exc})")
        return []
    numbers = [c["cycle"] for c in cycles]
    seen: set[int] = set()
    for number in numbers:
        if number in seen:
            problems.add("cycles", f"cycle {number} has more than one summary")
        seen.add(number)
    result = reader.result or {}
    key = next((k for k in ("cycles_logged", "cycles_attempted", "cycles") if isinstance(result.get(k), int)), None)
    expected = result[key] if key else None
    declared_lost = result.get("lost_cycles") if isinstance(result.get("lost_cycles"), list) else []
    lost = {n for n in declared_lost if isinstance(n, int)}
    top = max(expected if expected is not None else 0, max(numbers, default=-1) + 1)
    for number in range(top):
        if number not in seen and number not in lost:
            problems.add("cycles", f"cycle {number} is missing (no /bench/cycle summary)")
    for number in sorted(seen & lost):
        problems.add("cycles", f"cycle {number} is logged, metadata result lists it in lost_cycles")
    if expected is not None and len(seen) != expected - len({n for n in lost if n < expected}):
        text = f"{key} {expected}" + (f" less {len(lost)} lost" if lost else "")
        problems.add("cycles", f"{len(seen)} cycles logged, metadata result says {text}")
    return cycles


def _reports_fault(summary: dict[str, Any]) -> bool:
    """True when the summary's ``faults`` (descriptions, or counts by kind) names any fault."""
    faults = summary.get("faults")
    if isinstance(faults, dict):
        return any(isinstance(v, int) and v > 0 for v in faults.values())
    return bool(faults)


def _check_ticks(reader: RunReader, cycles: list[dict[str, Any]], problems: _Problems) -> None:
    by_cycle: dict[Any, list[int]] = defaultdict(list)
    try:
        for message in reader.raw(TOPIC_SAMPLE):
            sample = json.loads(message.data)
            if isinstance(sample, dict) and isinstance(sample.get("tick"), int):
                by_cycle[sample.get("cycle")].append(sample["tick"])
    except (BadValue, ValueError):
        return  # already reported by the CRC and schema checks
    summaries = {c["cycle"]: c for c in cycles}
    for number, ticks in sorted(by_cycle.items(), key=lambda item: str(item[0])):
        for before, after in zip(ticks, ticks[1:]):
            if after <= before:
                kind = "repeated" if after == before else "out of order"
                problems.add("ticks", f"cycle {number}: tick {after} {kind} after tick {before}")
        summary = summaries.get(number)
        if summary is None:
            if reader.finished:
                problems.add("ticks", f"{len(ticks)} samples of cycle {number}, which has no summary")
            continue
        first, count = summary.get("first_tick"), summary.get("ticks")
        if not isinstance(first, int) or not isinstance(count, int):
            continue  # a schema problem, reported there
        window = range(first + 1, first + count + 1)
        outside = [tick for tick in ticks if tick not in window]
        if outside:
            problems.add("ticks", f"cycle {number}: tick {outside[0]} outside {window.start}..{window.stop - 1}")
        present = set(ticks)
        missing = count - len(present)
        if missing > 0 and not _reports_fault(summary) and summary.get("verdict") not in ("aborted", INTERRUPTED):
            gap = next(tick for tick in window if tick not in present)
            problems.add(
                "ticks",
                f"cycle {number}: {missing} of {count} ticks missing (first {gap}) and the cycle reports no fault",
            )
    for number, summary in summaries.items():
        if number not in by_cycle and summary.get("ticks"):
            problems.add("ticks", f"cycle {number}: summary says {summary['ticks']} ticks, no samples logged")
    ordered = sorted(summaries.values(), key=lambda c: c["cycle"])
    for before, after in zip(ordered, ordered[1:]):
        if all(isinstance(c.get(k), int) for c in (before, after) for k in ("first_tick", "ticks")):
            if after["first_tick"] < before["first_tick"] + before["ticks"]:
                problems.add(
                    "ticks",
                    f"cycle {after['cycle']} starts at tick {after['first_tick']}, inside cycle {before['cycle']}",
                )
